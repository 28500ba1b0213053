// A token bucket per API key for CreateSession (--create_rate_per_key).
#ifndef UNDRIVEN_SERVER_RATE_LIMITER_H_
#define UNDRIVEN_SERVER_RATE_LIMITER_H_

#include <map>
#include <string>

#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace undriven {

// Per API key: at most `rate` CreateSession calls a second on average, in
// bursts of up to `burst` (a token bucket). Thread-safe.
class CreateRateLimiter {
 public:
  CreateRateLimiter(double rate, double burst) : rate_(rate), burst_(burst) {}
  // False when `key` is over its rate at `now`; rate <= 0: never limited.
  bool Allow(const std::string& key, absl::Time now);

 private:
  struct Bucket {
    double tokens;
    absl::Time last;
  };
  const double rate_, burst_;
  absl::Mutex mu_;
  std::map<std::string, Bucket> buckets_ ABSL_GUARDED_BY(mu_);
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_RATE_LIMITER_H_
