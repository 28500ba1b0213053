// libFuzzer target: the checkpoint reader on arbitrary bytes, then what the
// server does with a checkpoint that decodes: build the motion model and
// step its policy once.
#include <cstddef>
#include <cstdint>

#include "engine/checkpoint/checkpoint.h"
#include "engine/model/motion_model.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const absl::string_view bytes(reinterpret_cast<const char*>(data), size);
  absl::StatusOr<undriven::Checkpoint> ckpt = undriven::DecodeCheckpoint(bytes, "fuzz.ckpt");
  if (!ckpt.ok()) return 0;
  absl::StatusOr<std::shared_ptr<const undriven::MotionModel>> m =
      undriven::LoadMotionModel(*ckpt, {.require_policy = true});
  if (!m.ok()) return 0;
  const undriven::LowLevelPolicy& p = *(*m)->policy();
  undriven::PolicyState s = p.NewState(1, 0, {});
  std::vector<undriven::PolicyState*> states = {&s};
  undriven::LowLevelPolicy::Workspace ws;
  Eigen::MatrixXf out((*m)->dim(), 1);
  p.Step(states, &ws, &out);
  return 0;
}
