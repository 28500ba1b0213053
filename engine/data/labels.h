// What a recording shows, in the data's own words: the action and style
// labels beside each Bandai BVH take, the emotion in a face take's file name.
//
//   absl::StatusOr<ClipLabels> l = ReadBodyLabels("bandai-1/dataset-1_bow_tired_001.bvh");
//   // l->action == "bow", l->style == "tired"
//
// Names are the datasets' own without their "dataset-N_" prefix, so a name
// both Bandai datasets use ("walk", "normal") is one label. A take with no
// labels is unlabelled (empty names), not an error.
#ifndef UNDRIVEN_ENGINE_DATA_LABELS_H_
#define UNDRIVEN_ENGINE_DATA_LABELS_H_

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace undriven {

struct ClipLabels {
  std::string action;  // empty: none
  std::string style;   // a face take's emotion; empty: none
};

// The labels of a Bandai-style take: <dir>/<stem>.json holding
// {"content": i, "style": j}, the names line i / j (0-based) of
// <dir>/cfg/content_label.txt and <dir>/cfg/style_label.txt. No JSON beside
// the file: unlabelled. A JSON or label file that is there but malformed, or
// an index past its list, is InvalidArgument naming the file.
absl::StatusOr<ClipLabels> ReadBodyLabels(const std::string& bvh_path);

// A face take's emotion: the first word of its file name ("angry_take_164.csv",
// "happy.csv") when it is an emotion word (angry, calm, contempt, disgusted,
// fearful, happy, neutral, sad, surprised and their noun forms); else empty.
std::string FaceEmotionFromPath(absl::string_view path);

// A label's name in a mirror image: "left" and "right" trade places
// ("wave-right-hand" -> "wave-left-hand", "walk-turn-left" -> "walk-turn-right").
std::string MirrorLabel(absl::string_view name);

// "dataset-2_walk" -> "walk"; other names unchanged.
absl::string_view StripDatasetPrefix(absl::string_view name);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_LABELS_H_
