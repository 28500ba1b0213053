#include "engine/nn/mlp.h"

#include <algorithm>
#include <cassert>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

constexpr float kLeakySlope = 0.01f;

Activation LayerActivation(int layer, int num_layers, Activation hidden, Activation output) {
  return layer + 1 == num_layers ? output : hidden;
}

}  // namespace

const char* ActivationName(Activation a) {
  switch (a) {
    case Activation::kIdentity:
      return "identity";
    case Activation::kRelu:
      return "relu";
    case Activation::kLeakyRelu:
      return "leaky_relu";
    case Activation::kTanh:
      return "tanh";
    case Activation::kSigmoid:
      return "sigmoid";
    case Activation::kElu:
      return "elu";
  }
  return "?";
}

bool ParseActivation(const std::string& name, Activation* a) {
  for (Activation c : {Activation::kIdentity, Activation::kRelu, Activation::kLeakyRelu,
                       Activation::kTanh, Activation::kSigmoid, Activation::kElu}) {
    if (name == ActivationName(c)) {
      *a = c;
      return true;
    }
  }
  return false;
}

void Activate(Activation a, Eigen::Ref<Eigen::MatrixXf> x) {
  switch (a) {
    case Activation::kIdentity:
      break;
    case Activation::kRelu:
      x = x.cwiseMax(0.0f);
      break;
    case Activation::kLeakyRelu:
      x = x.unaryExpr([](float v) { return v > 0 ? v : kLeakySlope * v; });
      break;
    case Activation::kTanh:
      x = x.array().tanh();
      break;
    case Activation::kSigmoid:
      x = (1.0f + (-x.array()).exp()).inverse();
      break;
    case Activation::kElu:
      x = x.unaryExpr([](float v) { return v > 0 ? v : std::expm1(v); });
      break;
  }
}

void ActivationBackward(Activation a, const Eigen::Ref<const Eigen::MatrixXf>& y,
                        Eigen::Ref<Eigen::MatrixXf> dy) {
  switch (a) {
    case Activation::kIdentity:
      break;
    case Activation::kRelu:
      dy = (y.array() > 0).select(dy, 0.0f);
      break;
    case Activation::kLeakyRelu:
      dy = (y.array() > 0).select(dy, kLeakySlope * dy);
      break;
    case Activation::kTanh:
      dy.array() *= 1.0f - y.array().square();
      break;
    case Activation::kSigmoid:
      dy.array() *= y.array() * (1.0f - y.array());
      break;
    case Activation::kElu:
      dy = (y.array() > 0).select(dy, dy.array() * (y.array() + 1.0f));
      break;
  }
}

Mlp::Mlp(const std::vector<int>& sizes, Activation hidden, Activation output, Rng* rng,
         float output_gain, const std::string& name)
    : name_(name), sizes_(sizes), hidden_(hidden), output_(output) {
  const int n = static_cast<int>(sizes.size()) - 1;
  for (int l = 0; l < n; ++l) {
    const int in = sizes[l], out = sizes[l + 1];
    Activation act = LayerActivation(l, n, hidden, output);
    bool relu_like =
        act == Activation::kRelu || act == Activation::kLeakyRelu || act == Activation::kElu;
    float limit = relu_like ? std::sqrt(6.0f / in) : std::sqrt(6.0f / (in + out));
    if (l + 1 == n) limit *= output_gain;
    Param w{absl::StrCat(name, ".", l, ".w"), Eigen::MatrixXf(out, in),
            Eigen::MatrixXf::Zero(out, in)};
    if (rng == nullptr) {
      w.value.setZero();
    } else {
      for (int i = 0; i < w.value.size(); ++i) {
        w.value.data()[i] = static_cast<float>((2.0 * rng->Uniform() - 1.0) * limit);
      }
    }
    Param b{absl::StrCat(name, ".", l, ".b"), Eigen::MatrixXf::Zero(out, 1),
            Eigen::MatrixXf::Zero(out, 1)};
    weights_.push_back(std::move(w));
    biases_.push_back(std::move(b));
  }
}

int64_t Mlp::MacsPerSample() const {
  int64_t m = 0;
  for (size_t l = 0; l + 1 < sizes_.size(); ++l)
    m += static_cast<int64_t>(sizes_[l]) * sizes_[l + 1];
  return m;
}

const Eigen::MatrixXf& Mlp::Forward(const Eigen::Ref<const Eigen::MatrixXf>& x,
                                    Cache* cache) const {
  const int n = num_layers();
  cache->outputs.resize(n + 1);
  cache->outputs[0] = x;
  for (int l = 0; l < n; ++l) {
    Eigen::MatrixXf& y = cache->outputs[l + 1];
    y.noalias() = weights_[l].value * cache->outputs[l];
    y.colwise() += biases_[l].value.col(0);
    Activate(LayerActivation(l, n, hidden_, output_), y);
  }
  return cache->outputs.back();
}

Eigen::MatrixXf Mlp::Backward(const Cache& cache, const Eigen::Ref<const Eigen::MatrixXf>& dy,
                              bool need_dx) {
  const int n = num_layers();
  Eigen::MatrixXf delta = dy;
  for (int l = n - 1; l >= 0; --l) {
    ActivationBackward(LayerActivation(l, n, hidden_, output_), cache.outputs[l + 1], delta);
    weights_[l].grad.noalias() += delta * cache.outputs[l].transpose();
    biases_[l].grad += delta.rowwise().sum();
    if (l > 0 || need_dx) {
      Eigen::MatrixXf prev = weights_[l].value.transpose() * delta;
      delta = std::move(prev);
    }
  }
  if (!need_dx) return Eigen::MatrixXf();
  return delta;
}

void Mlp::ZeroGrads(Grads* g) const {
  const size_t n = weights_.size();
  if (g->size() != 2 * n) g->resize(2 * n);
  for (size_t l = 0; l < n; ++l) {
    (*g)[2 * l].setZero(weights_[l].value.rows(), weights_[l].value.cols());
    (*g)[2 * l + 1].setZero(biases_[l].value.rows(), biases_[l].value.cols());
  }
}

Eigen::MatrixXf Mlp::Backward(const Cache& cache, const Eigen::Ref<const Eigen::MatrixXf>& dy,
                              Grads* g, bool need_dx) const {
  const int n = num_layers();
  Eigen::MatrixXf delta = dy;
  for (int l = n - 1; l >= 0; --l) {
    ActivationBackward(LayerActivation(l, n, hidden_, output_), cache.outputs[l + 1], delta);
    (*g)[2 * l].noalias() += delta * cache.outputs[l].transpose();
    (*g)[2 * l + 1] += delta.rowwise().sum();
    if (l > 0 || need_dx) {
      Eigen::MatrixXf prev = weights_[l].value.transpose() * delta;
      delta = std::move(prev);
    }
  }
  if (!need_dx) return Eigen::MatrixXf();
  return delta;
}

Eigen::MatrixXf Mlp::BackwardInput(const Cache& cache,
                                   const Eigen::Ref<const Eigen::MatrixXf>& dy) const {
  const int n = num_layers();
  Eigen::MatrixXf delta = dy;
  for (int l = n - 1; l >= 0; --l) {
    ActivationBackward(LayerActivation(l, n, hidden_, output_), cache.outputs[l + 1], delta);
    Eigen::MatrixXf prev = weights_[l].value.transpose() * delta;
    delta = std::move(prev);
  }
  return delta;
}

void Mlp::AddGrads(const Grads& g) {
  for (size_t l = 0; l < weights_.size(); ++l) {
    weights_[l].grad += g[2 * l];
    biases_[l].grad += g[2 * l + 1];
  }
}

namespace {

// True if `ws` holds one buffer per layer of `sizes`, each of the layer's
// width and at least `capacity` columns (a workspace may be shared by networks
// of other shapes, e.g. two models stepped by one engine thread).
bool Fits(const Mlp::Workspace& ws, const std::vector<int>& sizes, int capacity) {
  if (ws.capacity < capacity || ws.buffers.size() + 1 != sizes.size()) return false;
  for (size_t l = 0; l < ws.buffers.size(); ++l) {
    if (ws.buffers[l].rows() != sizes[l + 1]) return false;
  }
  return true;
}

}  // namespace

void Mlp::Reserve(int capacity, Workspace* ws) const {
  if (Fits(*ws, sizes_, capacity)) return;
  capacity = std::max(capacity, ws->capacity);
  ws->buffers.resize(num_layers());
  for (int l = 0; l < num_layers(); ++l) ws->buffers[l].resize(sizes_[l + 1], capacity);
  ws->capacity = capacity;
}

ColBlock Mlp::Infer(const Eigen::Ref<const Eigen::MatrixXf>& x, Workspace* ws,
                    const Eigen::MatrixXf* first_bias) const {
  const int b = static_cast<int>(x.cols());
  if (!Fits(*ws, sizes_, b)) Reserve(b, ws);
  const int n = num_layers();
  for (int l = 0; l < n; ++l) {
    auto y = ws->buffers[l].leftCols(b);
    if (l == 0) {
      y.noalias() = weights_[l].value * x;
    } else {
      y.noalias() = weights_[l].value * ws->buffers[l - 1].leftCols(b);
    }
    if (l == 0 && first_bias != nullptr) {
      y += first_bias->leftCols(b);
    } else {
      y.colwise() += biases_[l].value.col(0);
    }
    Activate(LayerActivation(l, n, hidden_, output_), y);
  }
  return ws->buffers[n - 1].leftCols(b);
}

Mlp Mlp::WithFirstLayer(Eigen::MatrixXf w, Eigen::VectorXf b) const {
  assert(w.rows() == weights_[0].value.rows() && b.size() == w.rows());
  Mlp m = *this;
  m.sizes_[0] = static_cast<int>(w.cols());
  m.weights_[0].grad = Eigen::MatrixXf::Zero(w.rows(), w.cols());
  m.weights_[0].value = std::move(w);
  m.biases_[0].value = std::move(b);
  return m;
}

std::vector<Param*> Mlp::Params() {
  std::vector<Param*> p;
  for (size_t l = 0; l < weights_.size(); ++l) {
    p.push_back(&weights_[l]);
    p.push_back(&biases_[l]);
  }
  return p;
}

void Mlp::ZeroGrad() {
  for (Param* p : Params()) p->grad.setZero();
}

void Mlp::SaveTo(TensorMap* tensors) const {
  for (size_t l = 0; l < weights_.size(); ++l) {
    (*tensors)[weights_[l].name] = weights_[l].value;
    (*tensors)[biases_[l].name] = biases_[l].value;
  }
}

absl::Status Mlp::LoadFrom(const TensorMap& tensors) {
  // Check every tensor before changing any, so a failed load changes nothing.
  for (const Param* p : const_cast<Mlp*>(this)->Params()) {
    auto it = tensors.find(p->name);
    if (it == tensors.end())
      return absl::InvalidArgumentError(absl::StrCat("missing tensor ", p->name));
    if (it->second.rows() != p->value.rows() || it->second.cols() != p->value.cols()) {
      return absl::InvalidArgumentError(absl::StrCat("tensor ", p->name, " is ", it->second.rows(),
                                                     "x", it->second.cols(), ", expected ",
                                                     p->value.rows(), "x", p->value.cols()));
    }
    if (!it->second.allFinite()) {
      return absl::InvalidArgumentError(absl::StrCat("tensor ", p->name, " has non-finite values"));
    }
  }
  for (Param* p : Params()) p->value = tensors.at(p->name);
  return absl::OkStatus();
}

}  // namespace undriven
