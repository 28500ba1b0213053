#include "engine/model/motion_stream.h"

namespace undriven {

MotionStream::MotionStream(const MotionModel& m, const Options& o)
    : state_(m.policy()->NewState(o.policy_seed, o.first_token, o.window)), follow_(m) {
  ResetOutput(m, o.output_seed, o.root_motion);
  // The output stage starts from the window's newest frame (its filters'
  // state), which is also the frame a first bad one falls back to.
  last_good_ = state_.window.col(state_.window.cols() - 1);
  last_good_ = last_good_.cwiseProduct(m.norm().std) + m.norm().mean;
  (void)output_->Apply(last_good_.data());
  if (m.head()) head_.emplace(m, o.head_seed, o.head_initial);
}

void MotionStream::ResetOutput(const MotionModel& m, uint64_t seed, RootMotion root_motion) {
  output_.emplace(m.MakeOutputStage(seed));
  output_->set_root_motion(root_motion);
}

bool MotionStream::Finish(Eigen::Ref<Eigen::VectorXf> raw, const float* head_out) {
  // Driven channels go in before the output stage (a body's feet are pinned
  // against a driven root) and again after it (their values exact).
  const bool following = follow_.active();
  if (following) follow_.Apply(raw.data(), last_good_, state_.window.col(state_.window.cols() - 1));
  output_->set_given_root(following && follow_.drives(0),
                          following && (follow_.drives(1) || follow_.drives(2)));
  const bool good = output_->Apply(raw.data(), state_.token);
  // A head frame that is not finite is replaced by its last good one.
  const bool head_good = !good || !head_ || !head_out || head_->Write(head_out, raw.data());
  if (good && following) follow_.Reapply(raw.data());
  if (good) {
    last_good_ = raw;
  } else {
    // Reset from the window: the frame that was not finite is replaced,
    // there and in the stream, by the last good one.
    raw = last_good_;
    const Eigen::Index W = state_.window.cols();
    state_.window.col(W - 1) = W >= 2 ? Eigen::VectorXf(state_.window.col(W - 2))
                                      : Eigen::VectorXf(Eigen::VectorXf::Zero(raw.size()));
  }
  return good && head_good;
}

void MotionStream::SwitchTo(const MotionModel& from, const MotionModel& to, uint64_t output_seed,
                            uint64_t new_head_seed, RootMotion root_motion) {
  // The window moves through raw units, so new normalisation statistics are fine.
  Eigen::MatrixXf raw = state_.window;
  from.norm().Denormalize(&raw);
  to.norm().Normalize(&raw);
  state_.window = raw;
  follow_ = ChannelFollower(to);  // the same channels: a drive goes on
  if (!to.head()) {
    head_.reset();
  } else if (head_) {
    head_->SwitchTo(to);
  } else {  // a head from here on, starting where the face's window is
    Eigen::MatrixXf window = state_.window;
    to.norm().Denormalize(&window);
    head_.emplace(to, new_head_seed, window);
  }
  ResetOutput(to, output_seed, root_motion);
}

StreamRollouts MakeStreamRollouts(
    const MotionModel& m, const std::vector<MotionClip>& start_clips, const StreamRolloutOptions& o,
    const std::function<std::unique_ptr<TokenSource>(int i)>& tokens) {
  const int W = m.window(), d = m.dim();
  WindowSampler sampler(&start_clips, W);
  Rng rng(o.seed);
  StreamRollouts r;
  std::vector<std::unique_ptr<TokenSource>> sources;
  std::vector<MotionStream> streams;
  streams.reserve(static_cast<size_t>(o.seqs));
  for (int i = 0; i < o.seqs; ++i) {
    sources.push_back(tokens(i));
    MotionStream::Options so;
    so.window.setZero(d, W);
    if (sampler.num_windows() > 0) sampler.Copy(sampler.Sample(&rng), so.window);
    so.policy_seed = rng.Next();
    so.output_seed = o.seed * 13 + static_cast<uint64_t>(i);
    so.root_motion = o.root_motion.value_or(DefaultRootMotion(false));
    so.head_seed = so.output_seed ^ 0x4ead;
    so.head_initial = so.window;
    m.norm().Denormalize(&so.head_initial);
    streams.emplace_back(m, so);
    r.frames.emplace_back(d, o.length);
    r.tokens.emplace_back(o.length);
  }
  StreamStepScratch scratch;
  for (int t = 0; t < o.length; ++t) {
    for (int i = 0; i < o.seqs; ++i) {
      const int tok = sources[static_cast<size_t>(i)]->Next();
      MotionStream& s = streams[static_cast<size_t>(i)];
      s.SetToken(tok < 0 ? s.token() : tok);
      r.tokens[static_cast<size_t>(i)][static_cast<size_t>(t)] = s.token();
    }
    r.replaced += StepStreams(
        m, streams.size(), [&](size_t i) { return &streams[i]; }, &scratch,
        [&](size_t i, Eigen::Ref<const Eigen::VectorXf> frame, bool) {
          r.frames[i].col(t) = frame;
        });
  }
  return r;
}

}  // namespace undriven
