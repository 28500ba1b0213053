// Multi-layer perceptrons on Eigen, with batched forward and backward passes.
//
// Shapes: a batch is a matrix with one sample per column (features x batch,
// column-major). A layer computes y = act(W x + b), W out x in, b out x 1.
//
// Training: Forward(x, &cache) keeps what Backward needs in a caller-owned
// Cache, so one network can be applied many times before any backward pass —
// each step of an unrolled rollout keeps its own Cache, and the backward
// passes run in reverse (backpropagation through time). Backward adds into the
// parameters' `grad` (call ZeroGrad before a new batch) and returns d loss / d x.
//
// Inference: Infer(x, &workspace) writes into preallocated buffers and
// allocates nothing once the workspace has seen the batch size.
//
// Thread safety: const methods (Forward, Infer) are safe to call concurrently
// with separate caches / workspaces. Backward, ZeroGrad and optimiser steps
// mutate the parameters and need exclusive access.
#ifndef UNDRIVEN_ENGINE_NN_MLP_H_
#define UNDRIVEN_ENGINE_NN_MLP_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/status.h"
#include "engine/util/random.h"

namespace undriven {

using TensorMap = std::map<std::string, Eigen::MatrixXf>;
// Leading columns of a matrix (contiguous).
using ColBlock = Eigen::Block<Eigen::MatrixXf, Eigen::Dynamic, Eigen::Dynamic, true>;

enum class Activation { kIdentity, kRelu, kLeakyRelu, kTanh, kSigmoid, kElu };

const char* ActivationName(Activation a);
bool ParseActivation(const std::string& name, Activation* a);

// A trainable tensor and its accumulated gradient.
struct Param {
  std::string name;
  Eigen::MatrixXf value;
  Eigen::MatrixXf grad;
};

// Applies `a` in place.
void Activate(Activation a, Eigen::Ref<Eigen::MatrixXf> x);
// dy *= act'(.) expressed through the activation's output y.
void ActivationBackward(Activation a, const Eigen::Ref<const Eigen::MatrixXf>& y,
                        Eigen::Ref<Eigen::MatrixXf> dy);

class Mlp {
 public:
  struct Cache {
    std::vector<Eigen::MatrixXf> outputs;  // outputs[0] = input, outputs[l+1] = layer l's output
  };
  struct Workspace {
    std::vector<Eigen::MatrixXf> buffers;  // one per layer, out x capacity
    int capacity = 0;
    // PackedMlp's 16-bit fixed-point kernel: a layer input's integers and
    // each column's scale.
    std::vector<int16_t> quantized;
    std::vector<float> scales;
  };

  Mlp() = default;
  // sizes = {in, hidden..., out}. Hidden layers use `hidden`, the last `output`.
  // Weights: He-uniform for ReLU-like hidden layers, Glorot-uniform otherwise;
  // the last layer is scaled by `output_gain`; biases start at 0. With `rng`
  // null the weights are zeros, for a network about to be loaded (LoadFrom).
  Mlp(const std::vector<int>& sizes, Activation hidden, Activation output, Rng* rng,
      float output_gain = 1.0f, const std::string& name = "mlp");

  int in_dim() const { return sizes_.empty() ? 0 : sizes_.front(); }
  int out_dim() const { return sizes_.empty() ? 0 : sizes_.back(); }
  int num_layers() const { return static_cast<int>(weights_.size()); }
  const std::vector<int>& sizes() const { return sizes_; }
  Activation hidden_activation() const { return hidden_; }
  Activation output_activation() const { return output_; }
  const Eigen::MatrixXf& weight(int layer) const { return weights_[layer].value; }  // out x in
  const Eigen::MatrixXf& bias(int layer) const { return biases_[layer].value; }     // out x 1
  // A copy whose first layer is `w` (out0 x any inputs) and `b` (out0): an
  // equivalent network over a rearranged input.
  Mlp WithFirstLayer(Eigen::MatrixXf w, Eigen::VectorXf b) const;
  // Multiply-adds per sample.
  int64_t MacsPerSample() const;

  // Training forward. Returns a reference to cache->outputs.back().
  const Eigen::MatrixXf& Forward(const Eigen::Ref<const Eigen::MatrixXf>& x, Cache* cache) const;
  // Accumulates parameter gradients for d loss / d output = `dy`; returns d loss / d input
  // (skipped, returning an empty matrix, when `need_dx` is false).
  Eigen::MatrixXf Backward(const Cache& cache, const Eigen::Ref<const Eigen::MatrixXf>& dy,
                           bool need_dx = true);

  // Gradients held outside the network, one matrix per parameter in
  // Params() order: what a shard of a batch computes on its own thread
  // (const: the network is only read), added into the parameters' `grad` in
  // shard order by AddGrads (the same result for any number of threads).
  using Grads = std::vector<Eigen::MatrixXf>;
  // Zeroes `g`, shaped as the parameters (allocates only the first time).
  void ZeroGrads(Grads* g) const;
  // Backward, accumulating into `g` (sized by ZeroGrads) instead of `grad`.
  Eigen::MatrixXf Backward(const Cache& cache, const Eigen::Ref<const Eigen::MatrixXf>& dy,
                           Grads* g, bool need_dx = true) const;
  // d loss / d input only: no parameter gradient at all.
  Eigen::MatrixXf BackwardInput(const Cache& cache,
                                const Eigen::Ref<const Eigen::MatrixXf>& dy) const;
  void AddGrads(const Grads& g);

  // Inference without per-call allocation (after the first call at a batch size).
  // The result lives in the workspace until its next use.
  // `first_bias` (optional, out0 x >= batch): a bias per column for the first
  // layer, used instead of its own — an input-dependent bias precomputed by
  // the caller (LowLevelPolicy's per-token table).
  ColBlock Infer(const Eigen::Ref<const Eigen::MatrixXf>& x, Workspace* ws,
                 const Eigen::MatrixXf* first_bias = nullptr) const;
  // Sizes the workspace for batches up to `capacity`.
  void Reserve(int capacity, Workspace* ws) const;

  std::vector<Param*> Params();
  void ZeroGrad();

  // Tensors named "<name>.<layer>.w" / ".b".
  void SaveTo(TensorMap* tensors) const;
  // Loads tensors saved by SaveTo into a network of the same shape.
  absl::Status LoadFrom(const TensorMap& tensors);

 private:
  std::string name_;
  std::vector<int> sizes_;
  Activation hidden_ = Activation::kRelu;
  Activation output_ = Activation::kIdentity;
  std::vector<Param> weights_;
  std::vector<Param> biases_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_NN_MLP_H_
