#include "engine/tokens/token_source.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "absl/strings/str_cat.h"
#include "engine/nn/adam.h"

namespace undriven {

RandomTokens::RandomTokens(int codebook_size, int clip_frames, uint64_t seed, std::vector<double> weights)
    : k_(codebook_size), clip_(std::max(1, clip_frames)), rng_(seed) {
  if (static_cast<int>(weights.size()) == k_) {
    double acc = 0;
    for (double w : weights) cumulative_.push_back(acc += std::max(0.0, w));
    if (acc <= 0) cumulative_.clear();
  }
}

int RandomTokens::Next() {
  if (left_ == 0) {
    if (cumulative_.empty()) {
      token_ = static_cast<int>(rng_.Below(k_));
    } else {
      const double r = rng_.Uniform() * cumulative_.back();
      token_ = static_cast<int>(std::upper_bound(cumulative_.begin(), cumulative_.end(), r) - cumulative_.begin());
      token_ = std::min(token_, k_ - 1);
    }
    left_ = clip_;
  }
  --left_;
  return token_;
}

void ScriptedTokens::Push(const std::vector<std::pair<int, int>>& segments, bool replace) {
  if (replace) {
    queue_.clear();
    started_segment_ = false;
  }
  for (const auto& s : segments) queue_.push_back(s);
}

int ScriptedTokens::Next() {
  if (queue_.empty()) return -1;
  int token = queue_.front().first;
  started_segment_ = true;
  if (--queue_.front().second <= 0) {
    queue_.pop_front();
    started_segment_ = false;
  }
  return token;
}

bool ScriptedTokens::AtBoundary() const { return !started_segment_; }

int64_t ScriptedTokens::queued_frames() const {
  int64_t n = 0;
  for (const auto& s : queue_) n += s.second;
  return n;
}

std::vector<std::pair<int, int>> Segments(const std::vector<int>& tokens) {
  std::vector<std::pair<int, int>> out;
  for (int t : tokens) {
    if (!out.empty() && out.back().first == t) {
      ++out.back().second;
    } else {
      out.emplace_back(t, 1);
    }
  }
  return out;
}

TokenPrior::TokenPrior(int codebook_size, int context, int hidden, Rng* rng)
    : k_(codebook_size), context_(context),
      net_({codebook_size * context, hidden, codebook_size}, Activation::kRelu, Activation::kIdentity, rng, 1.0f,
           "prior.net") {}

absl::StatusOr<std::shared_ptr<const TokenPrior>> TokenPrior::FromCheckpoint(const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> k = ckpt.GetInt("prior.codebook_size"), l = ckpt.GetInt("prior.context"),
                          h = ckpt.GetInt("prior.hidden");
  for (const absl::Status& s : {k.status(), l.status(), h.status()}) {
    if (!s.ok()) return s;
  }
  if (*k < 2 || *k > 65536 || *l < 1 || *l > 64 || *h < 1 || *h > 16384) {
    return absl::InvalidArgumentError("prior config out of range");
  }
  auto p = std::make_shared<TokenPrior>(static_cast<int>(*k), static_cast<int>(*l), static_cast<int>(*h),
                                        nullptr);  // zeros, loaded next
  if (absl::Status s = p->net_.LoadFrom(ckpt.tensors); !s.ok()) return s;
  absl::StatusOr<const Eigen::MatrixXf*> d = ckpt.GetTensor("prior.durations");
  if (!d.ok()) return d.status();
  for (int i = 0; i < (*d)->size(); ++i) {
    float v = (*d)->data()[i];
    if (!(v >= 1 && v < 1e6)) return absl::InvalidArgumentError("prior.durations holds a bad duration");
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

void TokenPrior::Encode(const std::deque<int>& history, Eigen::Ref<Eigen::VectorXf> out) const {
  out.setZero();
  const int n = static_cast<int>(history.size());
  for (int i = 0; i < context_; ++i) {
    // Slot i holds the token (context - 1 - i) steps back; pad with the oldest.
    int back = context_ - 1 - i;
    int idx = n == 0 ? -1 : std::max(0, n - 1 - back);
    if (idx >= 0) out[i * k_ + history[idx]] = 1.0f;
  }
}

int TokenPrior::Sample(const std::deque<int>& history, int top_k, Rng* rng) const {
  Eigen::VectorXf x(k_ * context_);
  Encode(history, x);
  Mlp::Cache cache;
  Eigen::VectorXf logits = net_.Forward(x, &cache);
  std::vector<int> idx(k_);
  std::iota(idx.begin(), idx.end(), 0);
  top_k = std::max(1, std::min(top_k, k_));
  std::partial_sort(idx.begin(), idx.begin() + top_k, idx.end(), [&](int a, int b) { return logits[a] > logits[b]; });
  double mx = logits[idx[0]], total = 0;
  std::vector<double> p(top_k);
  for (int i = 0; i < top_k; ++i) total += p[i] = std::exp(logits[idx[i]] - mx);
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

AutoregressiveTokens::AutoregressiveTokens(std::shared_ptr<const TokenPrior> prior, int top_k, int first_token,
                                           uint64_t seed)
    : prior_(std::move(prior)), top_k_(top_k), rng_(seed), token_(first_token) {}

int AutoregressiveTokens::Next() {
  if (left_ == 0) {
    if (!first_) token_ = prior_->Sample(history_, top_k_, &rng_);
    first_ = false;
    history_.push_back(token_);
    while (static_cast<int>(history_.size()) > prior_->context()) history_.pop_front();
    left_ = prior_->SampleDuration(&rng_);
  }
  --left_;
  return token_;
}

double TrainTokenPrior(const std::vector<std::vector<int>>& sequences, const TokenPriorTrainOptions& options,
                       TokenPrior* prior) {
  const int K = prior->codebook_size(), L = prior->context();
  // Segment sequences, merging flicker (runs shorter than min_duration) into the previous segment.
  std::vector<std::vector<int>> seg_tokens;
  prior->durations().clear();
  for (const auto& seq : sequences) {
    std::vector<std::pair<int, int>> segs;
    for (const auto& s : Segments(seq)) {
      if (!segs.empty() && (s.second < options.min_duration || s.first == segs.back().first)) {
        segs.back().second += s.second;
      } else {
        segs.push_back(s);
      }
    }
    std::vector<int> toks;
    for (const auto& s : segs) {
      toks.push_back(s.first);
      prior->durations().push_back(s.second);
    }
    seg_tokens.push_back(toks);
  }
  prior->unigram().assign(K, 0.0);
  double n_frames = 0;
  for (const auto& seq : sequences) {
    for (int t : seq) prior->unigram()[t] += 1;
    n_frames += static_cast<double>(seq.size());
  }
  for (double& u : prior->unigram()) u /= std::max(1.0, n_frames);
  // Training pairs: (history of up to L segments, next segment token).
  std::vector<std::pair<std::deque<int>, int>> pairs;
  for (const auto& toks : seg_tokens) {
    std::deque<int> h;
    for (size_t i = 0; i < toks.size(); ++i) {
      if (!h.empty()) pairs.emplace_back(h, toks[i]);
      h.push_back(toks[i]);
      while (static_cast<int>(h.size()) > L) h.pop_front();
    }
  }
  if (pairs.empty()) return 0;
  Rng rng(options.seed);
  Adam adam(prior->net().Params(), {.lr = options.lr});
  const int B = std::min<int>(options.batch, static_cast<int>(pairs.size()));
  Eigen::MatrixXf x(K * L, B);
  std::vector<int> y(B);
  double last = 0;
  for (int e = 0; e < options.epochs; ++e) {
    std::vector<int> order(pairs.size());
    std::iota(order.begin(), order.end(), 0);
    for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[rng.Below(i)]);
    double loss = 0;
    int n = 0;
    for (size_t start = 0; start + B <= order.size(); start += B) {
      for (int b = 0; b < B; ++b) {
        prior->Encode(pairs[order[start + b]].first, x.col(b));
        y[b] = pairs[order[start + b]].second;
      }
      prior->net().ZeroGrad();
      Mlp::Cache cache;
      Eigen::MatrixXf logits = prior->net().Forward(x, &cache);
      Eigen::MatrixXf grad(K, B);
      for (int b = 0; b < B; ++b) {
        Eigen::VectorXf l = logits.col(b).array() - logits.col(b).maxCoeff();
        Eigen::VectorXf p = l.array().exp();
        p /= p.sum();
        loss -= std::log(std::max(1e-12f, p[y[b]]));
        p[y[b]] -= 1.0f;
        grad.col(b) = p / static_cast<float>(B);
      }
      n += B;
      prior->net().Backward(cache, grad, false);
      adam.Step();
    }
    last = loss / std::max(1, n);
  }
  return last;
}

}  // namespace undriven
