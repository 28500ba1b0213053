#include "engine/nn/adam.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace undriven {

Adam::Adam(std::vector<Param*> params, const AdamOptions& options)
    : params_(std::move(params)), options_(options) {
  for (Param* p : params_) {
    m_.push_back(Eigen::MatrixXf::Zero(p->value.rows(), p->value.cols()));
    v_.push_back(Eigen::MatrixXf::Zero(p->value.rows(), p->value.cols()));
  }
}

float Adam::Step() {
  double sq = 0;
  for (Param* p : params_) sq += p->grad.cast<double>().squaredNorm();
  const float norm = static_cast<float>(std::sqrt(sq));
  float scale = 1.0f;
  if (options_.max_grad_norm > 0 && norm > options_.max_grad_norm) {
    scale = options_.max_grad_norm / (norm + 1e-12f);
  }
  ++t_;
  const float b1 = options_.beta1, b2 = options_.beta2;
  const float c1 = 1.0f - std::pow(b1, static_cast<float>(t_));
  const float c2 = 1.0f - std::pow(b2, static_cast<float>(t_));
  const float step = options_.lr * std::sqrt(c2) / c1;
  for (size_t i = 0; i < params_.size(); ++i) {
    Param* p = params_[i];
    m_[i] = b1 * m_[i] + (1.0f - b1) * scale * p->grad;
    v_[i] = b2 * v_[i] + (1.0f - b2) * (scale * p->grad).cwiseAbs2();
    p->value.array() -= step * m_[i].array() / (v_[i].array().sqrt() + options_.eps);
  }
  return norm;
}

void Adam::SaveTo(const std::string& prefix, TensorMap* tensors) const {
  for (size_t i = 0; i < params_.size(); ++i) {
    (*tensors)[absl::StrCat(prefix, ".m.", params_[i]->name)] = m_[i];
    (*tensors)[absl::StrCat(prefix, ".v.", params_[i]->name)] = v_[i];
  }
  (*tensors)[prefix + ".t"] = Eigen::MatrixXf::Constant(1, 1, static_cast<float>(t_));
}

absl::Status Adam::LoadFrom(const std::string& prefix, const TensorMap& tensors) {
  auto t = tensors.find(prefix + ".t");
  if (t == tensors.end() || t->second.size() != 1) {
    return absl::InvalidArgumentError(absl::StrCat("missing optimiser step count ", prefix, ".t"));
  }
  std::vector<Eigen::MatrixXf> m(params_.size()), v(params_.size());
  for (size_t i = 0; i < params_.size(); ++i) {
    auto mi = tensors.find(absl::StrCat(prefix, ".m.", params_[i]->name));
    auto vi = tensors.find(absl::StrCat(prefix, ".v.", params_[i]->name));
    if (mi == tensors.end() || vi == tensors.end() ||
        mi->second.size() != params_[i]->value.size() ||
        vi->second.size() != params_[i]->value.size()) {
      return absl::InvalidArgumentError(
          absl::StrCat("optimiser state for ", params_[i]->name, " missing or misshapen"));
    }
    m[i] = mi->second;
    v[i] = vi->second;
  }
  m_ = std::move(m);
  v_ = std::move(v);
  t_ = static_cast<int64_t>(t->second(0, 0));
  return absl::OkStatus();
}

}  // namespace undriven
