#include "engine/policy/heldout_score.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/pca.h"
#include "engine/policy/generate.h"

namespace undriven {

absl::StatusOr<HeldOutScore> ScoreOnHeldOut(const LowLevelPolicy& policy,
                                            const std::vector<MotionClip>& test,
                                            const HeldOutOptions& o) {
  std::vector<MotionClip> starts;
  for (const MotionClip& c : test) {
    if (c.num_frames() > policy.config().window) starts.push_back(c);
  }
  if (starts.empty())
    return absl::FailedPreconditionError("no held-out clip is longer than the policy's window");
  const int K = policy.vqvae().codebook_size();
  Rollouts r = GeneratePolicyRollouts(
      policy, starts, o.seqs, o.length,
      [&](int i) { return std::make_unique<RandomTokens>(K, o.clip, o.seed * 104729 + i); },
      o.seed + 3);
  std::vector<Eigen::MatrixXd> ref;
  for (const MotionClip& c : test) ref.push_back(c.frames.cast<double>());
  const Pca pca = Pca::Fit(ConcatFrames(test).cast<double>(), 20, o.standardize);
  std::vector<Eigen::MatrixXd> gp, rp;
  for (const auto& f : r.frames) {
    if (!f.allFinite()) return HeldOutScore{1e30, 1e30};
    gp.push_back(pca.Project(f.cast<double>()));
  }
  for (const auto& x : ref) rp.push_back(pca.Project(x));
  Rng rng(o.seed + 5);
  HeldOutScore s;
  s.fd5 = FdT(gp, rp, 5, 20000, &rng);
  s.vel_fd5 = FdT(Differences(gp), Differences(rp), 5, 20000, &rng);
  return s;
}

absl::StatusOr<double> RecordedHeldOutScore(const Checkpoint& ckpt) {
  absl::StatusOr<double> v = ckpt.GetDouble("eval.heldout.score");
  if (v.ok() && !std::isfinite(*v))
    return absl::InvalidArgumentError("eval.heldout.score is not finite");
  return v;
}

void RecordHeldOutScore(const HeldOutScore& s, Checkpoint* ckpt) {
  ckpt->config["eval.heldout.fd5"] = absl::StrCat(s.fd5);
  ckpt->config["eval.heldout.vel_fd5"] = absl::StrCat(s.vel_fd5);
  ckpt->config["eval.heldout.score"] = absl::StrCat(s.score());
}

}  // namespace undriven
