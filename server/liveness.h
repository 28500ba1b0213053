// When a session or a crowd should end on its own: idle without a
// subscriber past the idle timeout, or a subscriber that stopped reading (the
// outbox or ring full) past the stall timeout. Session and Crowd keep one
// each, under their own lock (not thread-safe itself).
#ifndef UNDRIVEN_SERVER_LIVENESS_H_
#define UNDRIVEN_SERVER_LIVENESS_H_

#include <string>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"

namespace undriven {

class Liveness {
 public:
  // `idle_what` names the thing in the idle error ("session", "crowd"),
  // `read_what` what the client read in the stall error ("", " the crowd").
  Liveness(const char* idle_what, const char* read_what, absl::Time now)
      : idle_what_(idle_what), read_what_(read_what), idle_since_(now) {}

  // The subscriber went away (or there never was one): idle from `now`, not stalled.
  void Unsubscribed(absl::Time now) {
    idle_since_ = now;
    stalled_since_ = absl::InfiniteFuture();
  }
  // Idle from `now` (a crowd's clock restarting), stall state unchanged.
  void IdleFrom(absl::Time now) { idle_since_ = now; }
  // The buffer is full at `now`: a subscriber that does not read is stalled
  // from the first time it is seen so (without one, idleness applies).
  void Full(absl::Time now, bool subscribed) {
    if (subscribed && stalled_since_ == absl::InfiniteFuture()) stalled_since_ = now;
  }
  // The subscriber took frames: not stalled.
  void Read() { stalled_since_ = absl::InfiniteFuture(); }

  // Whether to end at `now`, and with what status.
  bool Expired(absl::Time now, bool subscribed, absl::Duration idle_timeout,
               absl::Duration stall_timeout, double fps, absl::Status* status) const {
    if (!subscribed && now - idle_since_ > idle_timeout) {
      *status = absl::DeadlineExceededError(absl::StrCat(
          idle_what_, " idle without a subscriber for ", absl::FormatDuration(idle_timeout)));
      return true;
    }
    if (stalled_since_ != absl::InfiniteFuture() && now - stalled_since_ > stall_timeout) {
      *status = absl::ResourceExhaustedError(absl::StrCat("client read", read_what_,
                                                          " slower than ", fps, " fps for ",
                                                          absl::FormatDuration(stall_timeout)));
      return true;
    }
    return false;
  }

 private:
  const char* idle_what_;
  const char* read_what_;
  absl::Time idle_since_;
  absl::Time stalled_since_ = absl::InfiniteFuture();
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_LIVENESS_H_
