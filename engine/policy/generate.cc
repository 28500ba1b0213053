#include "engine/policy/generate.h"

namespace undriven {

Rollouts GeneratePolicyRollouts(const LowLevelPolicy& policy,
                                const std::vector<MotionClip>& start_clips, int seqs, int length,
                                const TokenSourceFactory& tokens, uint64_t seed) {
  const int W = policy.config().window, d = policy.config().dim;
  WindowSampler sampler(&start_clips, W);
  Rng rng(seed);
  Rollouts r;
  std::vector<std::unique_ptr<TokenSource>> sources;
  std::vector<PolicyState> states;
  Eigen::MatrixXf window(d, W);
  for (int i = 0; i < seqs; ++i) {
    sources.push_back(tokens(i));
    if (sampler.num_windows() > 0) {
      sampler.Copy(sampler.Sample(&rng), window);
    } else {
      window.setZero();
    }
    states.push_back(policy.NewState(rng.Next(), 0, window));
    r.frames.emplace_back(d, length);
    r.tokens.emplace_back(length);
  }
  std::vector<PolicyState*> ptrs;
  for (auto& s : states) ptrs.push_back(&s);
  LowLevelPolicy::Workspace ws;
  Eigen::MatrixXf out(d, seqs);
  for (int t = 0; t < length; ++t) {
    for (int i = 0; i < seqs; ++i) {
      int tok = sources[i]->Next();
      states[i].token = tok < 0 ? states[i].token : tok;
      r.tokens[i][t] = states[i].token;
    }
    policy.Step(ptrs, &ws, &out);
    for (int i = 0; i < seqs; ++i) r.frames[i].col(t) = out.col(i);
  }
  return r;
}

double HitRate(const VqVae& vqvae, const Rollouts& r) {
  double hits = 0, total = 0;
  for (size_t i = 0; i < r.frames.size(); ++i) {
    std::vector<int> got = vqvae.Tokenize(r.frames[i]);
    for (size_t t = 0; t < got.size(); ++t) hits += got[t] == r.tokens[i][t];
    total += static_cast<double>(got.size());
  }
  return total > 0 ? hits / total : 0;
}

}  // namespace undriven
