// Helpers shared by the tests: temporary folders and fixture writers.
#ifndef UNDRIVEN_TESTS_TEST_UTIL_H_
#define UNDRIVEN_TESTS_TEST_UTIL_H_

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "gtest/gtest.h"

namespace undriven {
namespace testing_util {

// A fresh folder under the test's temp dir, removed with the object.
class TempDir {
 public:
  TempDir() {
    const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = std::filesystem::temp_directory_path() /
            absl::StrCat("undriven_", info ? info->test_suite_name() : "t", "_",
                         info ? info->name() : "x", "_", ::getpid());
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  std::string path() const { return path_.string(); }
  std::string File(const std::string& name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

inline void WriteText(const std::string& path, const std::string& text) {
  std::filesystem::create_directories(std::filesystem::path(path).parent_path());
  std::ofstream(path, std::ios::binary) << text;
}

// A small rig in the convention of the shared body data: every joint has 6
// channels "Xposition Yposition Zposition Zrotation Xrotation Yrotation", a
// static top joint, and a moving Hips. Smooth motion with a turning walk.
inline std::string SixChannelBvh(int frames, double fps, int seed = 0) {
  std::string h =
      "HIERARCHY\nROOT joint_Root\n{\n  OFFSET 0 0 0\n"
      "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "  JOINT Hips\n  {\n    OFFSET 0 90 0\n"
      "    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "    JOINT Spine\n    {\n      OFFSET 0 10 0\n"
      "      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "      End Site\n      {\n        OFFSET 0 20 0\n      }\n    }\n"
      "    JOINT Leg_L\n    {\n      OFFSET 10 0 0\n"
      "      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "      End Site\n      {\n        OFFSET 0 -40 0\n      }\n    }\n  }\n}\n";
  std::string m = absl::StrFormat("MOTION\nFrames: %d\nFrame Time: %.9f\n", frames, 1.0 / fps);
  for (int f = 0; f < frames; ++f) {
    double t = f / fps + 0.1 * seed;
    double yaw = 40 * std::sin(0.7 * t) + 30 * t;  // degrees, keeps turning
    absl::StrAppendFormat(&m, "0 0 0 0 0 0 ");
    absl::StrAppendFormat(&m, "%.6f %.6f %.6f %.6f %.6f %.6f ", 50 * std::sin(0.5 * t),
                          90 + 3 * std::sin(4 * t), 80 * t, 5 * std::sin(2 * t),
                          8 * std::cos(1.5 * t), yaw);
    absl::StrAppendFormat(&m, "0 10 0 %.6f %.6f %.6f ", 10 * std::sin(3 * t), 15 * std::cos(t),
                          5 * t);
    absl::StrAppendFormat(&m, "10 0 0 %.6f %.6f %.6f\n", 30 * std::sin(5 * t),
                          -20 * std::cos(2 * t), 3);
  }
  return h + m;
}

// The other common convention: 6 channels on the root, 3 rotations elsewhere,
// order Z Y X.
inline std::string ThreeChannelBvh(int frames, double fps) {
  std::string h =
      "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n"
      "  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
      "  JOINT Chest\n  {\n    OFFSET 0 12 0\n    CHANNELS 3 Zrotation Yrotation Xrotation\n"
      "    JOINT Head\n    {\n      OFFSET 0 30 1\n      CHANNELS 3 Zrotation Yrotation Xrotation\n"
      "      End Site\n      {\n        OFFSET 0 15 0\n      }\n    }\n  }\n"
      "  JOINT Thigh_R\n  {\n    OFFSET -9 -5 0\n    CHANNELS 3 Zrotation Yrotation Xrotation\n"
      "    End Site\n    {\n      OFFSET 0 -45 0\n    }\n  }\n}\n";
  std::string m = absl::StrFormat("MOTION\nFrames: %d\nFrame Time: %.9f\n", frames, 1.0 / fps);
  for (int f = 0; f < frames; ++f) {
    double t = f / fps;
    absl::StrAppendFormat(&m, "%.6f %.6f %.6f %.6f %.6f %.6f ", 20 * t, 95 + 2 * std::sin(3 * t),
                          -10 * t, 4 * std::sin(t), -60 * t + 10 * std::sin(2 * t),
                          6 * std::cos(2 * t));
    absl::StrAppendFormat(&m, "%.6f %.6f %.6f ", 7 * std::sin(2 * t), 12 * std::sin(t),
                          3 * std::cos(3 * t));
    absl::StrAppendFormat(&m, "%.6f %.6f %.6f ", -5 * std::sin(t), 25 * std::sin(0.5 * t), 2.0);
    absl::StrAppendFormat(&m, "%.6f %.6f %.6f\n", 3.0, 4 * std::cos(t), 35 * std::sin(4 * t));
  }
  return h + m;
}

// A Live Link Face CSV with `names` channels at `fps`, timecode frames counted
// at `timecode_rate`. Channel 1 is constant; the rest are smooth curves.
inline std::string LiveLinkCsv(int frames, double fps, int timecode_rate, bool alt_header = false,
                               int lost_rows_every = 0) {
  const std::vector<std::string> names = {"EyeBlinkLeft", "JawOpen", "MouthSmileLeft", "HeadYaw"};
  std::string out = alt_header ? "Timecode,BlendShapeCount" : "Timecode,BlendshapeCount";
  for (const auto& n : names) absl::StrAppend(&out, ",", n);
  out += "\n";
  for (int f = 0; f < frames; ++f) {
    double t = f / fps;
    // Timecode in integer milli-frames of the timecode rate, so no rounding can reorder rows.
    const long long milli = std::llround(f * 1000.0 * timecode_rate / fps);
    const long long tc_frames = milli / 1000;
    const long long s = tc_frames / timecode_rate;
    std::string tc = absl::StrFormat(
        "10:%02d:%02d:%02d.%03d", static_cast<int>((s / 60) % 60), static_cast<int>(s % 60),
        static_cast<int>(tc_frames % timecode_rate), static_cast<int>(milli % 1000));
    if (lost_rows_every > 0 && f % lost_rows_every == lost_rows_every - 1) {
      absl::StrAppend(&out, tc, ",0\n");
      continue;
    }
    absl::StrAppendFormat(&out, "%s,%d,%.10f,%.10f,%.10f,%.10f\n", tc,
                          static_cast<int>(names.size()), 0.5 + 0.4 * std::sin(2 * t), 0.25,
                          0.3 + 0.2 * std::cos(t), 0.0);
  }
  return out;
}

}  // namespace testing_util
}  // namespace undriven

#endif  // UNDRIVEN_TESTS_TEST_UTIL_H_
