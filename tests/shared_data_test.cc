// Loads the real recordings in ../shared/data when they are there.
#include <filesystem>

#include "engine/data/dataset.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

std::string DataDir() {
  const char* env = std::getenv("UNDRIVEN_DATA");
  return env && *env ? env : UNDRIVEN_SHARED_DATA;
}

TEST(SharedData, FaceTakesLoadAtThirtyFps) {
  const std::string dir = DataDir() + "/face";
  if (!std::filesystem::exists(dir))
    GTEST_SKIP() << "no shared face data at " << dir << " (set UNDRIVEN_DATA)";
  LoadOptions o;
  o.kind = MotionKind::kFace;
  o.paths = {dir};
  absl::StatusOr<Dataset> ds = LoadDataset(o);
  ASSERT_TRUE(ds.ok()) << ds.status();
  EXPECT_EQ(ds->clips.size(), 12u);
  EXPECT_EQ(ds->spec.dim(), 61);
  EXPECT_EQ(ds->spec.names.front(), "EyeBlinkLeft");
  // 329 s + 261 s of capture at 30 fps, give or take the ends of each take.
  EXPECT_NEAR(static_cast<double>(ds->TotalFrames()), (329 + 261) * 30.0, 600);
  for (const MotionClip& c : ds->clips) EXPECT_TRUE(c.frames.allFinite()) << c.source;
}

TEST(SharedData, BandaiBodyClipsLoad) {
  const std::string dir = DataDir() + "/body";
  if (!std::filesystem::exists(dir))
    GTEST_SKIP() << "no shared body data at " << dir << " (set UNDRIVEN_DATA)";
  LoadOptions o;
  o.kind = MotionKind::kBody;
  o.paths = {dir};
  absl::StatusOr<Dataset> ds = LoadDataset(o);
  ASSERT_TRUE(ds.ok()) << ds.status();
  EXPECT_GT(ds->clips.size(), 500u);
  EXPECT_EQ(ds->spec.motion_root, "Hips");
  EXPECT_EQ(ds->spec.dim(), 4 + 6 * 22);
  for (const MotionClip& c : ds->clips) {
    ASSERT_TRUE(c.frames.allFinite()) << c.source;
    // Root height stays in a human range (cm); 6-D rotation terms are in [-1, 1].
    EXPECT_GT(c.frames.row(0).minCoeff(), 20.0f) << c.source;
    EXPECT_LT(c.frames.bottomRows(6 * 22).cwiseAbs().maxCoeff(), 1.0f + 1e-4f) << c.source;
  }
}

}  // namespace
}  // namespace undriven
