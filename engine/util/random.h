// A small, fast, fully specified random generator (xoshiro256**, seeded by
// SplitMix64). Unlike <random>'s distributions its output is the same on every
// compiler and standard library, so a seed reproduces a run anywhere: a
// session can be rebuilt from its frames and its seed.
//
// Not thread-safe: each session / worker owns its own Rng.
#ifndef UNDRIVEN_ENGINE_UTIL_RANDOM_H_
#define UNDRIVEN_ENGINE_UTIL_RANDOM_H_

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace undriven {

class Rng {
 public:
  explicit Rng(uint64_t seed = 0) { Seed(seed); }

  void Seed(uint64_t seed) {
    for (uint64_t& s : s_) {
      seed += 0x9E3779B97F4A7C15ull;
      uint64_t z = seed;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
      s = z ^ (z >> 31);
    }
    has_spare_ = false;
  }

  uint64_t Next() {
    const uint64_t result = Rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = Rotl(s_[3], 45);
    return result;
  }

  // Uniform in [0, 1).
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }

  // Uniform integer in [0, n). REQUIRES: n > 0.
  uint64_t Below(uint64_t n) {
    // Lemire's multiply-shift with rejection: unbiased.
    unsigned __int128 m = static_cast<unsigned __int128>(Next()) * n;
    uint64_t low = static_cast<uint64_t>(m);
    if (low < n) {
      const uint64_t threshold = (0 - n) % n;
      while (low < threshold) {
        m = static_cast<unsigned __int128>(Next()) * n;
        low = static_cast<uint64_t>(m);
      }
    }
    return static_cast<uint64_t>(m >> 64);
  }

  // Standard normal (Marsaglia polar method).
  double Normal() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u, v, s;
    do {
      u = 2.0 * Uniform() - 1.0;
      v = 2.0 * Uniform() - 1.0;
      s = u * u + v * v;
    } while (s >= 1.0 || s == 0.0);
    const double m = std::sqrt(-2.0 * std::log(s) / s);
    spare_ = v * m;
    has_spare_ = true;
    return u * m;
  }

 private:
  static uint64_t Rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

  uint64_t s_[4];
  double spare_ = 0;
  bool has_spare_ = false;
};

// An index into `cumulative` (running totals of non-negative weights) drawn
// with probability proportional to its weight; one Uniform() draw.
// REQUIRES: cumulative non-empty.
inline size_t DrawByWeight(const std::vector<double>& cumulative, Rng* rng) {
  const double r = rng->Uniform() * cumulative.back();
  return std::min<size_t>(
      std::upper_bound(cumulative.begin(), cumulative.end(), r) - cumulative.begin(),
      cumulative.size() - 1);
}

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_RANDOM_H_
