// Face features: the Live Link Face channels themselves (52 ARKit blendshapes
// in [0, 1], head yaw/pitch/roll and eye yaw/pitch/roll in the app's units),
// resampled to the target rate. They are already continuous and bounded, so
// no transform is needed; constant channels are kept (normalisation handles
// zero variance) so the exported file has every column an app expects.
#ifndef UNDRIVEN_ENGINE_DATA_FACE_FEATURES_H_
#define UNDRIVEN_ENGINE_DATA_FACE_FEATURES_H_

#include <string>

#include "absl/status/statusor.h"
#include "engine/data/livelink.h"
#include "engine/data/motion.h"

namespace undriven {

// Features of one take at `spec.fps`. If spec.names is empty it is filled from
// the take; otherwise the take must have the same channels in the same order.
absl::StatusOr<MotionClip> FaceClipFromTake(const LiveLinkTake& take, const std::string& source,
                                            FeatureSpec* spec);

// Frames (spec.dim() x T) back to a Live Link Face CSV at spec.fps.
std::string FaceFramesToCsv(const FeatureSpec& spec, const Eigen::MatrixXf& frames);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_FACE_FEATURES_H_
