#include "server/rate_limiter.h"

#include <algorithm>

namespace undriven {

bool CreateRateLimiter::Allow(const std::string& key, absl::Time now) {
  if (rate_ <= 0) return true;
  absl::MutexLock l(&mu_);
  auto [it, fresh] = buckets_.try_emplace(key, Bucket{burst_, now});
  Bucket& b = it->second;
  if (!fresh) b.tokens = std::min(burst_, b.tokens + rate_ * absl::ToDoubleSeconds(now - b.last));
  b.last = now;
  if (b.tokens < 1) return false;
  b.tokens -= 1;
  return true;
}

}  // namespace undriven
