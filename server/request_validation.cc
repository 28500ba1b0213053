#include "server/request_validation.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

// A request's mode as a token source: MODE_TOKENS is kHold (the client's
// tokens for `mode`, holding the last one for `fallback_mode`), unspecified
// the model's default.
absl::StatusOr<TokenSourceChoice> ToSource(undriven::v1::Mode m, const char* field) {
  switch (m) {
    case undriven::v1::MODE_UNSPECIFIED:
      return TokenSourceChoice::kModel;
    case undriven::v1::MODE_AUTO_RANDOM:
      return TokenSourceChoice::kRandom;
    case undriven::v1::MODE_AUTO_AUTOREGRESSIVE:
      return TokenSourceChoice::kAutoregressive;
    case undriven::v1::MODE_TOKENS:
      return TokenSourceChoice::kHold;
    case undriven::v1::MODE_AUTO_CLIPS:
      return TokenSourceChoice::kClips;
    default:
      return absl::InvalidArgumentError(
          absl::StrCat(field, ": unknown mode ", static_cast<int>(m)));
  }
}

// The request's numbers that SessionOptions does not check (CheckSessionNumbers does the rest).
absl::Status CheckNumbers(const undriven::v1::CreateSessionRequest& req,
                          const RequestLimits& limits) {
  if (req.frames_per_message() > limits.max_frames_per_message) {
    return absl::InvalidArgumentError(absl::StrCat("frames_per_message must be 0..",
                                                   limits.max_frames_per_message, ", got ",
                                                   req.frames_per_message()));
  }
  if (req.first_sequence() > limits.max_first_sequence) {
    return absl::InvalidArgumentError(
        absl::StrCat("first_sequence must be at most 2^50 (", limits.max_first_sequence, ")"));
  }
  if (req.model().size() > limits.max_name_bytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("model name longer than ", limits.max_name_bytes, " bytes"));
  }
  return absl::OkStatus();
}

absl::Status CheckInitialFrames(const undriven::v1::CreateSessionRequest& req,
                                const ModelShape& model) {
  const int n = req.initial_frames_size();
  if (n == 0) return absl::OkStatus();
  if (model.dim <= 0) return absl::OkStatus();  // the model is not served: the engine says so
  if (n % model.dim != 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "initial_frames holds ", n, " values, not a whole number of ", model.dim, "-value frames"));
  }
  if (n / model.dim > model.window) {
    return absl::InvalidArgumentError(absl::StrCat("initial_frames holds ", n / model.dim,
                                                   " frames; the model uses at most its window of ",
                                                   model.window));
  }
  for (float v : req.initial_frames()) {
    if (!std::isfinite(v))
      return absl::InvalidArgumentError("initial_frames holds non-finite values");
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status CheckSessionNumbers(const SessionOptions& o, const SessionLimits& limits) {
  // Written so that NaN fails every comparison.
  if (o.fps != 0 && !(o.fps >= limits.min_fps && o.fps <= limits.max_fps)) {
    return absl::InvalidArgumentError(absl::StrCat("fps ", o.fps, " is outside [", limits.min_fps,
                                                   ", ", limits.max_fps, "] (0 = the model's)"));
  }
  if (o.clip_frames < 1 || o.clip_frames > limits.max_clip_frames) {
    return absl::InvalidArgumentError(absl::StrCat(
        "clip_frames must be in [1, ", limits.max_clip_frames, "], got ", o.clip_frames));
  }
  if (o.top_k < 0 || o.top_k > limits.max_top_k) {
    return absl::InvalidArgumentError(absl::StrCat("top_k must be in [1, ", limits.max_top_k,
                                                   "] (0: the model's), got ", o.top_k));
  }
  if (!(o.temperature >= 0 && o.temperature <= limits.max_temperature)) {
    return absl::InvalidArgumentError(absl::StrCat("temperature must be in (0, ",
                                                   limits.max_temperature,
                                                   "] (0: the model's), got ", o.temperature));
  }
  return absl::OkStatus();
}

absl::Status CheckCrowdCount(int64_t count, int max) {
  if (count < 1 || count > max) {
    return absl::InvalidArgumentError(absl::StrCat("count ", count, " is outside [1, ", max,
                                                   "] (the server's --max_crowd_characters)"));
  }
  return absl::OkStatus();
}

absl::Status CheckCharacterIndex(int64_t index, int64_t count, std::vector<bool>* seen) {
  if (index < 0 || index >= count) {
    return absl::InvalidArgumentError(
        absl::StrCat("index ", index, " is outside the crowd of ", count));
  }
  if ((*seen)[static_cast<size_t>(index)]) return absl::InvalidArgumentError("index given twice");
  (*seen)[static_cast<size_t>(index)] = true;
  return absl::OkStatus();
}

std::string Quoted(absl::string_view s) {
  constexpr size_t kMax = 48;
  std::string out = "'";
  for (size_t i = 0; i < s.size() && i < kMax; ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    out += c >= 0x20 && c < 0x7f ? static_cast<char>(c) : '?';
  }
  if (s.size() > kMax) out += "...";
  return out + "'";
}

absl::Status CheckSessionId(absl::string_view id, const RequestLimits& limits) {
  bool ok = !id.empty() && id.size() <= limits.max_session_id_bytes;
  for (char c : id)
    ok = ok && (absl::ascii_isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-');
  if (!ok) return absl::NotFoundError(absl::StrCat("no session ", Quoted(id)));
  return absl::OkStatus();
}

absl::Status CheckLabel(absl::string_view label, const char* field, const RequestLimits& limits) {
  if (label.size() > limits.max_label_bytes) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " is longer than ", limits.max_label_bytes, " bytes"));
  }
  for (char c : label) {
    if (!absl::ascii_isalnum(static_cast<unsigned char>(c)) && c != '_' && c != '-') {
      return absl::InvalidArgumentError(absl::StrCat(
          field, " ", Quoted(label), " is not a label name (letters, digits, '-' and '_')"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<SessionOptions> ToSessionOptions(const undriven::v1::CreateSessionRequest& req,
                                                const ModelShape& model,
                                                const RequestLimits& limits) {
  if (absl::Status s = CheckNumbers(req, limits); !s.ok()) return s;
  if (absl::Status s = CheckInitialFrames(req, model); !s.ok()) return s;
  SessionOptions o;
  o.model = req.model();
  absl::StatusOr<TokenSourceChoice> mode = ToSource(req.mode(), "mode");
  if (!mode.ok()) return mode.status();
  absl::StatusOr<TokenSourceChoice> fallback = ToSource(req.fallback_mode(), "fallback_mode");
  if (!fallback.ok()) return fallback.status();
  o.client_tokens = *mode == TokenSourceChoice::kHold;
  o.source = o.client_tokens ? *fallback : *mode;
  o.fps = req.fps();
  o.seed = req.seed();
  o.clip_frames = req.clip_frames() == 0 ? 20 : req.clip_frames();
  o.top_k = req.top_k();              // 0: the model's (MotionEngine::CreateSession)
  o.temperature = req.temperature();  // 0: the model's, likewise
  o.first_sequence = req.first_sequence();
  o.unpaced = req.unpaced();
  o.pin_version = req.pin_version();
  switch (req.token_draw()) {
    case undriven::v1::TOKEN_DRAW_UNSPECIFIED:
      o.draw = req.data_frequency_tokens() ? TokenSourceChoice::kDataFrequency
                                           : TokenSourceChoice::kModel;
      break;
    case undriven::v1::TOKEN_DRAW_UNIFORM:
      o.draw = TokenSourceChoice::kUniform;
      break;
    case undriven::v1::TOKEN_DRAW_DATA_FREQUENCY:
      o.draw = TokenSourceChoice::kDataFrequency;
      break;
    default:
      return absl::InvalidArgumentError(
          absl::StrCat("token_draw: unknown value ", static_cast<int>(req.token_draw())));
  }
  o.frames_per_message = std::max<int>(1, static_cast<int>(req.frames_per_message()));
  if (absl::Status s = CheckSessionNumbers(o, limits.session); !s.ok()) return s;
  if (absl::Status s = CheckLabel(req.action(), "action", limits); !s.ok()) return s;
  if (absl::Status s = CheckLabel(req.style(), "style", limits); !s.ok()) return s;
  o.action = req.action();
  o.style = req.style();
  const bool mode_given = req.mode() != undriven::v1::MODE_UNSPECIFIED;
  const bool fallback_given = req.fallback_mode() != undriven::v1::MODE_UNSPECIFIED;
  if (absl::Status s =
          PlayLabelsFromTakes(&o, mode_given, o.client_tokens ? fallback_given : mode_given);
      !s.ok())
    return s;
  if (req.initial_tokens_size() > 0) {
    if (!o.client_tokens) {
      return absl::InvalidArgumentError(
          "initial_tokens: only MODE_TOKENS sessions take tokens (mode is an auto mode)");
    }
    absl::StatusOr<std::vector<std::pair<int, int>>> segs =
        ToSegments(req.initial_tokens(), limits, "initial_tokens");
    if (!segs.ok()) {
      return absl::Status(segs.status().code(),
                          absl::StrCat("initial_tokens: ", segs.status().message()));
    }
    o.initial_tokens = *std::move(segs);
  }
  if (req.initial_frames_size() > 0 && model.dim > 0) {
    o.initial_frames = Eigen::Map<const Eigen::MatrixXf>(req.initial_frames().data(), model.dim,
                                                         req.initial_frames_size() / model.dim);
  }
  if (req.has_initial_channels() && model.feature_names != nullptr) {
    const undriven::v1::PushChannelsRequest& ic = req.initial_channels();
    if (ic.channels_size() == 0 || ic.release()) {
      return absl::InvalidArgumentError("initial_channels: name the channels (and no release)");
    }
    if (ic.time_codes_size() > limits.max_initial_channel_samples) {
      return absl::InvalidArgumentError(
          absl::StrCat("initial_channels holds ", ic.time_codes_size(), " samples; at most ",
                       limits.max_initial_channel_samples, " (push the rest with PushChannels)"));
    }
    absl::StatusOr<ChannelPush> p = ToChannelPush(ic, *model.feature_names);
    if (!p.ok()) {
      return absl::Status(p.status().code(),
                          absl::StrCat("initial_channels: ", p.status().message()));
    }
    o.initial_channels = *std::move(p);
  }
  return o;
}

absl::StatusOr<CrowdOptions> ToCrowdOptions(const undriven::v1::CreateCrowdRequest& req,
                                            const ModelShape& model, const RequestLimits& limits) {
  const undriven::v1::CreateSessionRequest& d = req.defaults();
  if (d.unpaced()) return absl::InvalidArgumentError("defaults.unpaced: crowds are paced");
  if (d.frames_per_message() > 1) {
    return absl::InvalidArgumentError(
        "defaults.frames_per_message: a crowd sends one tick per message");
  }
  if (d.initial_tokens_size() > 0) {
    return absl::InvalidArgumentError(
        "defaults.initial_tokens: push a crowd's tokens with PushCrowdTokens");
  }
  if (d.initial_frames_size() > 0 || d.first_sequence() != 0) {
    return absl::InvalidArgumentError(
        "defaults.initial_frames / first_sequence: resume characters one by one in 'characters'");
  }
  if (absl::Status s = CheckCrowdCount(req.count(), limits.max_crowd_characters); !s.ok()) return s;
  if (req.characters_size() > static_cast<int>(req.count())) {
    return absl::InvalidArgumentError(absl::StrCat("characters holds ", req.characters_size(),
                                                   " entries for a crowd of ", req.count()));
  }
  if (req.encoding() != undriven::v1::CROWD_ENCODING_FLOAT &&
      req.encoding() != undriven::v1::CROWD_ENCODING_UINT16) {
    return absl::InvalidArgumentError(
        absl::StrCat("encoding: unknown value ", static_cast<int>(req.encoding())));
  }
  absl::StatusOr<SessionOptions> base = ToSessionOptions(d, model, limits);
  if (!base.ok()) {
    return absl::Status(base.status().code(), absl::StrCat("defaults: ", base.status().message()));
  }
  CrowdOptions o;
  o.defaults = *std::move(base);
  o.fallback = *ToSource(d.fallback_mode(), "fallback_mode");  // checked by ToSessionOptions
  o.count = static_cast<int>(req.count());
  o.quantized = req.encoding() == undriven::v1::CROWD_ENCODING_UINT16;
  o.max_characters_per_message =
      static_cast<int>(std::min<uint32_t>(req.max_characters_per_message(), req.count()));
  std::vector<bool> seen(req.count(), false);
  for (int i = 0; i < req.characters_size(); ++i) {
    const undriven::v1::CrowdCharacter& c = req.characters(i);
    auto bad = [&](const absl::Status& s) {
      return absl::Status(
          s.code(), absl::StrCat("characters[", i, "] (character ", c.index(), "): ", s.message()));
    };
    if (absl::Status s = CheckCharacterIndex(c.index(), req.count(), &seen); !s.ok()) return bad(s);
    undriven::v1::CreateSessionRequest one;
    one.set_first_sequence(c.first_sequence());
    *one.mutable_initial_frames() = c.initial_frames();
    if (absl::Status s = CheckNumbers(one, limits); !s.ok()) return bad(s);
    if (absl::Status s = CheckInitialFrames(one, model); !s.ok()) return bad(s);
    absl::StatusOr<TokenSourceChoice> mode = ToSource(c.mode(), "mode");
    if (!mode.ok()) return bad(mode.status());
    CrowdCharacterOptions co;
    co.index = static_cast<int>(c.index());
    co.seed = c.seed();
    co.has_mode = c.mode() != undriven::v1::MODE_UNSPECIFIED;
    if (absl::Status s = CheckLabel(c.action(), "action", limits); !s.ok()) return bad(s);
    if (absl::Status s = CheckLabel(c.style(), "style", limits); !s.ok()) return bad(s);
    co.action = c.action();
    co.style = c.style();
    co.client_tokens = *mode == TokenSourceChoice::kHold;
    co.source = *mode;
    co.first_sequence = c.first_sequence();
    if (c.initial_frames_size() > 0 && model.dim > 0) {
      co.initial_frames = Eigen::Map<const Eigen::MatrixXf>(c.initial_frames().data(), model.dim,
                                                            c.initial_frames_size() / model.dim);
    }
    o.characters.push_back(std::move(co));
  }
  return o;
}

absl::StatusOr<std::vector<std::pair<int, int>>> ToSegments(
    const google::protobuf::RepeatedPtrField<undriven::v1::TokenSegment>& segments,
    const RequestLimits& limits, absl::string_view what) {
  if (segments.size() > limits.max_push_segments) {
    return absl::ResourceExhaustedError(absl::StrCat(
        what, " holds at most ", limits.max_push_segments, " segments, got ", segments.size()));
  }
  int64_t frames = 0;
  for (int i = 0; i < segments.size(); ++i) {
    const auto& seg = segments[i];
    if (seg.frames() <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("segment ", i, ": frames must be > 0, got ", seg.frames()));
    }
    if (seg.token() < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("segment ", i, ": token ", seg.token(), " is negative"));
    }
    frames += seg.frames();
    if (frames > limits.max_token_frames) {
      return absl::ResourceExhaustedError(
          absl::StrCat(what, " adds more than ", limits.max_token_frames,
                       " frames of tokens; the limit is ", limits.max_token_frames));
    }
  }
  std::vector<std::pair<int, int>> out;
  out.reserve(segments.size());
  for (const auto& seg : segments) out.emplace_back(seg.token(), seg.frames());
  return out;
}

absl::StatusOr<ChannelPush> ToChannelPush(const undriven::v1::PushChannelsRequest& req,
                                          const std::vector<std::string>& feature_names) {
  ChannelPush p;
  if (req.release()) {
    if (req.channels_size() > 0 || req.time_codes_size() > 0 || req.values_size() > 0) {
      return absl::InvalidArgumentError(
          "release: a release carries no channels, time_codes or values");
    }
    p.release = true;
    return p;
  }
  if (req.channels_size() > static_cast<int>(feature_names.size())) {
    return absl::InvalidArgumentError(absl::StrCat(
        "channels names ", req.channels_size(), " channels; the model has ", feature_names.size()));
  }
  for (int i = 0; i < req.channels_size(); ++i) {
    const std::string& name = req.channels(i);
    const auto it = std::find(feature_names.begin(), feature_names.end(), name);
    if (it == feature_names.end()) {
      std::string some;
      for (size_t k = 0; k < feature_names.size() && k < 6; ++k)
        absl::StrAppend(&some, k ? ", " : "", feature_names[k]);
      return absl::InvalidArgumentError(
          absl::StrCat("unknown channel ", Quoted(name), " (the model's ", feature_names.size(),
                       " channels: ", some, ", ...; GetModelInfo.feature_names lists them)"));
    }
    const int c = static_cast<int>(it - feature_names.begin());
    if (std::find(p.channels.begin(), p.channels.end(), c) != p.channels.end()) {
      return absl::InvalidArgumentError(absl::StrCat("channel ", Quoted(name), " is named twice"));
    }
    p.channels.push_back(c);
  }
  if (!(req.hold_seconds() >= 0 && req.hold_seconds() <= kMaxHoldSeconds)) {
    return absl::InvalidArgumentError(absl::StrCat("hold_seconds must be in [0, ", kMaxHoldSeconds,
                                                   "], got ", req.hold_seconds()));
  }
  p.hold_seconds = req.hold_seconds();
  for (int i = 0; i < req.time_codes_size(); ++i) {
    const double t = req.time_codes(i);
    if (!std::isfinite(t) || t < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("time_codes[", i, "] is ", t, ": time codes are seconds >= 0"));
    }
    if (i > 0 && !(t > req.time_codes(i - 1))) {
      return absl::InvalidArgumentError(absl::StrCat("time codes go backwards: time_codes[", i,
                                                     "] = ", t, " after ", req.time_codes(i - 1)));
    }
    p.times.push_back(t);
  }
  // With no channels named the count is checked against the session's set.
  if (req.channels_size() > 0) {
    const int64_t want =
        static_cast<int64_t>(std::max(1, req.time_codes_size())) * req.channels_size();
    if (req.values_size() != want) {
      return absl::InvalidArgumentError(absl::StrCat(
          "values holds ", req.values_size(), " numbers, not ", std::max(1, req.time_codes_size()),
          " samples x ", req.channels_size(), " channels = ", want));
    }
  } else if (req.values_size() == 0 ||
             req.values_size() % std::max(1, req.time_codes_size()) != 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "values holds ", req.values_size(), " numbers for ", std::max(1, req.time_codes_size()),
        " samples: not a whole number per sample"));
  }
  for (int i = 0; i < req.values_size(); ++i) {
    if (!std::isfinite(req.values(i))) {
      const int C = req.channels_size() > 0
                        ? req.channels_size()
                        : req.values_size() / std::max(1, req.time_codes_size());
      const std::string name = req.channels_size() > 0 ? req.channels(i % C) : "";
      return absl::InvalidArgumentError(
          absl::StrCat("values: sample ", i / C, ", channel ",
                       name.empty() ? absl::StrCat(i % C) : Quoted(name), " is not finite"));
    }
  }
  p.values.assign(req.values().begin(), req.values().end());
  return p;
}

absl::StatusOr<std::vector<std::pair<int, int>>> ToSegments(
    const undriven::v1::PushTokensRequest& req, const RequestLimits& limits) {
  return ToSegments(req.segments(), limits, "a push");
}

}  // namespace undriven
