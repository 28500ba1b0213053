// The server's checks on what clients send, before anything is copied or
// allocated for it: requests become SessionOptions or token segments, or an
// InvalidArgument / ResourceExhausted status that names the field. Strings a
// client sent are never echoed back whole (Quoted). No gRPC, no engine: the
// fuzz target tests/fuzz/request_fuzzer.cc runs these on arbitrary bytes.
#ifndef UNDRIVEN_SERVER_REQUEST_VALIDATION_H_
#define UNDRIVEN_SERVER_REQUEST_VALIDATION_H_

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "engine/model/channel_push.h"
#include "proto/undriven/v1/motion.pb.h"
#include "server/session_options.h"

namespace undriven {

// What a session's numbers may be: the one set of limits, checked by
// CheckSessionNumbers both where a request becomes SessionOptions and where
// MotionEngine takes options from an in-process caller.
struct SessionLimits {
  double min_fps = 1, max_fps = 120;
  int max_clip_frames = 100000;
  int max_top_k = 65536;
  double max_temperature = 100;  // far above it the prior samples uniformly (kMaxTemperature)
};

// fps 0 (the model's) or in [min_fps, max_fps]; clip_frames in [1,
// max_clip_frames]; top_k 0 (the model's) or in [1, max_top_k]; temperature
// 0 (the model's) or in (0, max_temperature]. NaN fails. InvalidArgument
// naming the field otherwise.
absl::Status CheckSessionNumbers(const SessionOptions& o, const SessionLimits& limits);

// A crowd of `count` characters where `max` are allowed (RequestLimits and
// the engine use the server's --max_crowd_characters).
absl::Status CheckCrowdCount(int64_t count, int max);
// A character override's index: inside a crowd of `count` and not given
// before (`seen`, count entries, marks it). The request's check and the
// engine's, for in-process callers.
absl::Status CheckCharacterIndex(int64_t index, int64_t count, std::vector<bool>* seen);

struct RequestLimits {
  SessionLimits session;
  uint32_t max_frames_per_message = 8;
  // Sequence numbers stay below 2^50, so time codes (sequence / fps, doubles)
  // stay exact to far below a frame and strictly increasing.
  uint64_t max_first_sequence = uint64_t{1} << 50;
  int max_push_segments = 4096;      // segments in one PushTokens
  int max_encode_frames = 100000;    // frames in one EncodeFrames
  int64_t max_token_frames = 18000;  // frames one push may add (the queue's size)
  size_t max_name_bytes = 128;       // model names
  size_t max_session_id_bytes = 64;  // session ids
  int max_crowd_characters = 65536;  // characters in one crowd
  size_t max_label_bytes = 64;       // an action or style name
  // Request bytes per RPC, checked before a request is parsed: a PushTokens
  // (max_push_segments segments of at most 14 bytes, and its session id), a
  // CreateSession (its initial frames and tokens), and the large ones
  // (EncodeFrames, crowds), which the server's receive limit bounds; every
  // other request (ids, names, a few numbers: Subscribe, PushAction,
  // CloseSession, GetModelInfo, GetTokenCatalogue, CloseCrowd).
  size_t max_small_request_bytes = 4 << 10;
  size_t max_push_bytes = 64 << 10;
  size_t max_create_bytes = 1 << 20;
  size_t max_large_request_bytes = 4 << 20;
  double max_action_seconds = 600;         // PushAction.seconds
  size_t max_channels_bytes = 1 << 20;     // a PushChannels (samples of driven channels)
  int max_initial_channel_samples = 2048;  // CreateSessionRequest.initial_channels
};

// What the request is checked against: the model it names (0 = not served).
struct ModelShape {
  int dim = 0;
  int window = 0;  // past frames the policy uses: at most this many initial frames
  // Its channels (initial_channels name them); null: not checked here.
  const std::vector<std::string>* feature_names = nullptr;
};

// `s` for an error message: at most 48 bytes, non-printable bytes as '?',
// "..." when cut.
std::string Quoted(absl::string_view s);

// A well-formed session id: 1..max_session_id_bytes of [A-Za-z0-9_-].
// NotFound (the same as for an unknown id: ids reveal nothing) otherwise.
absl::Status CheckSessionId(absl::string_view id, const RequestLimits& limits);

// A well-formed label (an action or style name): at most max_label_bytes of
// [A-Za-z0-9_-] (empty is "any"). InvalidArgument naming `field` otherwise;
// whether the model knows it is the engine's check.
absl::Status CheckLabel(absl::string_view label, const char* field, const RequestLimits& limits);

absl::StatusOr<SessionOptions> ToSessionOptions(const undriven::v1::CreateSessionRequest& req,
                                                const ModelShape& model,
                                                const RequestLimits& limits);

// A CreateCrowd request as CrowdOptions: the defaults as ToSessionOptions
// checks them (paced, one frame per message, no resume fields), the count
// within max_crowd_characters, each character's override (index inside the
// crowd, at most once; initial frames as a session's). Errors name the
// character.
absl::StatusOr<CrowdOptions> ToCrowdOptions(const undriven::v1::CreateCrowdRequest& req,
                                            const ModelShape& model, const RequestLimits& limits);

// The segments of a push as (token, frames); tokens are checked against the
// codebook by the session. InvalidArgument for a bad segment, ResourceExhausted
// for more segments or frames than a queue takes.
absl::StatusOr<std::vector<std::pair<int, int>>> ToSegments(
    const undriven::v1::PushTokensRequest& req, const RequestLimits& limits);
// The same checks on any segments (CreateSessionRequest.initial_tokens);
// `what` names them in the errors ("initial_tokens holds at most ...").
absl::StatusOr<std::vector<std::pair<int, int>>> ToSegments(
    const google::protobuf::RepeatedPtrField<undriven::v1::TokenSegment>& segments,
    const RequestLimits& limits, absl::string_view what);

// A PushChannels request against the model's feature names: every channel
// known and named once, max(1, time codes) x channels finite values, time
// codes finite and strictly increasing, hold_seconds in [0, 60], release
// alone. InvalidArgument naming the field (and the channel, sample) otherwise.
absl::StatusOr<ChannelPush> ToChannelPush(const undriven::v1::PushChannelsRequest& req,
                                          const std::vector<std::string>& feature_names);

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_REQUEST_VALIDATION_H_
