#include "server/accept_guard.h"

#include <fcntl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <mutex>

#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

std::atomic<bool> g_armed{false};
std::atomic<int64_t> g_limit{0};  // soft RLIMIT_NOFILE once armed
std::atomic<int> g_reserve{0};    // descriptors kept free of connections
std::atomic<uint64_t> g_refused{0};
std::mutex g_spare_mu;  // the spare descriptor, closed and reopened at EMFILE
int g_spare = -1;

[[maybe_unused]] int RawAccept4(int sockfd, sockaddr* addr, socklen_t* len, int flags) {
  return static_cast<int>(syscall(SYS_accept4, sockfd, addr, len, flags));
}

// At EMFILE / ENFILE: frees the spare, takes the pending connection off the
// queue and closes it, takes the spare back.
[[maybe_unused]] void DropOneAtTheLimit(int sockfd) {
  std::lock_guard<std::mutex> l(g_spare_mu);
  if (g_spare >= 0) {
    close(g_spare);
    g_spare = -1;
  }
  const int fd = RawAccept4(sockfd, nullptr, nullptr, SOCK_CLOEXEC);
  if (fd >= 0) {
    close(fd);
    g_refused.fetch_add(1, std::memory_order_relaxed);
  }
  g_spare = open("/dev/null", O_RDONLY | O_CLOEXEC);
}

}  // namespace

absl::StatusOr<FileLimit> ArmAcceptGuard(int reserve) {
  rlimit rl;
  if (getrlimit(RLIMIT_NOFILE, &rl) != 0)
    return absl::InternalError(absl::StrCat("getrlimit(RLIMIT_NOFILE): ", std::strerror(errno)));
  FileLimit out;
  out.before = rl.rlim_cur;
  if (rl.rlim_cur < rl.rlim_max) {
    rlimit raised = rl;
    raised.rlim_cur = rl.rlim_max;
    if (setrlimit(RLIMIT_NOFILE, &raised) == 0) rl = raised;
  }
  out.now = rl.rlim_cur;
  {
    std::lock_guard<std::mutex> l(g_spare_mu);
    if (g_spare < 0) g_spare = open("/dev/null", O_RDONLY | O_CLOEXEC);
  }
  const int64_t limit = rl.rlim_cur == RLIM_INFINITY ? 0 : static_cast<int64_t>(rl.rlim_cur);
  // The reserve may not eat a small limit whole: at most half of it.
  g_reserve = static_cast<int>(std::min<int64_t>(reserve, limit / 2));
  g_limit = limit;
  g_armed = true;
  return out;
}

uint64_t ConnectionsRefusedNearFdLimit() { return g_refused.load(std::memory_order_relaxed); }

}  // namespace undriven

// The process's accept4 (see accept_guard.h): the system call, and once the
// guard is armed, the cap and the EMFILE rule. Not under AddressSanitizer or
// ThreadSanitizer: their runtimes intercept accept4 themselves (to track
// descriptors), and those builds check memory and races, not this.
#if !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
extern "C" int accept4(int sockfd, sockaddr* addr, socklen_t* len, int flags) {
  using namespace undriven;  // NOLINT(build/namespaces): one function
  if (!g_armed.load(std::memory_order_acquire)) return RawAccept4(sockfd, addr, len, flags);
  bool refused = false;
  for (;;) {
    const int fd = RawAccept4(sockfd, addr, len, flags);
    if (fd < 0) {
      if (errno == EMFILE || errno == ENFILE) {
        DropOneAtTheLimit(sockfd);
        refused = true;
        continue;  // drain what else is queued, until EAGAIN
      }
      if (refused && (errno == EAGAIN || errno == EWOULDBLOCK)) errno = EAGAIN;
      return -1;
    }
    const int64_t limit = g_limit.load(std::memory_order_relaxed);
    if (limit > 0 && fd >= limit - g_reserve.load(std::memory_order_relaxed)) {
      close(fd);
      g_refused.fetch_add(1, std::memory_order_relaxed);
      refused = true;
      continue;
    }
    return fd;
  }
}
#endif
