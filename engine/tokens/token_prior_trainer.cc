#include "engine/tokens/token_prior_trainer.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "engine/nn/adam.h"
#include "engine/tokens/token_source.h"

namespace undriven {

double TrainTokenPrior(const std::vector<std::vector<int>>& sequences,
                       const TokenPriorTrainOptions& options, TokenPrior* prior) {
  const int K = prior->codebook_size(), L = prior->context();
  // Segment sequences, merging flicker (runs shorter than min_duration) into the previous segment.
  std::vector<std::vector<int>> seg_tokens;
  prior->durations().clear();
  for (const auto& seq : sequences) {
    const std::vector<std::pair<int, int>> segs = SegmentsWithoutFlicker(seq, options.min_duration);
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
