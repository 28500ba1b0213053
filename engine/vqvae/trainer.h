// Trains a VqVae on normalised frames with the loss of eq. 2:
//
//   L = ||x - D(z_q)||^2 + ||sg[z] - z_q||^2 + beta ||z - sg[z_q]||^2
//
// (each term a mean over its elements), with the straight-through gradient
// (dL/dz_q passed to z unchanged). The codebook starts from encoder outputs of
// the first batch, and codes unused over the last `reseed_window` steps (and over
// the tail of each epoch) are
// re-seeded from random encoder outputs of the current batch (as T2M-GPT and
// Bailando do) so the codebook does not collapse.
//
// Determinism: the frame order of epoch e depends only on (seed, e), so a run
// resumed from a checkpoint taken after epoch e reproduces the uninterrupted
// run; the thread count changes nothing (VqVaeTrainOptions::shards).
#ifndef UNDRIVEN_ENGINE_VQVAE_TRAINER_H_
#define UNDRIVEN_ENGINE_VQVAE_TRAINER_H_

#include <cstdint>
#include <memory>

#include "Eigen/Core"
#include "engine/nn/adam.h"
#include "engine/util/thread_pool.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {

struct VqVaeTrainOptions {
  int batch = 256;
  float lr = 1e-3f;
  uint64_t seed = 1;
  int reseed_window = 50;  // steps
  // Each step's batch is cut into `shards` fixed slices whose gradients are
  // computed on `threads` threads and summed in slice order: the same seed
  // trains the same model for any number of threads.
  int threads = 1;
  int shards = 8;
};

struct VqVaeEpochStats {
  int epoch = 0;
  double train_loss = 0;  // mean total loss over the epoch's steps
  double recon_mse = 0;   // after the epoch, over all frames (normalised units)
  double commit_mse = 0;  // ||z - z_q||^2 per latent element, after the epoch
  int codes_used = 0;     // distinct tokens over all frames, after the epoch
  double usage = 0;       // codes_used / K
  double perplexity = 0;  // exp(entropy of the token histogram)
  int reseeded = 0;       // codes re-seeded during the epoch
  double seconds = 0;
  double frames_per_second = 0;
};

// Token statistics of frames under a model: usage, perplexity, reconstruction;
// with a pool, its chunks of frames on the pool's threads (the same numbers).
VqVaeEpochStats EvaluateVqVae(const VqVae& model, const Eigen::MatrixXf& frames,
                              ThreadPool* pool = nullptr);

class VqVaeTrainer {
 public:
  // `model` must outlive the trainer.
  VqVaeTrainer(VqVae* model, const VqVaeTrainOptions& options);

  // One pass over `frames` (d x N, normalised) in a seeded random order.
  VqVaeEpochStats RunEpoch(const Eigen::MatrixXf& frames);

  int epochs_done() const { return epoch_; }
  // Optimiser state and epoch count, to resume.
  void SaveState(Checkpoint* ckpt) const;
  absl::Status LoadState(const Checkpoint& ckpt);

 private:
  float Step(const Eigen::MatrixXf& x, Rng* rng);
  void ReseedUnused(Rng* rng);

  VqVae* model_;
  VqVaeTrainOptions options_;
  std::unique_ptr<Adam> adam_;
  int epoch_ = 0;
  bool codebook_initialised_ = false;
  Eigen::VectorXi window_counts_;
  int window_steps_ = 0;
  int reseeded_ = 0;
  // One slice of a step's batch: its forward caches, gradients and losses.
  struct Shard {
    Mlp::Cache enc, dec;
    Mlp::Grads enc_grads, dec_grads;
    Eigen::MatrixXf z, codebook_grad;
    std::vector<int> tokens;
    double recon = 0, vq = 0;
  };
  std::vector<std::unique_ptr<Shard>> shards_;
  std::unique_ptr<ThreadPool> pool_;
  Eigen::MatrixXf z_;  // the last batch's encoder outputs (latent x B), for re-seeding
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_VQVAE_TRAINER_H_
