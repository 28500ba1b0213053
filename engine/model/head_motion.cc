#include "engine/model/head_motion.h"

#include <utility>

#include "engine/tokens/token_source.h"

namespace undriven {
namespace {

// The face model's choice of head tokens (MotionModel::head_source()).
std::unique_ptr<TokenSource> HeadTokens(const MotionModel& face, uint64_t seed, int first_token) {
  const MotionModel& head = *face.head();
  TokenSourceOptions o;
  o.kind = face.head_source();
  o.top_k = face.head_top_k();
  o.temperature = head.default_temperature();
  o.first_token = first_token;
  o.seed = seed;
  absl::StatusOr<std::unique_ptr<TokenSource>> src = head.MakeTokenSource(o);
  // The source is one the head model supports (checked when it loaded).
  return src.ok() ? *std::move(src)
                  : std::make_unique<RandomTokens>(head.codebook_size(), o.clip_frames, seed);
}

}  // namespace

HeadMotion::HeadMotion(const MotionModel& face, uint64_t seed, const Eigen::MatrixXf& initial)
    : head_(face.head()), channels_(face.head_channels()), seed_(seed) {
  const MotionModel& h = *head_;
  Rng seeder(seed);
  Eigen::MatrixXf window;
  if (initial.cols() > 0) {
    window.resize(3, initial.cols());
    for (int i = 0; i < 3; ++i) window.row(i) = initial.row(channels_[static_cast<size_t>(i)]);
    h.norm().Normalize(&window);
  }
  const int first = static_cast<int>(seeder.Below(static_cast<uint64_t>(h.codebook_size())));
  state_ = h.policy()->NewState(seeder.Next(), first, window);
  tokens_ = HeadTokens(face, seeder.Next(), first);
  output_.emplace(h.MakeOutputStage(seeder.Next()));
  last_good_ =
      state_.window.col(state_.window.cols() - 1).cwiseProduct(h.norm().std) + h.norm().mean;
  (void)output_->Apply(last_good_.data());
  one_.resize(3, 1);
}

bool HeadMotion::Write(const float* out, float* face_frame) {
  const NormStats& n = head_->norm();
  for (int i = 0; i < 3; ++i) raw_[i] = out[i] * n.std[i] + n.mean[i];
  const bool good = output_->Apply(raw_.data());
  if (good) {
    last_good_ = raw_;
  } else {
    raw_ = last_good_;
    const Eigen::Index W = state_.window.cols();
    if (W >= 2) state_.window.col(W - 1) = state_.window.col(W - 2);
  }
  for (int i = 0; i < 3; ++i) face_frame[channels_[static_cast<size_t>(i)]] = raw_[i];
  return good;
}

void HeadMotion::SwitchTo(const MotionModel& face) {
  if (face.head() == head_) return;
  std::shared_ptr<const MotionModel> to = face.head();
  // The window moves through raw units (new normalisation statistics).
  Eigen::MatrixXf raw = state_.window;
  head_->norm().Denormalize(&raw);
  to->norm().Normalize(&raw);
  if (to->CompatibleWith(*head_)) {
    state_.window = std::move(raw);
  } else {
    const int token = state_.token % to->codebook_size();
    state_ = to->policy()->NewState(seed_ + 1, token, raw);
  }
  head_ = std::move(to);
  channels_ = face.head_channels();
  state_.token %= head_->codebook_size();
  tokens_ = HeadTokens(face, seed_ + 2, state_.token);
  output_.emplace(head_->MakeOutputStage(seed_ + 3));
}

bool HeadMotion::StepOne(float* face_frame) {
  ChooseToken();
  PolicyState* states[1] = {&state_};
  head_->policy()->Step(states, &ws_, &one_);
  return Write(one_.data(), face_frame);
}

}  // namespace undriven
