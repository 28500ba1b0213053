#include "engine/data/face_features.h"

#include "absl/strings/str_cat.h"

namespace undriven {

absl::StatusOr<MotionClip> FaceClipFromTake(const LiveLinkTake& take, const std::string& source,
                                            FeatureSpec* spec) {
  if (spec->kind != MotionKind::kFace) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": feature spec is not for faces"));
  }
  if (spec->names.empty()) {
    spec->names = take.names;
  } else if (spec->names != take.names) {
    return absl::InvalidArgumentError(
        absl::StrCat(source, ": channels differ from the first take (", take.names.size(), " vs ",
                     spec->names.size(), " names, or another order)"));
  }
  MotionClip clip;
  clip.source = source;
  clip.frames = ResampleFrames(take.values, take.times, spec->fps).cast<float>();
  return clip;
}

std::string FaceFramesToCsv(const FeatureSpec& spec, const Eigen::MatrixXf& frames) {
  return WriteLiveLinkCsv(spec.names, frames.cast<double>(), spec.fps);
}

}  // namespace undriven
