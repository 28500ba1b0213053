#include "engine/vqvae/trainer.h"

#include <chrono>
#include <cmath>
#include <numeric>
#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace undriven {

VqVaeEpochStats EvaluateVqVae(const VqVae& model, const Eigen::MatrixXf& frames, ThreadPool* pool) {
  VqVaeEpochStats s;
  const int K = model.codebook_size();
  const int64_t n = frames.cols();
  constexpr int kChunk = 4096;
  const int chunks = static_cast<int>((n + kChunk - 1) / kChunk);
  // Each chunk's counts and sums on its own, added in chunk order.
  struct Part {
    std::vector<int64_t> counts;
    double sq = 0, commit = 0;
  };
  std::vector<Part> parts(chunks);
  auto run = [&](int c) {
    Part& p = parts[c];
    p.counts.assign(K, 0);
    const int64_t start = static_cast<int64_t>(c) * kChunk;
    const int len = static_cast<int>(std::min<int64_t>(kChunk, n - start));
    auto x = frames.middleCols(start, len);
    Eigen::MatrixXf z = model.Encode(x);
    std::vector<int> tokens;
    std::vector<float> dist;
    model.Quantize(z, &tokens, &dist);
    for (int b = 0; b < len; ++b) {
      ++p.counts[tokens[b]];
      p.commit += dist[b];
      p.sq += (model.code_frames().col(tokens[b]) - x.col(b)).squaredNorm();
    }
  };
  if (pool != nullptr) {
    pool->ParallelFor(chunks, run);
  } else {
    for (int c = 0; c < chunks; ++c) run(c);
  }
  std::vector<int64_t> counts(K, 0);
  double sq = 0, commit = 0;
  for (const Part& p : parts) {
    for (int k = 0; k < K; ++k) counts[k] += p.counts[k];
    sq += p.sq;
    commit += p.commit;
  }
  double h = 0;
  for (int64_t c : counts) {
    if (c == 0) continue;
    ++s.codes_used;
    double p = static_cast<double>(c) / std::max<int64_t>(1, n);
    h -= p * std::log(p);
  }
  s.usage = static_cast<double>(s.codes_used) / K;
  s.perplexity = std::exp(h);
  s.recon_mse = sq / std::max<double>(1, static_cast<double>(n) * frames.rows());
  s.commit_mse = commit / std::max<double>(1, static_cast<double>(n) * model.config().latent);
  return s;
}

VqVaeTrainer::VqVaeTrainer(VqVae* model, const VqVaeTrainOptions& options)
    : model_(model), options_(options) {
  AdamOptions ao;
  ao.lr = options.lr;
  adam_ = std::make_unique<Adam>(model->Params(), ao);
  pool_ = std::make_unique<ThreadPool>(std::max(1, options.threads));
  window_counts_ = Eigen::VectorXi::Zero(model->codebook_size());
}

float VqVaeTrainer::Step(const Eigen::MatrixXf& x, Rng* rng) {
  VqVae& m = *model_;
  const int B = static_cast<int>(x.cols());
  const int kappa = m.config().latent, d = m.config().dim, K = m.codebook_size();
  const float beta = m.config().beta;
  const int S = std::max(1, std::min(options_.shards, B));
  if (static_cast<int>(shards_.size()) != S) {
    shards_.clear();
    for (int s = 0; s < S; ++s) shards_.push_back(std::make_unique<Shard>());
  }
  auto range = [&](int s) { return std::pair<int, int>(B * s / S, B * (s + 1) / S); };
  // Encode every slice, then (first step only) seed the codebook from the
  // whole batch's encodings.
  pool_->ParallelFor(S, [&](int s) {
    const auto [b0, b1] = range(s);
    shards_[s]->z = m.encoder().Forward(x.middleCols(b0, b1 - b0), &shards_[s]->enc);
  });
  z_.resize(kappa, B);
  for (int s = 0; s < S; ++s) z_.middleCols(range(s).first, shards_[s]->z.cols()) = shards_[s]->z;
  if (!codebook_initialised_) {
    for (int k = 0; k < K; ++k) m.codebook().value.col(k) = z_.col(rng->Below(B));
    codebook_initialised_ = true;
  }
  const float inv_rec = 1.0f / (static_cast<float>(d) * B);
  const float inv_lat = 1.0f / (static_cast<float>(kappa) * B);
  pool_->ParallelFor(S, [&](int s) {
    Shard& sh = *shards_[s];
    const auto [b0, b1] = range(s);
    const int n = b1 - b0;
    m.Quantize(sh.z, &sh.tokens);
    Eigen::MatrixXf zq(kappa, n);
    for (int b = 0; b < n; ++b) zq.col(b) = m.codebook().value.col(sh.tokens[b]);
    const Eigen::MatrixXf& xhat = m.decoder().Forward(zq, &sh.dec);
    const Eigen::MatrixXf diff = xhat - x.middleCols(b0, n);
    sh.recon = diff.squaredNorm() * inv_rec;
    const Eigen::MatrixXf zdiff = sh.z - zq;  // kappa x n
    sh.vq = zdiff.squaredNorm() * inv_lat;
    // Read only (const): each slice's gradients go to its own Grads.
    const Mlp& enc = m.encoder();
    const Mlp& dec = m.decoder();
    dec.ZeroGrads(&sh.dec_grads);
    enc.ZeroGrads(&sh.enc_grads);
    const Eigen::MatrixXf dzq = dec.Backward(sh.dec, 2.0f * inv_rec * diff, &sh.dec_grads);
    // Straight-through: the decoder's gradient at z_q flows to z; plus the commitment term.
    const Eigen::MatrixXf dz = dzq + (2.0f * beta * inv_lat) * zdiff;
    enc.Backward(sh.enc, dz, &sh.enc_grads, /*need_dx=*/false);
    // Codebook term ||sg[z] - z_q||^2 pulls each used code towards its encodings.
    sh.codebook_grad = Eigen::MatrixXf::Zero(kappa, K);
    for (int b = 0; b < n; ++b)
      sh.codebook_grad.col(sh.tokens[b]) -= (2.0f * inv_lat) * zdiff.col(b);
  });
  // Summed in slice order: the same for any number of threads.
  for (Param* p : m.Params()) p->grad.setZero();
  double recon = 0, vq = 0;
  for (const std::unique_ptr<Shard>& sh : shards_) {
    m.encoder().AddGrads(sh->enc_grads);
    m.decoder().AddGrads(sh->dec_grads);
    m.codebook().grad += sh->codebook_grad;
    for (int t : sh->tokens) ++window_counts_[t];
    recon += sh->recon;
    vq += sh->vq;
  }
  adam_->Step();
  if (++window_steps_ >= options_.reseed_window) ReseedUnused(rng);
  return static_cast<float>(recon + vq * (1.0f + beta));
}

void VqVaeTrainer::ReseedUnused(Rng* rng) {
  VqVae& m = *model_;
  // Encoder outputs of the last batch: where the data is now.
  const Eigen::MatrixXf& z = z_;
  for (int k = 0; k < m.codebook_size(); ++k) {
    if (window_counts_[k] != 0) continue;
    m.codebook().value.col(k) = z.col(rng->Below(z.cols()));
    for (int i = 0; i < m.config().latent; ++i) {
      m.codebook().value(i, k) += 0.01f * static_cast<float>(rng->Normal());
    }
    ++reseeded_;
  }
  window_counts_.setZero();
  window_steps_ = 0;
}

VqVaeEpochStats VqVaeTrainer::RunEpoch(const Eigen::MatrixXf& frames) {
  auto t0 = std::chrono::steady_clock::now();
  const int64_t n = frames.cols();
  Rng rng(options_.seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(epoch_) + 1);
  std::vector<int64_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  for (int64_t i = n; i > 1; --i) std::swap(order[i - 1], order[rng.Below(i)]);
  reseeded_ = 0;
  // The re-seeding window restarts with each epoch so an epoch depends only on
  // the model, the optimiser state and (seed, epoch): resuming is exact.
  window_counts_.setZero();
  window_steps_ = 0;
  double loss_sum = 0;
  int steps = 0;
  Eigen::MatrixXf x(frames.rows(), options_.batch);
  for (int64_t start = 0; start + options_.batch <= n; start += options_.batch) {
    for (int b = 0; b < options_.batch; ++b) x.col(b) = frames.col(order[start + b]);
    loss_sum += Step(x, &rng);
    ++steps;
  }
  // The epoch's last, partial window still counts (short epochs would never re-seed).
  if (window_steps_ >= options_.reseed_window / 4 && steps > 0) ReseedUnused(&rng);
  model_->RefreshCodeFrames();
  ++epoch_;
  VqVaeEpochStats s = EvaluateVqVae(*model_, frames, pool_.get());
  s.epoch = epoch_;
  s.train_loss = loss_sum / std::max(1, steps);
  s.reseeded = reseeded_;
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  s.frames_per_second = static_cast<double>(steps) * options_.batch / std::max(1e-9, s.seconds);
  return s;
}

void VqVaeTrainer::SaveState(Checkpoint* ckpt) const {
  adam_->SaveTo("train.vqvae.adam", &ckpt->tensors);
  ckpt->config["train.vqvae.epochs_done"] = absl::StrCat(epoch_);
}

absl::Status VqVaeTrainer::LoadState(const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> e = ckpt.GetInt("train.vqvae.epochs_done");
  if (!e.ok()) return e.status();
  if (absl::Status s = adam_->LoadFrom("train.vqvae.adam", ckpt.tensors); !s.ok()) return s;
  epoch_ = static_cast<int>(*e);
  codebook_initialised_ = true;
  return absl::OkStatus();
}

}  // namespace undriven
