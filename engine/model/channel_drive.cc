#include "engine/model/channel_drive.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "engine/policy/policy.h"

namespace undriven {
namespace {

// A follower's token is kept while it or the source's fits within this
// factor of the best entry's distance, and held at least kMinHold frames.
constexpr double kTokenSlack = 1.25;
constexpr int kMinHold = 4;
// The catch-up step in units of the policy's step bound (4 std of the
// data's frame-to-frame change): 1.5 std (the face data's p99 is 1.9-3 std
// of its change, by channel: RESULTS §12).
constexpr float kCatchUpOfBound = 0.375f;

// From `from` towards `to` by at most `step`; exactly `to` once within it.
float StepTowards(float from, float to, float step) {
  return std::abs(to - from) <= step ? to : from + std::copysign(step, to - from);
}

}  // namespace

absl::Status DrivenSamples::Push(const ChannelPush& push, double now) {
  if (push.release) {
    channels_.clear();
    samples_.clear();
    newest_ = -1e300;
    return absl::OkStatus();
  }
  const bool same = push.channels.empty() || push.channels == channels_;
  const std::vector<int>& channels = push.channels.empty() ? channels_ : push.channels;
  if (channels.empty()) {
    return absl::InvalidArgumentError("channels: the first push of a drive names its channels");
  }
  const size_t C = channels.size();
  if (!push.times.empty()) {
    if (same && push.times.front() < newest_) {
      return absl::InvalidArgumentError(
          absl::StrCat("time codes go backwards: ", push.times.front(), " s after ", newest_,
                       " s (each push's time codes start at or after the last one's)"));
    }
    if (push.times.back() > now + kMaxAheadSeconds) {
      return absl::InvalidArgumentError(absl::StrCat("time code ", push.times.back(),
                                                     " s is more than ", kMaxAheadSeconds,
                                                     " s ahead of the stream (", now, " s)"));
    }
  }
  const size_t kept = same ? samples_.size() : 0;
  const size_t adding = push.times.empty() ? 1 : push.times.size();
  if (push.values.size() != adding * C) {
    return absl::InvalidArgumentError(absl::StrCat("values holds ", push.values.size(),
                                                   " numbers, not ", adding, " samples x ", C,
                                                   " driven channels = ", adding * C));
  }
  if (kept + adding > static_cast<size_t>(kMaxPending)) {
    return absl::ResourceExhaustedError(absl::StrCat("a drive holds at most ", kMaxPending,
                                                     " samples waiting; ", kept,
                                                     " wait and this push adds ", adding));
  }
  if (!same) {
    channels_ = push.channels;
    samples_.clear();
    newest_ = -1e300;
  }
  hold_ = push.hold_seconds > 0 ? push.hold_seconds : kDefaultHoldSeconds;
  for (size_t f = 0; f < adding; ++f) {
    // No time codes: one sample for the next frame made (a tracker's "now"),
    // never before the newest one.
    const double t = push.times.empty() ? std::max(now, newest_) : push.times[f];
    samples_.push_back(
        {t, Eigen::Map<const Eigen::VectorXf>(push.values.data() + f * C, static_cast<int>(C))});
    newest_ = t;
  }
  return absl::OkStatus();
}

void DrivenSamples::At(double t, DrivenTargets* out) {
  out->channels.clear();
  // Keep the newest sample at or before t and everything after it.
  while (samples_.size() >= 2 && samples_[1].time <= t) samples_.pop_front();
  if (samples_.empty() || samples_.front().time > t) return;
  const Sample& a = samples_.front();
  if (samples_.size() >= 2 && samples_[1].time - a.time <= hold_) {
    const Sample& b = samples_[1];
    const float w = static_cast<float>((t - a.time) / (b.time - a.time));
    out->channels = channels_;  // into the storage it has: no allocation per frame
    out->values = a.values + w * (b.values - a.values);
    return;
  }
  if (t - a.time <= hold_ + 1e-9) {  // a late or missing sample: hold the last one
    out->channels = channels_;
    out->values = a.values;
    return;
  }
  if (samples_.size() == 1) samples_.clear();  // released: generation takes the channels back
}

ChannelFollower::ChannelFollower(const MotionModel& model)
    : codes_(model.vqvae().code_frames()),
      mean_(model.norm().mean),
      std_(model.norm().std),
      caught_up_(static_cast<size_t>(model.dim()), 0),
      driven_(static_cast<size_t>(model.dim()), 0),
      releasing_now_(static_cast<size_t>(model.dim()), 0) {
  const int d = model.dim();
  lo_ = Eigen::VectorXf::Constant(d, -1e30f);
  hi_ = Eigen::VectorXf::Constant(d, 1e30f);
  if (const std::shared_ptr<const OutputStats>& s = model.output_stats(); s && s->lo.size() == d) {
    lo_ = s->lo;
    hi_ = s->hi;
  }
  step_ = model.has_policy()
              ? Eigen::VectorXf(model.policy()->bound().cwiseProduct(std_) * kCatchUpOfBound)
              : Eigen::VectorXf(std_);
}

void ChannelFollower::SetTargets(const DrivenTargets& targets) {
  targets_.channels = targets.channels;  // copies into the storage it has
  targets_.values = targets.values;
  std::vector<uint8_t>& now = scratch_;
  now.assign(driven_.size(), 0);
  for (int c : targets_.channels) now[static_cast<size_t>(c)] = 1;
  for (size_t c = 0; c < driven_.size(); ++c) {
    if (now[c]) {
      if (!driven_[c]) caught_up_[c] = 0;  // a drive that starts (again) catches up
      releasing_ -= releasing_now_[c];
      releasing_now_[c] = 0;
    } else if (driven_[c] && !releasing_now_[c]) {
      releasing_now_[c] = 1;  // generation takes it back from where it is
      ++releasing_;
    }
  }
  driven_.swap(now);
  if (targets_.empty()) {
    chosen_ = -1;
    return;
  }
  target_norm_.resize(static_cast<Eigen::Index>(targets_.channels.size()));
  for (size_t i = 0; i < targets_.channels.size(); ++i) {
    const int c = targets_.channels[i];
    target_norm_[static_cast<Eigen::Index>(i)] =
        (targets_.values[static_cast<Eigen::Index>(i)] - mean_[c]) / std_[c];
  }
}

double ChannelFollower::Distance(int token) const {
  double d = 0;
  for (size_t i = 0; i < targets_.channels.size(); ++i) {
    const double e =
        codes_(targets_.channels[i], token) - target_norm_[static_cast<Eigen::Index>(i)];
    d += e * e;
  }
  return d;
}

int ChannelFollower::ChooseToken(int proposed) {
  if (targets_.empty() || codes_.cols() == 0) return proposed;
  int best = 0;
  double best_d = Distance(0);
  for (int k = 1; k < codes_.cols(); ++k) {
    const double dk = Distance(k);
    if (dk < best_d) {
      best_d = dk;
      best = k;
    }
  }
  const double slack = kTokenSlack * best_d + 1e-9;
  if (chosen_ >= 0 && (held_ < kMinHold || Distance(chosen_) <= slack)) {
    ++held_;
    return chosen_;
  }
  if (proposed >= 0 && proposed < codes_.cols() && Distance(proposed) <= slack) {
    chosen_ = -1;
    return proposed;
  }
  chosen_ = best;
  held_ = 1;
  return best;
}

void ChannelFollower::Apply(float* raw, const Eigen::VectorXf& previous,
                            Eigen::Ref<Eigen::VectorXf> window_col) {
  const bool have_previous = previous.size() == lo_.size();
  applied_.clear();
  for (size_t i = 0; i < targets_.channels.size(); ++i) {
    const int c = targets_.channels[i];
    const size_t u = static_cast<size_t>(c);
    const float target = std::clamp(targets_.values[static_cast<Eigen::Index>(i)], lo_[c], hi_[c]);
    float v = target;
    if (!caught_up_[u] && have_previous) {
      v = StepTowards(previous[c], target, step_[c]);
      caught_up_[u] = v == target;
    }
    raw[c] = v;
    window_col[c] = (v - mean_[c]) / std_[c];
    applied_.emplace_back(c, v);
  }
  if (releasing_ == 0 || !have_previous) return;
  // Released channels: from their last driven value to what the policy
  // makes, by at most the step, then the policy's own.
  for (size_t u = 0; u < releasing_now_.size(); ++u) {
    if (!releasing_now_[u]) continue;
    const int c = static_cast<int>(u);
    const float v = StepTowards(previous[c], raw[c], step_[c]);
    if (v == raw[c]) {
      releasing_now_[u] = 0;
      --releasing_;
    }
    raw[c] = v;
    window_col[c] = (v - mean_[c]) / std_[c];
    applied_.emplace_back(c, v);
  }
}

void ChannelFollower::Reapply(float* raw) const {
  for (const auto& [c, v] : applied_) raw[c] = v;
}

}  // namespace undriven
