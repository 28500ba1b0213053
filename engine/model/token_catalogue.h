// What a token looks like, so a person can pick tokens to push, and the
// tokens of example frames a client sends ("make it look like this").
#ifndef UNDRIVEN_ENGINE_MODEL_TOKEN_CATALOGUE_H_
#define UNDRIVEN_ENGINE_MODEL_TOKEN_CATALOGUE_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "engine/model/motion_model.h"

namespace undriven {

struct TokenSummary {
  int token = 0;
  std::vector<float> frame;  // the VQ-VAE's decoded frame, raw units, inside the output range
  double frequency = -1;     // share of training frames with this token; -1 unknown (no prior)
  // Faces: the `top` blendshapes by value. Bodies: root height and speed.
  std::vector<std::pair<std::string, float>> top;
  std::string summary;  // one line for people
};

// Every token of the model's codebook, in token order.
std::vector<TokenSummary> SummarizeTokens(const MotionModel& model, int top);

// The token of each raw frame (`n_values` = frames x dim, frame-major, in the
// model's feature order). InvalidArgument for a length that is not a whole
// number of frames, no frames, more than `max_frames`, or a non-finite value
// (naming the frame and channel).
absl::StatusOr<std::vector<int>> EncodeRawFrames(const MotionModel& model, const float* values,
                                                 int n_values, int max_frames);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_TOKEN_CATALOGUE_H_
