// Live Link Face CSV takes (Epic's iPhone face-capture app): parse and write.
//
// Format: a header "Timecode,BlendshapeCount,<names...>" (the second column is
// also spelled "BlendShapeCount"), then one row per frame: a timecode
// "HH:MM:SS:FF.sss" (hours, minutes, seconds, frame and sub-frame), the channel
// count, and the values. A row that is only "<timecode>,0" means tracking was
// lost; such rows are skipped and counted.
//
// The frame field counts at the timecode's own rate, which is not always the
// capture rate (a 30 fps take may count frames at 60). The rate is inferred
// from the largest frame number in the take; the capture rate is then read
// from the spacing of the timestamps.
#ifndef UNDRIVEN_ENGINE_DATA_LIVELINK_H_
#define UNDRIVEN_ENGINE_DATA_LIVELINK_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace undriven {

struct LiveLinkTake {
  std::vector<std::string> names;  // channel names in file order
  std::vector<double> times;       // seconds since the first kept row, one per frame
  Eigen::MatrixXd values;          // names.size() x frames
  int lost_rows = 0;               // rows skipped because tracking was lost
  double timecode_rate = 0;        // frames per second of the timecode's frame field
  double capture_fps = 0;          // median spacing of `times`, as a rate

  int num_frames() const { return static_cast<int>(values.cols()); }
};

// Parses a whole CSV file. `source` names it in errors ("<source>:<line>: ...").
absl::StatusOr<LiveLinkTake> ParseLiveLinkCsv(absl::string_view text, absl::string_view source);

// Writes frames (names.size() x T) at `fps` as a Live Link Face CSV whose
// timecode counts frames at `fps`, starting at 00:00:00:00.
std::string WriteLiveLinkCsv(const std::vector<std::string>& names, const Eigen::MatrixXd& values,
                             double fps);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_LIVELINK_H_
