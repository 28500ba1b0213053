#include "engine/baselines/ar_baseline.h"

#include "absl/strings/str_cat.h"
#include "engine/nn/adam.h"

namespace undriven {
namespace {

std::vector<int> Sizes(int dim, int window, int hidden, int layers) {
  std::vector<int> s = {dim * window};
  for (int i = 0; i < layers; ++i) s.push_back(hidden);
  s.push_back(dim);
  return s;
}

}  // namespace

ArBaseline::ArBaseline(int dim, int window, int hidden, int layers, Rng* rng)
    : dim_(dim),
      window_(window),
      net_(Sizes(dim, window, hidden, layers), Activation::kRelu, Activation::kIdentity, rng, 0.1f,
           "ar.net"),
      residual_std_(Eigen::VectorXf::Zero(dim)) {}

absl::StatusOr<ArBaseline> ArBaseline::FromCheckpoint(const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> w = ckpt.GetInt("ar.window"), h = ckpt.GetInt("ar.hidden"),
                          l = ckpt.GetInt("ar.layers");
  for (const absl::Status& s : {w.status(), h.status(), l.status()}) {
    if (!s.ok()) return s;
  }
  Rng rng(0);
  ArBaseline m(ckpt.spec.dim(), static_cast<int>(*w), static_cast<int>(*h), static_cast<int>(*l),
               &rng);
  if (absl::Status s = m.net_.LoadFrom(ckpt.tensors); !s.ok()) return s;
  absl::StatusOr<const Eigen::MatrixXf*> r = ckpt.GetTensor("ar.residual_std");
  if (!r.ok()) return r.status();
  if ((*r)->size() != m.dim_)
    return absl::InvalidArgumentError("ar.residual_std has the wrong size");
  m.residual_std_ = Eigen::Map<const Eigen::VectorXf>((*r)->data(), m.dim_);
  return m;
}

void ArBaseline::SaveTo(Checkpoint* ckpt) const {
  ckpt->config["ar.window"] = absl::StrCat(window_);
  ckpt->config["ar.hidden"] = absl::StrCat(net_.sizes()[1]);
  ckpt->config["ar.layers"] = absl::StrCat(net_.num_layers() - 1);
  net_.SaveTo(&ckpt->tensors);
  ckpt->tensors["ar.residual_std"] = residual_std_;
}

double ArBaseline::Train(const std::vector<MotionClip>& clips, int steps, int batch, float lr,
                         uint64_t seed) {
  WindowSampler sampler(&clips, window_ + 1);
  Rng rng(seed);
  Adam adam(net_.Params(), {.lr = lr});
  Eigen::MatrixXf x(dim_ * window_, batch), y(dim_, batch), w(dim_, window_ + 1);
  Eigen::VectorXd sq = Eigen::VectorXd::Zero(dim_);
  double mse = 0;
  for (int s = 0; s < steps; ++s) {
    for (int b = 0; b < batch; ++b) {
      sampler.Copy(sampler.Sample(&rng), w);
      x.col(b) = Eigen::Map<const Eigen::VectorXf>(w.data(), dim_ * window_);
      y.col(b) = w.col(window_) - w.col(window_ - 1);
    }
    net_.ZeroGrad();
    Mlp::Cache c;
    Eigen::MatrixXf err = net_.Forward(x, &c) - y;
    mse = err.squaredNorm() / err.size();
    if (s >= steps - 50) sq += err.cast<double>().array().square().matrix().rowwise().sum();
    net_.Backward(c, err * (2.0f / err.size()), false);
    adam.Step();
  }
  residual_std_ = (sq / (50.0 * batch)).cwiseSqrt().cast<float>();
  return mse;
}

std::vector<Eigen::MatrixXf> ArBaseline::Generate(const std::vector<MotionClip>& start_clips,
                                                  int seqs, int length, bool sample,
                                                  uint64_t seed) const {
  WindowSampler sampler(&start_clips, window_);
  Rng rng(seed);
  Eigen::MatrixXf windows(dim_ * window_, seqs);
  Eigen::MatrixXf w(dim_, window_);
  for (int i = 0; i < seqs; ++i) {
    sampler.Copy(sampler.Sample(&rng), w);
    windows.col(i) = Eigen::Map<const Eigen::VectorXf>(w.data(), dim_ * window_);
  }
  std::vector<Eigen::MatrixXf> out(seqs, Eigen::MatrixXf(dim_, length));
  Mlp::Workspace ws;
  for (int t = 0; t < length; ++t) {
    Eigen::MatrixXf delta = net_.Infer(windows, &ws);
    for (int i = 0; i < seqs; ++i) {
      Eigen::VectorXf x = windows.col(i).tail(dim_) + delta.col(i);
      if (sample) {
        for (int k = 0; k < dim_; ++k) x[k] += residual_std_[k] * static_cast<float>(rng.Normal());
      }
      out[i].col(t) = x;
      Eigen::VectorXf shifted = windows.col(i).tail(dim_ * (window_ - 1));
      windows.col(i).head(dim_ * (window_ - 1)) = shifted;
      windows.col(i).tail(dim_) = x;
    }
  }
  return out;
}

}  // namespace undriven
