#include "engine/baselines/clip_baselines.h"

#include <algorithm>
#include <map>
#include <string>

namespace undriven {

Eigen::MatrixXd RandomClipSequence(const std::vector<MotionClip>& clips, int T, int length,
                                   bool smooth_seams, Rng* rng, bool by_take) {
  WindowSampler sampler(&clips, T);
  std::vector<int> takes;  // clips long enough for a window
  for (size_t c = 0; c < clips.size(); ++c)
    if (clips[c].num_frames() >= T) takes.push_back(static_cast<int>(c));
  const int d = static_cast<int>(clips[0].frames.rows());
  Eigen::MatrixXd out(d, length);
  Eigen::MatrixXf w(d, T);
  const int m = T / 2;
  for (int start = 0; start < length; start += T) {
    if (by_take && !takes.empty()) {
      const int c = takes[rng->Below(takes.size())];
      const int s = static_cast<int>(rng->Below(clips[c].num_frames() - T + 1));
      w = clips[c].frames.middleCols(s, T);
    } else {
      sampler.Copy(sampler.Sample(rng), w);
    }
    const int n = std::min(T, length - start);
    out.middleCols(start, n) = w.leftCols(n).cast<double>();
    if (smooth_seams && start > 0 && m > 0 && m < n) {
      Eigen::VectorXd a = out.col(start - 1);
      Eigen::VectorXd b = out.col(start + m);
      for (int i = 0; i < m; ++i) {
        double t = static_cast<double>(i + 1) / (m + 1);
        out.col(start + i) = (1 - t) * a + t * b;
      }
    }
  }
  return out;
}

Eigen::MatrixXd WholeTakeSequence(const std::vector<MotionClip>& clips, int length, Rng* rng,
                                  double stay) {
  // Running totals of frames: of all clips, and of each action's.
  std::vector<double> cumulative;
  std::map<std::string, std::pair<std::vector<size_t>, std::vector<double>>> by_action;
  double total = 0;
  for (size_t c = 0; c < clips.size(); ++c) {
    cumulative.push_back(total += clips[c].num_frames());
    if (clips[c].action.empty()) continue;
    auto& [members, sums] = by_action[clips[c].action];
    members.push_back(c);
    sums.push_back((sums.empty() ? 0 : sums.back()) + clips[c].num_frames());
  }
  const int d = static_cast<int>(clips[0].frames.rows());
  Eigen::MatrixXd out(d, length);
  size_t c = 0;
  for (int t = 0; t < length;) {
    const auto same = t > 0 ? by_action.find(clips[c].action) : by_action.end();
    if (stay > 0 && by_action.size() > 1 && same != by_action.end() && rng->Uniform() < stay) {
      c = same->second.first[DrawByWeight(same->second.second, rng)];
    } else {
      c = DrawByWeight(cumulative, rng);
    }
    const int frames = clips[c].num_frames();
    const int first = t == 0 ? static_cast<int>(rng->Below(frames)) : 0;
    const int n = std::min(frames - first, length - t);
    out.middleCols(t, n) = clips[c].frames.middleCols(first, n).cast<double>();
    t += n;
  }
  return out;
}

void SplitInHalves(const std::vector<MotionClip>& clips, std::vector<MotionClip>* a,
                   std::vector<MotionClip>* b) {
  std::vector<const MotionClip*> sorted;
  for (const MotionClip& c : clips) sorted.push_back(&c);
  std::sort(sorted.begin(), sorted.end(),
            [](const MotionClip* x, const MotionClip* y) { return x->source < y->source; });
  for (size_t i = 0; i < sorted.size(); ++i) (i % 2 == 0 ? a : b)->push_back(*sorted[i]);
}

}  // namespace undriven
