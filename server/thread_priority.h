// Background work (checkpoint loading) yields the CPU to the engine thread.
#ifndef UNDRIVEN_SERVER_THREAD_PRIORITY_H_
#define UNDRIVEN_SERVER_THREAD_PRIORITY_H_

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

namespace undriven {

// Lowers the calling thread's scheduling priority (Linux nice is per thread).
// For threads that do nothing but background work: without CAP_SYS_NICE the
// priority cannot be raised back. Best effort: failure changes nothing.
inline void LowerThisThreadPriority(int nice_value = 10) {
  (void)setpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)), nice_value);
}

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_THREAD_PRIORITY_H_
