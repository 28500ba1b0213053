// Keeps gRPC's listener alive at the file-descriptor limit.
//
// gRPC 1.51 (Debian bookworm's) stops accepting on a listening port for good
// the first time accept4() fails with EMFILE or ENFILE (grpc/grpc#20418,
// fixed upstream in 1.56 with a retry): one burst of idle connections up to
// the process's limit and the main port never takes a client again. This
// guard interposes accept4() for the whole process (the server binary
// exports it, so libgrpc's call lands here) and:
//   - caps connections below the limit: an accepted connection whose
//     descriptor is within `reserve` of RLIMIT_NOFILE (Linux hands out the
//     lowest free number, so the number is the count of open descriptors) is
//     closed at once, so that the server keeps descriptors for the sessions
//     it serves, model files and its admin port;
//   - never lets EMFILE / ENFILE reach gRPC: a spare descriptor is closed to
//     take the pending connection off the queue, the connection is closed,
//     the spare reopened, and gRPC is told EAGAIN (it then waits for the next
//     connection instead of giving the port up).
// Either way the client sees its connection closed and retries, and the
// count goes to `undriven_connections_refused_total{reason="fd_limit"}`.
// Until ArmAcceptGuard() accept4() is the plain system call.
#ifndef UNDRIVEN_SERVER_ACCEPT_GUARD_H_
#define UNDRIVEN_SERVER_ACCEPT_GUARD_H_

#include <cstdint>

#include "absl/status/statusor.h"

namespace undriven {

struct FileLimit {
  uint64_t before = 0;  // the soft RLIMIT_NOFILE at start
  uint64_t now = 0;     // after raising it to the hard limit
};

// Raises the soft RLIMIT_NOFILE to the hard limit and arms the guard with
// `reserve` descriptors kept free of connections. Idempotent.
absl::StatusOr<FileLimit> ArmAcceptGuard(int reserve);

// Connections the guard closed so far, at the limit or near it.
uint64_t ConnectionsRefusedNearFdLimit();

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_ACCEPT_GUARD_H_
