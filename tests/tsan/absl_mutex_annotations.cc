// ThreadSanitizer build only (deploy/sanitize.sh tsan): makes absl::Mutex
// visible to TSan.
//
// Debian's abseil is not built with TSan, so the atomics and futexes inside
// absl::Mutex are invisible to it and every field an absl::Mutex guards
// would be reported as a race. These definitions interpose on the Mutex
// methods the project calls (the executable's symbols win over the shared
// library's): each calls the library's own implementation (dlsym RTLD_NEXT)
// and tells TSan about the synchronisation — acquire after taking the lock,
// release before giving it up, both around a wait. That is exactly the
// happens-before the mutex provides; nothing else is hidden from TSan.
#include <dlfcn.h>

#include <cstdio>
#include <cstdlib>

#include "absl/synchronization/mutex.h"

extern "C" void __tsan_acquire(void* addr);
extern "C" void __tsan_release(void* addr);

namespace {

template <typename F>
F Real(const char* mangled) {
  void* p = dlsym(RTLD_NEXT, mangled);
  if (p == nullptr) {
    std::fprintf(stderr, "tsan shim: %s not found in libabsl_synchronization\n", mangled);
    std::abort();
  }
  return reinterpret_cast<F>(p);
}

#define UNDRIVEN_ABSL_SYM(name) "_ZN4absl7debian35Mutex" name

// The waiter's condition is evaluated inside the library's Await, with the
// lock held again: it acquires first, like the code after the wait.
struct AnnotatedCondition {
  const absl::Condition* cond;
  absl::Mutex* mu;
  static bool Eval(AnnotatedCondition* c) {
    __tsan_acquire(c->mu);
    const bool r = c->cond->Eval();
    __tsan_release(c->mu);  // the lock is still held: later holders come after these reads
    return r;
  }
};

}  // namespace

namespace absl {
ABSL_NAMESPACE_BEGIN

void Mutex::Lock() {
  static const auto real = Real<void (*)(Mutex*)>(UNDRIVEN_ABSL_SYM("4LockEv"));
  real(this);
  __tsan_acquire(this);
}

void Mutex::Unlock() {
  static const auto real = Real<void (*)(Mutex*)>(UNDRIVEN_ABSL_SYM("6UnlockEv"));
  __tsan_release(this);
  real(this);
}

void Mutex::ReaderLock() {
  static const auto real = Real<void (*)(Mutex*)>(UNDRIVEN_ABSL_SYM("10ReaderLockEv"));
  real(this);
  __tsan_acquire(this);
}

void Mutex::ReaderUnlock() {
  static const auto real = Real<void (*)(Mutex*)>(UNDRIVEN_ABSL_SYM("12ReaderUnlockEv"));
  __tsan_release(this);
  real(this);
}

void Mutex::Await(const Condition& cond) {
  static const auto real =
      Real<void (*)(Mutex*, const Condition&)>(UNDRIVEN_ABSL_SYM("5AwaitERKNS0_9ConditionE"));
  AnnotatedCondition ac{&cond, this};
  __tsan_release(this);
  real(this, Condition(&AnnotatedCondition::Eval, &ac));
  __tsan_acquire(this);
}

bool Mutex::AwaitWithTimeout(const Condition& cond, absl::Duration timeout) {
  static const auto real = Real<bool (*)(Mutex*, const Condition&, absl::Duration)>(
      UNDRIVEN_ABSL_SYM("16AwaitWithTimeoutERKNS0_9ConditionENS0_8DurationE"));
  AnnotatedCondition ac{&cond, this};
  __tsan_release(this);
  const bool r = real(this, Condition(&AnnotatedCondition::Eval, &ac), timeout);
  __tsan_acquire(this);
  return r;
}

bool Mutex::AwaitWithDeadline(const Condition& cond, absl::Time deadline) {
  static const auto real = Real<bool (*)(Mutex*, const Condition&, absl::Time)>(
      UNDRIVEN_ABSL_SYM("17AwaitWithDeadlineERKNS0_9ConditionENS0_4TimeE"));
  AnnotatedCondition ac{&cond, this};
  __tsan_release(this);
  const bool r = real(this, Condition(&AnnotatedCondition::Eval, &ac), deadline);
  __tsan_acquire(this);
  return r;
}

ABSL_NAMESPACE_END
}  // namespace absl

namespace {

// absl's deadlock detector keeps its lock graph under the library's own
// (invisible) spin lock; TSan checks lock order in its own way.
const bool kDetectorOff = [] {
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  return true;
}();

}  // namespace
