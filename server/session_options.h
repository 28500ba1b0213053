// What a client asks of a session, validated (server/request_validation.h
// turns requests into these).
#ifndef UNDRIVEN_SERVER_SESSION_OPTIONS_H_
#define UNDRIVEN_SERVER_SESSION_OPTIONS_H_

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "Eigen/Core"
#include "absl/status/status.h"
#include "engine/model/channel_push.h"

namespace undriven {

enum class SessionMode { kRandom, kAutoregressive, kTokens, kClips };
inline constexpr int kSessionModes = 4;
const char* SessionModeName(SessionMode m);

// How random mode and the random fallback draw tokens. kModelDefault is
// resolved by MotionEngine::CreateSession from the model's default source.
enum class TokenDraw { kModelDefault, kUniform, kDataFrequency };

struct SessionOptions {
  std::string model;
  SessionMode mode = SessionMode::kRandom;
  // The request left mode / fallback_mode unspecified: MotionEngine uses the
  // model's default source (autoregressive if that is what it recorded).
  bool mode_from_model = false;
  bool fallback_from_model = false;
  double fps = 0;     // 0 = the model's
  uint64_t seed = 0;  // taken as it is (the service picks a random one for a request's 0)
  int clip_frames = 20;
  int top_k = 5;           // 0: the model's measured default (MotionModel::default_top_k)
  double temperature = 1;  // 0: the model's (MotionModel::default_temperature)
  SessionMode fallback = SessionMode::kRandom;  // kTokens = hold the last token
  Eigen::MatrixXf initial_frames;               // d x k raw values, oldest first (resume)
  uint64_t first_sequence = 0;
  // Token mode: (token, frames) queued before the first frame; tokens are
  // checked against the codebook by MotionEngine::CreateSession.
  std::vector<std::pair<int, int>> initial_tokens;
  // Driven channels from the first frame (CreateSessionRequest.initial_channels).
  ChannelPush initial_channels;
  bool unpaced = false;
  bool pin_version = false;
  TokenDraw draw = TokenDraw::kModelDefault;
  int frames_per_message = 1;  // paced: generate n - 1 frames ahead, send n at a time
  std::string owner;           // the API key id that created it (empty without keys)
  // Named control (CreateSessionRequest.action / style): the takes clips
  // tokens play, for kClips and a kTokens session's clips fallback.
  std::string action, style;
  // A crowd's character (server/crowd.h): frames go to the crowd's packed
  // block, not an outbox; no StreamHeader of its own.
  bool crowd_member = false;
};

// A session (or character) with an action or style plays takes of it: a
// mode it did not choose becomes clips, a token session's fallback it did
// not choose likewise; random or autoregressive tokens chosen with a label
// are InvalidArgument. Nothing changes without a label.
inline absl::Status PlayLabelsFromTakes(SessionOptions* o, bool mode_given, bool fallback_given) {
  if (o->action.empty() && o->style.empty()) return absl::OkStatus();
  const bool random_or_ar =
      o->mode == SessionMode::kRandom || o->mode == SessionMode::kAutoregressive;
  if (random_or_ar && mode_given) {
    return absl::InvalidArgumentError(
        "action / style: a label plays takes of it (MODE_AUTO_CLIPS, or MODE_TOKENS falling back "
        "to them), not random or autoregressive tokens");
  }
  if (!mode_given && o->mode != SessionMode::kTokens) o->mode = SessionMode::kClips;
  if (!fallback_given) o->fallback = SessionMode::kClips;
  o->mode_from_model = false;
  o->fallback_from_model = false;
  return absl::OkStatus();
}

// One character's own settings (validated); unset ones take the crowd's.
struct CrowdCharacterOptions {
  int index = 0;
  uint64_t seed = 0;  // 0: derived from the crowd's seed and the index
  bool has_mode = false;
  SessionMode mode = SessionMode::kRandom;
  Eigen::MatrixXf initial_frames;  // d x k raw, oldest first
  uint64_t first_sequence = 0;
  std::string action, style;  // empty: the crowd's
};

struct CrowdOptions {
  SessionOptions defaults;  // paced, one frame per message, no initial frames
  int count = 0;
  std::vector<CrowdCharacterOptions> characters;  // overrides, by index
  bool quantized = false;                         // CROWD_ENCODING_UINT16
  int max_characters_per_message = 0;             // 0: as many as fit in 1 MiB
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SESSION_OPTIONS_H_
