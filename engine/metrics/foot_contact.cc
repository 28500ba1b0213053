#include "engine/metrics/foot_contact.h"

#include <algorithm>

namespace undriven {
namespace {

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  const size_t k = static_cast<size_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

FootContactMeasures MeasureFootContact(const BodyKinematics& kin,
                                       const std::vector<Eigen::MatrixXf>& frames, double fps,
                                       double contact_height) {
  FootContactMeasures m;
  std::vector<double> speeds;
  int64_t planted_frames = 0;
  for (const Eigen::MatrixXf& x : frames) {
    const int T = static_cast<int>(x.cols());
    if (T < 2) continue;
    std::vector<Eigen::Matrix3Xd> tracks = WorldFootTracks(kin, x, fps);
    std::vector<bool> any(T, false);
    for (const Eigen::Matrix3Xd& w : tracks) {
      std::vector<double> h(T);
      for (int t = 0; t < T; ++t) h[t] = w(1, t);  // row 1 is strided: copy it
      const double floor = Quantile(h, 0.05);
      for (int t = 1; t < T; ++t) {
        if (w(1, t) >= floor + contact_height) continue;
        any[t] = true;
        const double dx = w(0, t) - w(0, t - 1), dz = w(2, t) - w(2, t - 1);
        speeds.push_back(std::sqrt(dx * dx + dz * dz) * fps);
      }
    }
    for (int t = 1; t < T; ++t) planted_frames += any[t];
    m.frames += T - 1;
  }
  m.planted_samples = static_cast<int64_t>(speeds.size());
  if (!speeds.empty()) {
    double sum = 0;
    for (double s : speeds) sum += s;
    m.planted_speed_mean = sum / static_cast<double>(speeds.size());
    m.planted_speed_median = Quantile(speeds, 0.5);
  }
  m.planted_share = m.frames > 0 ? static_cast<double>(planted_frames) / m.frames : 0;
  return m;
}

std::vector<double> FootFloorHeights(const BodyKinematics& kin,
                                     const std::vector<Eigen::MatrixXf>& frames) {
  const size_t F = kin.feet().size();
  std::vector<std::vector<double>> lows(F);
  std::vector<Eigen::Vector3d> p(F);
  for (const Eigen::MatrixXf& x : frames) {
    std::vector<std::vector<double>> h(F);
    for (int t = 0; t < x.cols(); ++t) {
      kin.Positions(x.col(t).data(), kin.feet(), p.data());
      for (size_t f = 0; f < F; ++f) h[f].push_back(p[f].y());
    }
    for (size_t f = 0; f < F; ++f)
      if (!h[f].empty()) lows[f].push_back(Quantile(h[f], 0.05));
  }
  std::vector<double> out(F, 0);
  for (size_t f = 0; f < F; ++f) out[f] = Quantile(lows[f], 0.5);
  return out;
}

}  // namespace undriven
