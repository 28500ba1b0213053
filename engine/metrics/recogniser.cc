#include "engine/metrics/recogniser.h"

#include <algorithm>
#include <cmath>

#include "Eigen/LU"
#include "Eigen/SVD"
#include "absl/strings/match.h"
#include "engine/data/body_features.h"

namespace undriven {

Eigen::VectorXd WindowStats(const Eigen::MatrixXd& frames, int start, int length) {
  const Eigen::MatrixXd w = frames.middleCols(start, length);
  const Eigen::VectorXd mean = w.rowwise().mean();
  const Eigen::VectorXd sd =
      ((w.colwise() - mean).array().square().rowwise().mean()).sqrt().matrix();
  // How fast each channel moves: the mean frame-to-frame change.
  Eigen::VectorXd speed = Eigen::VectorXd::Zero(frames.rows());
  if (length > 1) {
    speed = (w.rightCols(length - 1) - w.leftCols(length - 1)).cwiseAbs().rowwise().mean();
  }
  Eigen::VectorXd out(3 * frames.rows());
  out << mean, sd, speed;
  return out;
}

Eigen::MatrixXd SlidingWindowStats(const std::vector<Eigen::MatrixXd>& seqs, int length, int hop,
                                   std::vector<int>* owner) {
  std::vector<Eigen::VectorXd> rows;
  owner->clear();
  for (size_t i = 0; i < seqs.size(); ++i) {
    for (int s = 0; s + length <= seqs[i].cols(); s += std::max(1, hop)) {
      rows.push_back(WindowStats(seqs[i], s, length));
      owner->push_back(static_cast<int>(i));
    }
  }
  const int d = rows.empty() ? 0 : static_cast<int>(rows[0].size());
  Eigen::MatrixXd x(rows.size(), d);
  for (size_t r = 0; r < rows.size(); ++r) x.row(r) = rows[r].transpose();
  return x;
}

Recogniser Recogniser::Train(const Eigen::MatrixXd& x, const std::vector<int>& y, int classes,
                             double l2, int iterations) {
  Recogniser r;
  const Eigen::Index n = x.rows(), d = x.cols();
  r.mean_ = x.colwise().mean();
  const Eigen::RowVectorXd sd =
      ((x.rowwise() - r.mean_).array().square().colwise().mean()).sqrt().matrix();
  r.inv_std_ = sd.unaryExpr([](double s) { return s > 1e-9 ? 1 / s : 0.0; });
  const Eigen::MatrixXd z = (x.rowwise() - r.mean_).array().rowwise() * r.inv_std_.array();
  r.w_ = Eigen::MatrixXd::Zero(classes, d);
  r.b_ = Eigen::VectorXd::Zero(classes);
  Eigen::MatrixXd vw = r.w_, onehot = Eigen::MatrixXd::Zero(classes, n);
  Eigen::VectorXd vb = r.b_;
  for (Eigen::Index i = 0; i < n; ++i) onehot(y[i], i) = 1;
  const double lr = 0.5, momentum = 0.9;
  for (int it = 0; it < iterations; ++it) {
    Eigen::MatrixXd logits = (r.w_ * z.transpose()).colwise() + r.b_;  // classes x n
    for (Eigen::Index i = 0; i < n; ++i) {
      const double mx = logits.col(i).maxCoeff();
      logits.col(i) = (logits.col(i).array() - mx).exp().matrix();
      logits.col(i) /= logits.col(i).sum();
    }
    const Eigen::MatrixXd g = (logits - onehot) / static_cast<double>(n);
    const Eigen::MatrixXd gw = g * z + l2 * r.w_;
    const Eigen::VectorXd gb = g.rowwise().sum();
    vw = momentum * vw - lr * gw;
    vb = momentum * vb - lr * gb;
    r.w_ += vw;
    r.b_ += vb;
  }
  return r;
}

std::vector<int> Recogniser::Predict(const Eigen::MatrixXd& x) const {
  const Eigen::MatrixXd z = (x.rowwise() - mean_).array().rowwise() * inv_std_.array();
  const Eigen::MatrixXd logits = (w_ * z.transpose()).colwise() + b_;
  std::vector<int> out(x.rows());
  for (Eigen::Index i = 0; i < x.rows(); ++i) {
    Eigen::Index best = 0;
    logits.col(i).maxCoeff(&best);
    out[i] = static_cast<int>(best);
  }
  return out;
}

const char* JointGroupName(int group) {
  static const char* kNames[kJointGroups] = {"upper body", "arms", "legs"};
  return group >= 0 && group < kJointGroups ? kNames[group] : "?";
}

namespace {

int JointGroupOf(const std::string& joint) {
  for (const char* w : {"Arm", "Hand", "Elbow", "Wrist", "arm", "hand", "elbow", "wrist"})
    if (absl::StrContains(joint, w)) return 1;
  for (const char* w : {"Leg", "Knee", "Foot", "Toe", "Thigh", "leg", "knee", "foot", "toe"})
    if (absl::StrContains(joint, w)) return 2;
  for (const char* w : {"Spine", "Chest", "Neck", "Head", "Shoulder", "Clavicle", "spine", "chest",
                        "neck", "head", "shoulder", "clavicle"})
    if (absl::StrContains(joint, w)) return 0;
  return -1;
}

}  // namespace

std::vector<double> JointSpread(const FeatureSpec& spec, const std::vector<Eigen::MatrixXd>& seqs,
                                int window) {
  // The joints: the first of each "<Joint>_r6_0".. "_r6_5" run of channels.
  struct Joint {
    int channel, group;
  };
  std::vector<Joint> joints;
  for (int c = 0; c + 5 < spec.dim(); ++c) {
    const std::string& n = spec.names[c];
    if (!absl::EndsWith(n, "_r6_0")) continue;
    const int g = JointGroupOf(n.substr(0, n.size() - 5));
    if (g >= 0) joints.push_back({c, g});
  }
  std::vector<double> sum(kJointGroups, 0), count(kJointGroups, 0);
  std::vector<Eigen::Matrix3d> rot;
  for (const Eigen::MatrixXd& s : seqs) {
    for (int start = 0; start + window <= s.cols(); start += std::max(1, window / 2)) {
      for (const Joint& j : joints) {
        rot.clear();
        Eigen::Matrix3d mean = Eigen::Matrix3d::Zero();
        for (int t = start; t < start + window; ++t) {
          double r6[6];
          for (int k = 0; k < 6; ++k) r6[k] = s(j.channel + k, t);
          rot.push_back(RotationFrom6d(r6));
          mean += rot.back();
        }
        // The chordal mean: the rotation nearest the average matrix.
        Eigen::JacobiSVD<Eigen::Matrix3d> svd(mean, Eigen::ComputeFullU | Eigen::ComputeFullV);
        Eigen::Matrix3d m = svd.matrixU() * svd.matrixV().transpose();
        if (m.determinant() < 0) {
          Eigen::Matrix3d u = svd.matrixU();
          u.col(2) *= -1;
          m = u * svd.matrixV().transpose();
        }
        for (const Eigen::Matrix3d& r : rot) {
          const double c = std::clamp(((m.transpose() * r).trace() - 1) / 2, -1.0, 1.0);
          const double a = std::acos(c);
          sum[j.group] += a * a;
          count[j.group] += 1;
        }
      }
    }
  }
  std::vector<double> out(kJointGroups, -1);
  for (int g = 0; g < kJointGroups; ++g)
    if (count[g] > 0) out[g] = std::sqrt(sum[g] / count[g]);
  return out;
}

}  // namespace undriven
