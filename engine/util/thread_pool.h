// A fixed set of threads that run the shards of one piece of work at a time:
//
//   ThreadPool pool(4);                  // the caller and 3 workers
//   pool.ParallelFor(8, [&](int shard) { ... shard's own outputs ... });
//
// ParallelFor(n, fn) runs fn(0) ... fn(n - 1), each exactly once, on the
// caller's thread and the workers, and returns when all have. Which thread
// runs which shard varies; what a shard computes must not depend on it, so a
// caller that gives each shard its own outputs and combines them in shard
// order gets the same result for any number of threads (the trainers'
// "same seed, same checkpoint" rule). threads <= 1: everything on the
// caller's thread. Nothing is allocated per call. One ParallelFor at a time.
#ifndef UNDRIVEN_ENGINE_UTIL_THREAD_POOL_H_
#define UNDRIVEN_ENGINE_UTIL_THREAD_POOL_H_

#include <atomic>
#include <functional>
#include <thread>
#include <vector>

#include "absl/synchronization/mutex.h"

namespace undriven {

class ThreadPool {
 public:
  explicit ThreadPool(int threads);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int threads() const { return static_cast<int>(workers_.size()) + 1; }
  void ParallelFor(int n, const std::function<void(int)>& fn);

  // Every core (std::thread::hardware_concurrency, at least 1).
  static int Cores();

 private:
  void Worker();
  void RunShards();

  std::vector<std::thread> workers_;
  absl::Mutex mu_;
  uint64_t generation_ ABSL_GUARDED_BY(mu_) = 0;
  int busy_ ABSL_GUARDED_BY(mu_) = 0;  // workers still in the current job
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::atomic<int> next_{0};  // the next shard to claim
  int n_ = 0;                 // shards of the current job (set before workers wake)
  const std::function<void(int)>* job_ = nullptr;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_THREAD_POOL_H_
