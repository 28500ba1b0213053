// A stream's head motion from the face model's head-pose model
// (MotionModel::head()): its own tokens (MotionModel::head_source(): the
// head model's default unless the face model records another), policy state
// and output stage. The face policy's
// frame is made as usual; the head channels of the streamed frame are then
// this companion's.
//
// Stepping is the caller's, so that many streams' heads step in one batch
// (MotionEngine::StepRange): ChooseToken() before the step, state() into the
// batch, Write() with the step's (normalised) output. Not thread-safe: one
// stream, one thread at a time.
#ifndef UNDRIVEN_ENGINE_MODEL_HEAD_MOTION_H_
#define UNDRIVEN_ENGINE_MODEL_HEAD_MOTION_H_

#include <array>
#include <memory>
#include <optional>

#include "Eigen/Core"
#include "engine/model/motion_model.h"

namespace undriven {

class HeadMotion {
 public:
  // REQUIRES: face.head() != nullptr. `initial` (face.dim() x k raw frames,
  // or empty) starts the head where those frames' head channels are (a
  // resumed stream goes on where it was).
  HeadMotion(const MotionModel& face, uint64_t seed, const Eigen::MatrixXf& initial);

  const MotionModel& model() const { return *head_; }
  // The next step's token.
  void ChooseToken() { state_.token = tokens_->Next(); }
  PolicyState* state() { return &state_; }
  // `out`: this stream's column of the head policy's Step output
  // (normalised). Puts the head frame, through the head model's output
  // stage, into `face_frame`'s head channels (raw). A frame that is not
  // finite is replaced by the last good one (here and in the window); false
  // then.
  bool Write(const float* out, float* face_frame);
  // Moves to another face model's head model (a hot reload), keeping the
  // window: REQUIRES face.head() != nullptr.
  void SwitchTo(const MotionModel& face);
  // Steps this stream alone (tests, tools): ChooseToken, Step, Write.
  bool StepOne(float* face_frame);

 private:
  std::shared_ptr<const MotionModel> head_;
  std::array<int, 3> channels_;
  uint64_t seed_;
  PolicyState state_;
  std::unique_ptr<TokenSource> tokens_;
  std::optional<OutputStage> output_;
  Eigen::Vector3f last_good_;
  Eigen::Vector3f raw_;
  LowLevelPolicy::Workspace ws_;  // StepOne only
  Eigen::MatrixXf one_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_HEAD_MOTION_H_
