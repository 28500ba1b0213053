#include "engine/data/livelink.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "engine/util/numbers.h"

namespace undriven {
namespace {

struct Timecode {
  double seconds_part;  // h*3600 + m*60 + s
  double frame;         // frame.subframe
};

bool ParseTimecode(absl::string_view t, Timecode* tc) {
  std::vector<absl::string_view> parts = absl::StrSplit(absl::StripAsciiWhitespace(t), ':');
  if (parts.size() != 4) return false;
  double h, m, s, f;
  if (!ParseFiniteDouble(parts[0], &h) || !ParseFiniteDouble(parts[1], &m) ||
      !ParseFiniteDouble(parts[2], &s) || !ParseFiniteDouble(parts[3], &f)) {
    return false;
  }
  if (h < 0 || m < 0 || m >= 60 || s < 0 || s >= 60 || f < 0 || f >= 1000) return false;
  tc->seconds_part = h * 3600 + m * 60 + s;
  tc->frame = f;
  return true;
}

}  // namespace

absl::StatusOr<LiveLinkTake> ParseLiveLinkCsv(absl::string_view text, absl::string_view source) {
  auto error = [&](int line, absl::string_view what) {
    return absl::InvalidArgumentError(absl::StrCat(source, ":", line, ": ", what));
  };
  std::vector<absl::string_view> lines = absl::StrSplit(text, '\n');
  int line_no = 0;
  size_t i = 0;
  // Header.
  while (i < lines.size() && absl::StripAsciiWhitespace(lines[i]).empty()) ++i;
  if (i == lines.size()) return error(1, "empty file: no header");
  line_no = static_cast<int>(i) + 1;
  std::vector<absl::string_view> header = absl::StrSplit(absl::StripAsciiWhitespace(lines[i]), ',');
  if (header.size() < 3 || absl::StripAsciiWhitespace(header[0]) != "Timecode" ||
      (absl::StripAsciiWhitespace(header[1]) != "BlendshapeCount" &&
       absl::StripAsciiWhitespace(header[1]) != "BlendShapeCount")) {
    return error(line_no,
                 "header must start 'Timecode,BlendshapeCount,' (or BlendShapeCount) and name at "
                 "least one channel");
  }
  LiveLinkTake take;
  for (size_t c = 2; c < header.size(); ++c) {
    absl::string_view name = absl::StripAsciiWhitespace(header[c]);
    if (name.empty()) return error(line_no, absl::StrCat("empty channel name in column ", c + 1));
    take.names.emplace_back(name);
  }
  const size_t nch = take.names.size();
  std::vector<Timecode> tcs;
  std::vector<double> flat;
  for (++i; i < lines.size(); ++i) {
    line_no = static_cast<int>(i) + 1;
    absl::string_view row = absl::StripAsciiWhitespace(lines[i]);
    if (row.empty()) continue;
    std::vector<absl::string_view> cells = absl::StrSplit(row, ',');
    Timecode tc;
    if (!ParseTimecode(cells[0], &tc)) {
      return error(line_no, absl::StrCat("bad timecode '", cells[0], "' (want HH:MM:SS:FF.sss)"));
    }
    double count;
    if (cells.size() < 2 || !ParseFiniteDouble(cells[1], &count)) {
      return error(line_no, "missing or bad blendshape count");
    }
    if (cells.size() == 2 && count == 0) {
      ++take.lost_rows;  // tracking lost
      continue;
    }
    if (cells.size() != nch + 2) {
      return error(line_no,
                   absl::StrCat("row has ", cells.size(), " columns, header has ", nch + 2));
    }
    for (size_t c = 0; c < nch; ++c) {
      double v;
      if (!ParseFiniteDouble(cells[c + 2], &v)) {
        return error(line_no, absl::StrCat("bad value '", cells[c + 2], "' for ", take.names[c]));
      }
      flat.push_back(v);
    }
    tcs.push_back(tc);
  }
  if (tcs.empty()) return error(line_no, "no frames with tracking");
  // The timecode's rate: the smallest standard rate above every frame number seen.
  double max_frame = 0;
  for (const Timecode& tc : tcs) max_frame = std::max(max_frame, std::floor(tc.frame));
  static constexpr double kRates[] = {24, 25, 30, 48, 50, 60, 100, 120, 240};
  take.timecode_rate = 0;
  for (double r : kRates) {
    if (max_frame < r) {
      take.timecode_rate = r;
      break;
    }
  }
  if (take.timecode_rate == 0) {
    return error(line_no, absl::StrCat("timecode frame field reaches ", max_frame,
                                       ", beyond any known rate"));
  }
  const size_t nf = tcs.size();
  take.times.resize(nf);
  take.values.resize(nch, nf);
  for (size_t f = 0; f < nf; ++f) {
    take.times[f] = tcs[f].seconds_part + tcs[f].frame / take.timecode_rate;
    for (size_t c = 0; c < nch; ++c) take.values(c, f) = flat[f * nch + c];
  }
  const double t0 = take.times[0];
  for (size_t f = 0; f < nf; ++f) {
    take.times[f] -= t0;
    if (f > 0 && take.times[f] <= take.times[f - 1]) {
      return absl::InvalidArgumentError(
          absl::StrCat(source, ": timecodes are not increasing at frame ", f + 1));
    }
  }
  if (nf >= 2) {
    std::vector<double> dt(nf - 1);
    for (size_t f = 1; f < nf; ++f) dt[f - 1] = take.times[f] - take.times[f - 1];
    std::nth_element(dt.begin(), dt.begin() + dt.size() / 2, dt.end());
    take.capture_fps = 1.0 / dt[dt.size() / 2];
  } else {
    take.capture_fps = take.timecode_rate;
  }
  return take;
}

std::string WriteLiveLinkCsv(const std::vector<std::string>& names, const Eigen::MatrixXd& values,
                             double fps) {
  std::string out = "Timecode,BlendshapeCount";
  for (const std::string& n : names) absl::StrAppend(&out, ",", n);
  out.push_back('\n');
  const int rate = std::max(1, static_cast<int>(std::lround(fps)));
  for (int f = 0; f < values.cols(); ++f) {
    int frame = f % rate;
    int total_s = f / rate;
    absl::StrAppendFormat(&out, "%02d:%02d:%02d:%02d.000,%d", total_s / 3600, (total_s / 60) % 60,
                          total_s % 60, frame, static_cast<int>(names.size()));
    for (int c = 0; c < values.rows(); ++c) absl::StrAppendFormat(&out, ",%.10f", values(c, f));
    out.push_back('\n');
  }
  return out;
}

}  // namespace undriven
