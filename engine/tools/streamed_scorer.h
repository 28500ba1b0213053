// A model's frames scored as a session streams them, against held-out
// clips (the mode stage's and `all --candidates`' measure).
#ifndef UNDRIVEN_ENGINE_TOOLS_STREAMED_SCORER_H_
#define UNDRIVEN_ENGINE_TOOLS_STREAMED_SCORER_H_

#include <cstdint>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/pca.h"
#include "engine/model/motion_model.h"
#include "engine/model/motion_stream.h"

namespace undriven {

// Scores a model's frames as a session streams them (MakeStreamRollouts:
// the server's frame pipeline) against held-out clips: PCA FD-5 and FD-10 in raw units, as
// undriven-eval scores them (bodies standardised before the PCA), from
// `seqs` rollouts of `length` frames started at the clips.
class StreamedScorer {
 public:
  // `clips`: normalised with the model's statistics, as LoadBase gives them.
  static absl::StatusOr<StreamedScorer> Make(const MotionModel& m,
                                             const std::vector<MotionClip>& clips, int seqs,
                                             int length) {
    StreamedScorer s(m, seqs, length);
    for (const MotionClip& c : clips)
      if (c.num_frames() > m.window()) s.starts_.push_back(c);
    if (s.starts_.empty())
      return absl::FailedPreconditionError("no held-out clip is longer than the policy's window");
    std::vector<MotionClip> raw = clips;
    for (MotionClip& c : raw) m.norm().Denormalize(&c.frames);
    s.pca_ = Pca::Fit(ConcatFrames(raw).cast<double>(), 20,
                      /*standardize=*/m.spec().kind == MotionKind::kBody);
    for (const MotionClip& c : raw) s.ref_.push_back(s.pca_.Project(c.frames.cast<double>()));
    return s;
  }

  // One scored run of `kind` (AR: sampled among the top_k likeliest tokens at
  // `temperature`, tokens lasting `segments`) from rollout seed `seed`.
  absl::Status Score(TokenSourceKind kind, int top_k, double temperature, SegmentLengths segments,
                     uint64_t seed, double* fd5, double* fd10) const {
    const MotionModel& m = *m_;
    const int K = m.codebook_size();
    StreamRolloutOptions so;
    so.seqs = seqs_;
    so.length = length_;
    so.seed = seed + 11;
    so.root_motion = DefaultRootMotion(kind == TokenSourceKind::kClips);  // as a session's
    StreamRollouts r =
        MakeStreamRollouts(m, starts_, so, [&](int i) -> std::unique_ptr<TokenSource> {
          TokenSourceOptions t;
          t.kind = kind;
          t.top_k = top_k;
          t.temperature = temperature;
          t.segments = segments;
          t.first_token = i % K;
          t.seed = seed * 7919 + i;
          return *m.MakeTokenSource(t);  // a supported kind with valid options
        });
    // As streamed: the engine's frame pipeline (engine/model/motion_stream.h).
    std::vector<Eigen::MatrixXd> gen;
    for (const Eigen::MatrixXf& x : r.frames) {
      if (!x.allFinite()) return absl::InternalError("the streamed frames are not finite");
      gen.push_back(pca_.Project(x.cast<double>()));
    }
    Rng rng(seed + 5);
    *fd5 = FdT(gen, ref_, 5, 20000, &rng);
    *fd10 = FdT(gen, ref_, 10, 20000, &rng);
    return absl::OkStatus();
  }

 private:
  StreamedScorer(const MotionModel& m, int seqs, int length)
      : m_(&m), seqs_(seqs), length_(length) {}

  const MotionModel* m_;
  int seqs_, length_;
  std::vector<MotionClip> starts_;
  Pca pca_;
  std::vector<Eigen::MatrixXd> ref_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_STREAMED_SCORER_H_
