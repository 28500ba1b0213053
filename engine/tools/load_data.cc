#include "engine/tools/load_data.h"

#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "engine/data/head_pose.h"
#include "engine/data/labels.h"
#include "engine/data/mirror.h"

namespace undriven {

std::string DataRoot(const std::string& flag) {
  if (!flag.empty()) return flag;
  if (const char* env = std::getenv("UNDRIVEN_DATA"); env != nullptr && *env) return env;
  return "../shared/data";
}

namespace {

// Replaces the face split's clips by face windows carrying body head motion.
absl::Status AddHeadMotion(const DataSplitOptions& options, LoadedSplit* face) {
  LoadOptions lo;
  lo.kind = MotionKind::kBody;
  lo.fps = options.fps;
  lo.paths = {options.data_root + "/body"};
  lo.min_frames = 20;
  absl::StatusOr<Dataset> body = LoadDataset(lo);
  if (!body.ok()) return body.status();
  Split bsplit = options.folds >= 2
                     ? SplitByFold(body->clips, options.folds, options.fold, options.split_seed)
                     : SplitByFile(body->clips, options.test_fraction, options.split_seed);
  const Eigen::Matrix3d axes = ChestAxes(body->spec);  // one rig: read it once
  std::vector<MotionClip> heads[2];
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double n = 0;
  for (int side = 0; side < 2; ++side) {
    for (const MotionClip& c : side == 0 ? bsplit.train : bsplit.test) {
      absl::StatusOr<Eigen::MatrixXf> a = HeadAnglesFromBody(body->spec, c, axes);
      if (!a.ok()) return a.status();
      if (side == 0) {
        sum += a->cast<double>().rowwise().sum();
        n += static_cast<double>(a->cols());
      }
      heads[side].push_back(MotionClip{c.source, *std::move(a), c.action, c.style});
    }
  }
  const Eigen::Vector3f mean = (sum / std::max(1.0, n)).cast<float>();
  for (int side = 0; side < 2; ++side) {
    std::vector<MotionClip>& clips = side == 0 ? face->split.train : face->split.test;
    absl::StatusOr<std::vector<MotionClip>> paired =
        PairHeadWithFace(face->dataset.spec, clips, heads[side], mean, options.split_seed + side);
    if (!paired.ok()) return paired.status();
    clips = *std::move(paired);
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status CheckFolds(const DataSplitOptions& o) {
  if (o.folds == 0 && o.fold == 0) return absl::OkStatus();
  if (o.folds < 2) return absl::InvalidArgumentError("--folds must be >= 2 (or 0: no folds)");
  if (o.fold < 0 || o.fold >= o.folds) {
    return absl::InvalidArgumentError(
        absl::StrCat("--fold must be 0..", o.folds - 1, " for --folds=", o.folds));
  }
  return absl::OkStatus();
}

absl::StatusOr<LoadedSplit> LoadAndSplit(const DataSplitOptions& options) {
  if (absl::Status s = CheckFolds(options); !s.ok()) return s;
  LoadOptions lo;
  lo.kind = options.kind;
  lo.fps = options.fps;
  lo.paths = {options.data_root + (options.kind == MotionKind::kBody ? "/body" : "/face")};
  lo.min_frames = 20;
  absl::StatusOr<Dataset> ds = LoadDataset(lo);
  if (!ds.ok()) return ds.status();
  LoadedSplit out;
  if (options.folds >= 2 && static_cast<int>(ds->clips.size()) < options.folds) {
    return absl::InvalidArgumentError(absl::StrCat("--folds=", options.folds, " needs at least ",
                                                   options.folds, " files, found ",
                                                   ds->clips.size()));
  }
  out.split = options.folds >= 2
                  ? SplitByFold(ds->clips, options.folds, options.fold, options.split_seed)
                  : SplitByFile(ds->clips, options.test_fraction, options.split_seed);
  out.dataset = *std::move(ds);
  out.dataset.clips.clear();
  if (options.head_only && options.kind != MotionKind::kFace) {
    return absl::InvalidArgumentError("--head_only applies to faces (--kind=face)");
  }
  if ((options.head_from_body || options.head_only) && options.kind == MotionKind::kFace) {
    if (absl::Status st = AddHeadMotion(options, &out); !st.ok()) return st;
  }
  if (options.head_only) {
    absl::StatusOr<FeatureSpec> head = KeepHeadChannels(out.dataset.spec, &out.split.train);
    if (head.ok()) head = KeepHeadChannels(out.dataset.spec, &out.split.test);
    if (!head.ok()) return head.status();
    out.dataset.spec = *std::move(head);
  }
  if (options.mirror) {
    absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(out.dataset.spec, out.split.train);
    if (!m.ok()) return m.status();
    const size_t n = out.split.train.size();
    out.split.train.reserve(2 * n);
    for (size_t i = 0; i < n; ++i) {
      const MotionClip& c = out.split.train[i];
      // A wave of the right hand, mirrored, is a wave of the left.
      MotionClip image{absl::StrCat(c.source, kMirroredMarker), m->Apply(c.frames),
                       MirrorLabel(c.action), MirrorLabel(c.style)};
      out.split.train.push_back(std::move(image));
    }
  }
  return out;
}

}  // namespace undriven
