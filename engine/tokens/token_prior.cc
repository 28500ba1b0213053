#include "engine/tokens/token_prior.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "absl/strings/str_cat.h"

namespace undriven {

TokenPrior::TokenPrior(int codebook_size, int context, int hidden, Rng* rng)
    : k_(codebook_size),
      context_(context),
      net_({codebook_size * context, hidden, codebook_size}, Activation::kRelu,
           Activation::kIdentity, rng, 1.0f, "prior.net") {}

absl::StatusOr<std::shared_ptr<const TokenPrior>> TokenPrior::FromCheckpoint(
    const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> k = ckpt.GetInt("prior.codebook_size"), l = ckpt.GetInt("prior.context"),
                          h = ckpt.GetInt("prior.hidden");
  for (const absl::Status& s : {k.status(), l.status(), h.status()}) {
    if (!s.ok()) return s;
  }
  if (*k < 2 || *k > 65536 || *l < 1 || *l > 64 || *h < 1 || *h > 16384) {
    return absl::InvalidArgumentError("prior config out of range");
  }
  auto p =
      std::make_shared<TokenPrior>(static_cast<int>(*k), static_cast<int>(*l), static_cast<int>(*h),
                                   nullptr);  // zeros, loaded next
  if (absl::Status s = p->net_.LoadFrom(ckpt.tensors); !s.ok()) return s;
  absl::StatusOr<const Eigen::MatrixXf*> d = ckpt.GetTensor("prior.durations");
  if (!d.ok()) return d.status();
  for (int i = 0; i < (*d)->size(); ++i) {
    float v = (*d)->data()[i];
    if (!(v >= 1 && v < 1e6))
      return absl::InvalidArgumentError("prior.durations holds a bad duration");
    p->durations_.push_back(static_cast<int>(v));
  }
  if (p->durations_.empty()) return absl::InvalidArgumentError("prior.durations is empty");
  if (auto u = ckpt.tensors.find("prior.unigram"); u != ckpt.tensors.end()) {
    if (u->second.size() != p->k_ || !u->second.allFinite() || u->second.minCoeff() < 0) {
      return absl::InvalidArgumentError("prior.unigram must hold K non-negative values");
    }
    for (int i = 0; i < p->k_; ++i) p->unigram_.push_back(u->second.data()[i]);
  }
  return std::shared_ptr<const TokenPrior>(std::move(p));
}

void TokenPrior::SaveTo(Checkpoint* ckpt) const {
  ckpt->config["prior.codebook_size"] = absl::StrCat(k_);
  ckpt->config["prior.context"] = absl::StrCat(context_);
  ckpt->config["prior.hidden"] = absl::StrCat(net_.sizes()[1]);
  net_.SaveTo(&ckpt->tensors);
  Eigen::MatrixXf d(1, durations_.size());
  for (size_t i = 0; i < durations_.size(); ++i) d(0, i) = static_cast<float>(durations_[i]);
  ckpt->tensors["prior.durations"] = d;
  if (static_cast<int>(unigram_.size()) == k_) {
    Eigen::MatrixXf u(1, k_);
    for (int i = 0; i < k_; ++i) u(0, i) = static_cast<float>(unigram_[i]);
    ckpt->tensors["prior.unigram"] = u;
  }
}

int TokenPrior::SlotToken(const std::deque<int>& history, int slot) const {
  // Slot i holds the token (context - 1 - i) steps back; pad with the oldest.
  const int n = static_cast<int>(history.size());
  return n == 0 ? -1 : history[std::max(0, n - 1 - (context_ - 1 - slot))];
}

void TokenPrior::Encode(const std::deque<int>& history, Eigen::Ref<Eigen::VectorXf> out) const {
  out.setZero();
  for (int i = 0; i < context_; ++i) {
    const int token = SlotToken(history, i);
    if (token >= 0) out[i * k_ + token] = 1.0f;
  }
}

int TokenPrior::Sample(const std::deque<int>& history, int top_k, double temperature,
                       Rng* rng) const {
  // The input is one-hot per context slot (Encode), so the first layer is its
  // bias plus one weight column per slot — `context` column adds instead of
  // a (K * context)-wide product (the face's prior: 1,024 adds for 65,536
  // multiply-adds). The buffers are per thread: a serving tick samples for
  // many sessions and allocates nothing once warm.
  thread_local Eigen::MatrixXf h, next;
  thread_local std::vector<int> idx;
  thread_local std::vector<double> p;
  const Eigen::MatrixXf& w0 = net_.weight(0);
  h = net_.bias(0);
  for (int i = 0; i < context_; ++i) {
    const int token = SlotToken(history, i);  // as Encode sets its one-hot slots
    if (token >= 0) h.col(0) += w0.col(i * k_ + token);
  }
  const int layers = net_.num_layers();
  Activate(layers == 1 ? net_.output_activation() : net_.hidden_activation(), h);
  for (int l = 1; l < layers; ++l) {
    next.resize(net_.weight(l).rows(), 1);
    next.noalias() = net_.weight(l) * h;
    next += net_.bias(l);
    Activate(l + 1 == layers ? net_.output_activation() : net_.hidden_activation(), next);
    std::swap(h, next);
  }
  const auto logits = h.col(0);
  idx.resize(k_);
  std::iota(idx.begin(), idx.end(), 0);
  top_k = std::max(1, std::min(top_k, k_));
  std::partial_sort(idx.begin(), idx.begin() + top_k, idx.end(),
                    [&](int a, int b) { return logits[a] > logits[b]; });
  double mx = logits[idx[0]], total = 0;
  p.resize(top_k);
  const double inv_t = 1.0 / temperature;
  for (int i = 0; i < top_k; ++i) total += p[i] = std::exp((logits[idx[i]] - mx) * inv_t);
  double r = rng->Uniform() * total;
  for (int i = 0; i < top_k; ++i) {
    r -= p[i];
    if (r <= 0) return idx[i];
  }
  return idx[top_k - 1];
}

int TokenPrior::SampleDuration(Rng* rng) const {
  return durations_.empty() ? 20 : durations_[rng->Below(durations_.size())];
}

}  // namespace undriven
