// Counts malloc calls (operator new goes through malloc) while g_counting
// is set, for the allocation tests (nn_alloc_test, crowd_alloc_test). It
// defines malloc itself: include it from exactly one file of a test binary.
//
// AddressSanitizer and ThreadSanitizer own malloc: under them the
// interposer is left out and UNDRIVEN_NEED_MALLOC_COUNT() skips the test
// (the sanitizer builds check memory and races, these count allocations).
#ifndef UNDRIVEN_TESTS_MALLOC_COUNTER_H_
#define UNDRIVEN_TESTS_MALLOC_COUNTER_H_

#include <atomic>
#include <cstdlib>

#include "gtest/gtest.h"

namespace {
std::atomic<long> g_mallocs{0};
std::atomic<bool> g_counting{false};
}  // namespace

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define UNDRIVEN_COUNTS_MALLOC 0
#else
#define UNDRIVEN_COUNTS_MALLOC 1
extern "C" void* __libc_malloc(size_t);
extern "C" void* malloc(size_t n) {
  if (g_counting.load(std::memory_order_relaxed)) g_mallocs.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}
#endif

#define UNDRIVEN_NEED_MALLOC_COUNT() \
  if (!UNDRIVEN_COUNTS_MALLOC) GTEST_SKIP() << "malloc is not counted under a sanitizer"

#endif  // UNDRIVEN_TESTS_MALLOC_COUNTER_H_
