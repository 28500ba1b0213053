// libFuzzer target: the server's request checks on arbitrary bytes. The
// first byte picks the message (CreateSessionRequest, PushTokensRequest,
// DriveRequest or CreateCrowdRequest) and the model shape it is checked against; the rest is the
// wire-format message. What passes must satisfy the limits it was checked
// against.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>

#include "server/request_validation.h"

namespace {

void Check(const undriven::v1::CreateSessionRequest& req, const undriven::ModelShape& shape,
           const undriven::RequestLimits& limits) {
  absl::StatusOr<undriven::SessionOptions> o = undriven::ToSessionOptions(req, shape, limits);
  (void)undriven::Quoted(req.model());
  if (!o.ok()) return;
  const bool fps_ok =
      o->fps == 0 || (o->fps >= limits.session.min_fps && o->fps <= limits.session.max_fps);
  // top_k 0 = the model's default (MotionEngine resolves it); never negative.
  if (!fps_ok || o->clip_frames < 1 || o->top_k < 0 || o->frames_per_message < 1 ||
      o->first_sequence > limits.max_first_sequence || o->initial_frames.cols() > shape.window ||
      !o->initial_frames.allFinite()) {
    std::abort();
  }
}

void Check(const undriven::v1::PushTokensRequest& req, const undriven::RequestLimits& limits) {
  (void)undriven::CheckSessionId(req.session_id(), limits);
  absl::StatusOr<std::vector<std::pair<int, int>>> segs = undriven::ToSegments(req, limits);
  if (!segs.ok()) return;
  int64_t frames = 0;
  for (const auto& [token, n] : *segs) {
    if (token < 0 || n <= 0) std::abort();
    frames += n;
  }
  if (frames > limits.max_token_frames) std::abort();
}

void Check(const undriven::v1::CreateCrowdRequest& req, const undriven::ModelShape& shape,
           const undriven::RequestLimits& limits) {
  absl::StatusOr<undriven::CrowdOptions> o = undriven::ToCrowdOptions(req, shape, limits);
  if (!o.ok()) return;
  if (o->count < 1 || o->count > limits.max_crowd_characters ||
      static_cast<int>(o->characters.size()) > o->count || o->defaults.unpaced ||
      o->defaults.frames_per_message != 1 || o->defaults.initial_frames.size() != 0) {
    std::abort();
  }
  std::vector<bool> seen(static_cast<size_t>(o->count), false);
  for (const undriven::CrowdCharacterOptions& c : o->characters) {
    if (c.index < 0 || c.index >= o->count || seen[static_cast<size_t>(c.index)] ||
        c.first_sequence > limits.max_first_sequence || c.initial_frames.cols() > shape.window ||
        !c.initial_frames.allFinite()) {
      std::abort();
    }
    seen[static_cast<size_t>(c.index)] = true;
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const undriven::RequestLimits limits;
  const undriven::ModelShape shape{1 + (data[0] >> 2) % 8, (data[0] >> 5)};
  const void* body = data + 1;
  const int n = static_cast<int>(size - 1);
  switch (data[0] % 4) {
    case 0: {
      undriven::v1::CreateSessionRequest req;
      if (req.ParseFromArray(body, n)) Check(req, shape, limits);
      break;
    }
    case 1: {
      undriven::v1::PushTokensRequest req;
      if (req.ParseFromArray(body, n)) Check(req, limits);
      break;
    }
    case 3: {
      undriven::v1::CreateCrowdRequest req;
      if (req.ParseFromArray(body, n)) Check(req, shape, limits);
      break;
    }
    default: {
      undriven::v1::DriveRequest req;
      if (!req.ParseFromArray(body, n)) break;
      Check(req.create(), shape, limits);
      Check(req.push(), limits);
    }
  }
  return 0;
}
