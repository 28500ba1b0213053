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
#include "engine/model/motion_model.h"

namespace undriven {

// Where a session's tokens come from when the client sends none: what a
// request's mode, fallback_mode and token_draw ask for, as one choice.
// MotionEngine::Resolve makes kModel and kRandom concrete for the session's
// model (ResolveTokenSource); a session runs one of the others, each one of
// the engine's TokenSourceKinds but kHold.
enum class TokenSourceChoice {
  kModel,           // the model's default source (undriven-train mode)
  kRandom,          // a random token every clip_frames, drawn as the model draws them
  kUniform,         // random, every token alike
  kDataFrequency,   // random, by training frequency
  kAutoregressive,  // the token prior, top-k
  kClips,           // the training takes' own token sequences (of the labels)
  kHold,            // the last token, held: only between a client's tokens
};

// kModel and kRandom made concrete: the model's default source, and how
// random tokens draw (`draw`: kUniform, kDataFrequency, or kModel for the
// model's way: by frequency when that is its default source).
TokenSourceChoice ResolveTokenSource(TokenSourceChoice source, TokenSourceChoice draw,
                                     TokenSourceKind model_default);

// Sessions by what plays, as metrics label them.
inline constexpr int kSessionModes = 4;
inline constexpr const char* kSessionModeNames[kSessionModes] = {
    "auto_random", "auto_autoregressive", "tokens", "auto_clips"};

struct SessionOptions {
  std::string model;
  // MODE_TOKENS: the client's tokens play and `source` between them; else
  // `source` plays.
  bool client_tokens = false;
  TokenSourceChoice source = TokenSourceChoice::kRandom;
  // How kRandom draws (kUniform, kDataFrequency; kModel: the model's way).
  TokenSourceChoice draw = TokenSourceChoice::kModel;
  double fps = 0;     // 0 = the model's
  uint64_t seed = 0;  // taken as it is (the service picks a random one for a request's 0)
  int clip_frames = 20;
  int top_k = 5;                   // 0: the model's measured default (MotionModel::default_top_k)
  double temperature = 1;          // 0: the model's (MotionModel::default_temperature)
  Eigen::MatrixXf initial_frames;  // d x k raw values, oldest first (resume)
  uint64_t first_sequence = 0;
  // Token mode: (token, frames) queued before the first frame; tokens are
  // checked against the codebook by MotionEngine::CreateSession.
  std::vector<std::pair<int, int>> initial_tokens;
  // Driven channels from the first frame (CreateSessionRequest.initial_channels).
  ChannelPush initial_channels;
  bool unpaced = false;
  bool pin_version = false;
  int frames_per_message = 1;  // paced: generate n - 1 frames ahead, send n at a time
  std::string owner;           // the API key id that created it (empty without keys)
  // Named control (CreateSessionRequest.action / style): the takes clips
  // tokens play, for kClips and a kTokens session's clips fallback.
  std::string action, style;
  // A crowd's character (server/crowd.h): frames go to the crowd's packed
  // block, not an outbox; no StreamHeader of its own.
  bool crowd_member = false;
};

// What plays, as metrics count it (an index into kSessionModeNames) and as
// a StreamHeader says it (undriven::v1::Mode, in session.h).
int SessionModeIndex(const SessionOptions& o);

// A session (or character) with an action or style plays takes of it: a
// source it did not choose (`source_given`: the mode of an auto session,
// the fallback of a token session) becomes clips; random or autoregressive
// tokens chosen as the mode (`mode_given`) with a label are
// InvalidArgument. Nothing changes without a label.
absl::Status PlayLabelsFromTakes(SessionOptions* o, bool mode_given, bool source_given);

// One character's own settings (validated); unset ones take the crowd's.
struct CrowdCharacterOptions {
  int index = 0;
  uint64_t seed = 0;  // 0: derived from the crowd's seed and the index
  // Its own mode: the client's tokens (with the crowd's fallback between
  // them) or a source.
  bool has_mode = false;
  bool client_tokens = false;
  TokenSourceChoice source = TokenSourceChoice::kRandom;
  Eigen::MatrixXf initial_frames;  // d x k raw, oldest first
  uint64_t first_sequence = 0;
  std::string action, style;  // empty: the crowd's
};

struct CrowdOptions {
  SessionOptions defaults;  // paced, one frame per message, no initial frames
  // The defaults' fallback_mode: between the tokens of a character whose
  // own mode is MODE_TOKENS when the defaults' is an auto mode.
  TokenSourceChoice fallback = TokenSourceChoice::kModel;
  int count = 0;
  std::vector<CrowdCharacterOptions> characters;  // overrides, by index
  bool quantized = false;                         // CROWD_ENCODING_UINT16
  int max_characters_per_message = 0;             // 0: as many as fit in 1 MiB
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SESSION_OPTIONS_H_
