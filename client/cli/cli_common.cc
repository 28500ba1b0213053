// What the CLI's commands share (client/cli/cli.h).
#include <fnmatch.h>
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/cli/cli.h"
#include "client/client.h"
#include "client/terminal_view.h"
#include "engine/data/body_features.h"
#include "engine/data/bvh.h"
#include "engine/data/face_features.h"
#include "engine/util/command_line.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

// Ctrl-C / SIGTERM: the first one asks the command to stop (it closes its
// session, writes what it received and exits 0); a second one exits at once.
std::atomic<int> g_stop_signal{0};

void OnStopSignal(int sig) {
  if (g_stop_signal.exchange(sig) != 0) {
    std::signal(sig, SIG_DFL);
    std::raise(sig);
  }
}

}  // namespace

// Errors from the server read "CODE: message".
absl::Status FromServer(const absl::Status& s) {
  if (s.ok()) return s;
  return absl::Status(
      s.code() == absl::StatusCode::kInvalidArgument ? absl::StatusCode::kUnknown : s.code(),
      absl::StrCat(absl::StatusCodeToString(s.code()), ": ", s.message()));
}

// Without SA_RESTART, so that a read of stdin (drive) returns at once.
void CatchStopSignals() {
  struct sigaction sa = {};
  sa.sa_handler = OnStopSignal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

bool Interrupted() { return g_stop_signal.load() != 0; }

void SayInterrupted(const char* command, int64_t frames, const char* what) {
  std::fprintf(stderr, "%s: interrupted after %lld %s\n", command, static_cast<long long>(frames),
               what);
}

// What a session was made with, for people: "seed 8412...; --seed=8412...
// repeats this motion".
std::string SeedNote(uint64_t seed, bool asked) {
  return asked ? absl::StrCat("seed ", seed)
               : absl::StrCat("seed ", seed, " (picked by the server; --seed=", seed,
                              " repeats this motion)");
}

void AddSegments(const std::vector<std::pair<int, int>>& segments,
                 google::protobuf::RepeatedPtrField<v1::TokenSegment>* out) {
  for (const auto& [token, frames] : segments) {
    v1::TokenSegment* seg = out->Add();
    seg->set_token(token);
    seg->set_frames(frames);
  }
}

absl::StatusOr<StreamOptions> StreamOptionsFromFlags(
    const std::map<std::string, std::string>& specified) {
  StreamOptions o;
  o.specified = specified;
  o.model = absl::GetFlag(FLAGS_model);
  o.mode_name = absl::GetFlag(FLAGS_mode);
  if (absl::Status s =
          CheckChoice("mode", o.mode_name, {"default", "random", "ar", "clips", "tokens"});
      !s.ok())
    return s;
  o.mode = *ModeFromName(o.mode_name);  // one of CheckChoice's
  o.action = absl::GetFlag(FLAGS_action);
  o.style = absl::GetFlag(FLAGS_style);
  std::string draw = absl::GetFlag(FLAGS_draw);
  if (absl::Status s = CheckChoice("draw", draw, {"default", "uniform", "data_frequency"}); !s.ok())
    return s;
  if (absl::GetFlag(FLAGS_uniform)) {
    if (draw == "data_frequency")
      return absl::InvalidArgumentError("--uniform contradicts --draw=data_frequency");
    draw = "uniform";
  }
  o.draw = draw == "uniform"          ? v1::TOKEN_DRAW_UNIFORM
           : draw == "data_frequency" ? v1::TOKEN_DRAW_DATA_FREQUENCY
                                      : v1::TOKEN_DRAW_UNSPECIFIED;
  o.seconds = absl::GetFlag(FLAGS_seconds);
  if (!(o.seconds > 0)) return absl::InvalidArgumentError("--seconds must be > 0");
  o.fps = absl::GetFlag(FLAGS_fps);
  if (!(o.fps >= 0)) return absl::InvalidArgumentError("--fps must be >= 0");
  o.seed = absl::GetFlag(FLAGS_seed);
  o.unpaced = absl::GetFlag(FLAGS_unpaced);
  o.frames_per_message = absl::GetFlag(FLAGS_frames_per_message);
  if (o.frames_per_message < 1 || o.frames_per_message > 8) {
    return absl::InvalidArgumentError("--frames_per_message must be 1..8");
  }
  if (const std::string t = absl::GetFlag(FLAGS_tokens); !t.empty()) {
    absl::StatusOr<std::vector<std::pair<int, int>>> segs = ParseSegments(t);
    if (!segs.ok())
      return absl::InvalidArgumentError(absl::StrCat("--tokens: ", segs.status().message()));
    o.tokens = *std::move(segs);
  }
  o.format = absl::GetFlag(FLAGS_format);
  if (absl::Status s = CheckChoice("format", o.format, {"terminal", "csv", "bvh", "livelink"});
      !s.ok())
    return s;
  o.out = absl::GetFlag(FLAGS_out);
  if (o.format != "terminal" && o.out.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--format=", o.format, " writes a file: --out is required"));
  }
  if (o.format == "terminal" && !o.out.empty()) {
    return absl::InvalidArgumentError(
        "--out writes a file: give --format=csv, bvh (body) or livelink (face)");
  }
  if (o.unpaced && specified.count("frames_per_message")) {
    return absl::InvalidArgumentError(
        "--frames_per_message applies to paced streams; --unpaced sends whatever is ready");
  }
  if (!o.tokens.empty()) {
    if (o.mode != v1::MODE_TOKENS && o.mode != v1::MODE_UNSPECIFIED) {
      return absl::InvalidArgumentError(absl::StrCat(
          "--tokens plays the given tokens: use --mode=tokens (or no --mode), not --mode=",
          o.mode_name));
    }
    o.mode = v1::MODE_TOKENS;  // then the model's default
    o.mode_name = "tokens";
  }
  return o;
}

// Checks the flags against the model before any frame is made: a flag that
// does not apply to it is an error that says why, and --draw with the
// model's autoregressive default means random tokens (said on stderr).
// The model's labels of one kind, "bow, bye, ..." (or "none").
std::string LabelList(const google::protobuf::RepeatedPtrField<v1::Label>& labels) {
  std::string out;
  for (const v1::Label& l : labels) absl::StrAppend(&out, out.empty() ? "" : ", ", l.name());
  return out.empty() ? "none" : out;
}

// --action / --style against what the model knows, before any session.
absl::Status CheckLabels(const v1::ModelInfo& info, const std::string& action,
                         const std::string& style) {
  if (action.empty() && style.empty()) return absl::OkStatus();
  if (info.actions_size() == 0 && info.styles_size() == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("model ", info.name(), " has no labels (undriven-train labels adds them)"));
  }
  auto known = [](const google::protobuf::RepeatedPtrField<v1::Label>& ls, const std::string& n) {
    for (const v1::Label& l : ls)
      if (l.name() == n) return true;
    return false;
  };
  if (!action.empty() && !known(info.actions(), action)) {
    return absl::InvalidArgumentError(absl::StrCat("--action=", action, ": model ", info.name(),
                                                   "'s actions are ", LabelList(info.actions())));
  }
  if (!style.empty() && !known(info.styles(), style)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--style=", style, ": model ", info.name(), "'s ",
        info.kind() == "face" ? "emotions" : "styles", " are ", LabelList(info.styles())));
  }
  return absl::OkStatus();
}

absl::Status CheckAgainstModel(const v1::ModelInfo& info, StreamOptions* o) {
  const std::map<std::string, std::string>& given = o->specified;
  const std::string model = absl::StrCat("model ", info.name(), " (", info.kind(), ")");
  if (o->format == "bvh" && info.kind() != "body")
    return absl::InvalidArgumentError(absl::StrCat("--format=bvh needs a body model; ", model,
                                                   " is not one (--format=csv or livelink)"));
  if (o->format == "livelink" && info.kind() != "face")
    return absl::InvalidArgumentError(absl::StrCat("--format=livelink needs a face model; ", model,
                                                   " is not one (--format=csv or bvh)"));
  for (const auto& [token, frames] : o->tokens) {
    if (token >= info.codebook_size()) {
      return absl::InvalidArgumentError(absl::StrCat("--tokens: token ", token, " is outside [0, ",
                                                     info.codebook_size(), "): ", model, " has ",
                                                     info.codebook_size(), " tokens"));
    }
  }
  if (absl::Status s = CheckLabels(info, o->action, o->style); !s.ok()) return s;
  if (!o->action.empty() || !o->style.empty()) {
    if (o->mode == v1::MODE_AUTO_RANDOM || o->mode == v1::MODE_AUTO_AUTOREGRESSIVE) {
      return absl::InvalidArgumentError(
          "--action / --style play takes of that label: leave --mode out (or --mode=clips, "
          "--mode=tokens)");
    }
    return absl::OkStatus();  // the takes' tokens: the token-prior flags do not apply
  }
  const std::string& def = info.default_token_source();
  const v1::Mode model_mode = def == "autoregressive" ? v1::MODE_AUTO_AUTOREGRESSIVE
                              : def == "clips"        ? v1::MODE_AUTO_CLIPS
                                                      : v1::MODE_AUTO_RANDOM;
  // The source that plays: the mode's, or in token mode the fallback's.
  v1::Mode source = o->mode == v1::MODE_TOKENS ? o->fallback : o->mode;
  const bool source_from_model = source == v1::MODE_UNSPECIFIED;
  if (source_from_model) source = model_mode;
  if (source == v1::MODE_AUTO_CLIPS && !source_from_model && info.actions_size() == 0 &&
      info.styles_size() == 0 &&
      std::find(info.token_sources().begin(), info.token_sources().end(), "clips") ==
          info.token_sources().end()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--mode=clips plays the training takes' tokens; ", model,
                     " has none (undriven-train labels adds them)"));
  }
  const bool draw_given = given.count("draw") || given.count("uniform");
  if (draw_given && source != v1::MODE_AUTO_RANDOM) {
    if (!source_from_model) {
      return absl::InvalidArgumentError(
          source == v1::MODE_AUTO_CLIPS
              ? "--draw applies to random tokens; --mode=clips plays the training takes' tokens"
              : "--draw applies to random tokens; --mode=ar samples the token prior (--top_k, "
                "--temperature)");
    }
    std::fprintf(stderr, "note: --draw asks for random tokens: %s's default is %s\n",
                 info.name().c_str(), def.c_str());
    source = v1::MODE_AUTO_RANDOM;
    if (o->mode == v1::MODE_TOKENS) {
      o->fallback = v1::MODE_AUTO_RANDOM;
    } else {
      o->mode = v1::MODE_AUTO_RANDOM;
    }
  }
  if (source == v1::MODE_AUTO_AUTOREGRESSIVE && !info.has_token_prior())
    return absl::InvalidArgumentError(absl::StrCat("--mode=ar needs a token prior; ", model,
                                                   " has none (undriven-train prior makes one)"));
  if (o->draw == v1::TOKEN_DRAW_DATA_FREQUENCY && !info.has_token_prior())
    return absl::InvalidArgumentError(
        absl::StrCat("--draw=data_frequency needs a token prior; ", model, " has none"));
  if (source != v1::MODE_AUTO_AUTOREGRESSIVE) {
    for (const char* flag : {"top_k", "temperature"}) {
      if (!given.count(flag)) continue;
      return absl::InvalidArgumentError(absl::StrCat(
          "--", flag, " applies to autoregressive tokens; this stream plays ",
          source == v1::MODE_AUTO_CLIPS ? "the training takes' tokens" : "random tokens",
          source_from_model ? absl::StrCat(" (", info.name(), "'s default)") : "",
          ": add --mode=ar"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<PushOptions> PushOptionsFromFlags(
    const std::map<std::string, std::string>& specified) {
  PushOptions o;
  o.session = absl::GetFlag(FLAGS_session);
  if (o.session.empty()) return absl::InvalidArgumentError("push needs --session");
  o.action = absl::GetFlag(FLAGS_action);
  o.style = absl::GetFlag(FLAGS_style);
  if (!o.action.empty() || !o.style.empty()) {
    if (!absl::GetFlag(FLAGS_tokens).empty() || !absl::GetFlag(FLAGS_file).empty())
      return absl::InvalidArgumentError("push takes --action / --style or tokens, not both");
    if (specified.count("seconds")) {
      o.seconds = absl::GetFlag(FLAGS_seconds);
      if (!(o.seconds > 0 && o.seconds <= 600))
        return absl::InvalidArgumentError("--seconds must be in (0, 600] (leave it out: once)");
    }
    return o;
  }
  std::string text = absl::GetFlag(FLAGS_tokens);
  if (const std::string f = absl::GetFlag(FLAGS_file); !f.empty()) {
    if (!text.empty()) return absl::InvalidArgumentError("give --tokens or --file, not both");
    absl::StatusOr<std::string> t = ReadFile(f);
    if (!t.ok()) return absl::InvalidArgumentError(t.status().message());
    text = *t;
  }
  if (text.empty()) return absl::InvalidArgumentError("push needs --tokens or --file");
  absl::StatusOr<std::vector<std::pair<int, int>>> segs = ParseSegments(text);
  if (!segs.ok()) return absl::InvalidArgumentError(segs.status().message());
  o.segments = *std::move(segs);
  o.replace = absl::GetFlag(FLAGS_replace);
  return o;
}

FeatureSpec SpecFromInfo(const v1::ModelInfo& info, double fps) {
  FeatureSpec spec;
  spec.kind = info.kind() == "body" ? MotionKind::kBody : MotionKind::kFace;
  spec.fps = fps;
  spec.names.assign(info.feature_names().begin(), info.feature_names().end());
  spec.bvh_hierarchy = info.bvh_hierarchy();
  spec.motion_root = info.motion_root();
  return spec;
}

absl::Status WriteOutput(const std::string& format, const std::string& path,
                         const FeatureSpec& spec, const Eigen::MatrixXf& frames) {
  std::string text;
  if (format == "csv") {
    for (size_t i = 0; i < spec.names.size(); ++i)
      absl::StrAppend(&text, i ? "," : "", spec.names[i]);
    text += "\n";
    for (int t = 0; t < frames.cols(); ++t) {
      for (int c = 0; c < frames.rows(); ++c)
        absl::StrAppendFormat(&text, "%s%.6g", c ? "," : "", frames(c, t));
      text += "\n";
    }
  } else if (format == "livelink") {
    if (spec.kind != MotionKind::kFace)
      return absl::InvalidArgumentError("--format=livelink needs a face model");
    text = FaceFramesToCsv(spec, frames);
  } else if (format == "bvh") {
    if (spec.kind != MotionKind::kBody)
      return absl::InvalidArgumentError("--format=bvh needs a body model");
    absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
    if (!rig.ok()) return rig.status();
    text = WriteBvh(BodyFramesToBvh(*rig, frames.cast<double>(), spec.fps));
  } else {
    return absl::InvalidArgumentError(absl::StrCat("unknown --format '", format, "'"));
  }
  return WriteFileAtomic(path, text);
}

// Prints the first `max` frames of `ch` (all of them for max < 0), a line each.
void PrintChunk(const v1::FrameChunk& ch, const std::vector<std::string>& names, int dim,
                MovingChannels* channels, int64_t max) {
  const int n = max < 0 ? ch.time_codes_size()
                        : static_cast<int>(std::min<int64_t>(max, ch.time_codes_size()));
  for (int i = 0; i < n; ++i) {
    const float* v = ch.values().data() + static_cast<size_t>(i) * dim;
    const std::string line =
        FrameLine(ch.first_sequence() + i, ch.time_codes(i),
                  i < ch.tokens_size() ? ch.tokens(i) : -1, ch.model_version(), names, v, channels);
    std::printf("%s\n", line.c_str());
  }
  std::fflush(stdout);
}

// ", action bow, style tired" for the session line ("" without labels).
std::string LabelNote(const std::string& action, const std::string& style) {
  std::string out;
  if (!action.empty()) absl::StrAppend(&out, ", action ", action);
  if (!style.empty()) absl::StrAppend(&out, ", style ", style);
  return out;
}

const char* TokensName(const v1::StreamHeader& h) {
  return h.mode() == v1::MODE_AUTO_AUTOREGRESSIVE          ? "autoregressive tokens"
         : h.mode() == v1::MODE_AUTO_CLIPS                 ? "the takes' tokens"
         : h.mode() == v1::MODE_TOKENS                     ? "pushed tokens"
         : h.token_draw() == v1::TOKEN_DRAW_DATA_FREQUENCY ? "data-frequency random tokens"
                                                           : "uniform random tokens";
}

void SetTokenSource(const StreamOptions& o, v1::CreateSessionRequest* req) {
  req->set_model(o.model);
  req->set_mode(o.mode);
  req->set_fallback_mode(o.fallback);
  req->set_seed(o.seed);
  req->set_token_draw(o.draw);                 // unspecified: the model's measured default
  req->set_top_k(absl::GetFlag(FLAGS_top_k));  // 0: the model's
  req->set_temperature(absl::GetFlag(FLAGS_temperature));  // 0: the model's
  req->set_action(o.action);
  req->set_style(o.style);
  // Given tokens play from the first frame.
  AddSegments(o.tokens, req->mutable_initial_tokens());
}

// A take (a face's Live Link CSV, a body's BVH) in the model's features at its fps.
absl::StatusOr<MotionClip> ReadTake(const v1::ModelInfo& info, const std::string& file) {
  absl::StatusOr<std::string> text = ReadFile(file);
  if (!text.ok()) return text.status();
  FeatureSpec spec = SpecFromInfo(info, info.fps());
  if (spec.kind == MotionKind::kFace) {
    absl::StatusOr<LiveLinkTake> take = ParseLiveLinkCsv(*text, file);
    if (!take.ok()) return take.status();
    return FaceClipFromTake(*take, file, &spec);  // must have the model's channels in order
  }
  absl::StatusOr<BvhClip> bvh = ParseBvh(*text, file);
  if (!bvh.ok()) return bvh.status();
  absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
  if (!rig.ok()) return rig.status();
  return BodyClipFromBvh(*bvh, *rig, file, spec.fps);
}

// The Assistant's receiving side: every frame a tracker completes
// (/VMC/Ext/Blend/Apply) is encoded to its token, which replaces the
// session's queue for `hold` seconds; a tracker that stops sending leaves
// the session to its fallback mode once the last token has played.
// The channels of `names` that comma-separated `globs` match ('JawOpen,Mouth*'),
// in the model's order, each once; a glob matching none is InvalidArgument.
absl::StatusOr<std::vector<int>> MatchChannels(const std::string& flag, const std::string& globs,
                                               const std::vector<std::string>& names,
                                               const std::string& model) {
  std::vector<bool> chosen(names.size(), false);
  for (absl::string_view g : absl::StrSplit(globs, ',', absl::SkipWhitespace())) {
    const std::string glob(absl::StripAsciiWhitespace(g));
    bool matched = false;
    for (size_t c = 0; c < names.size(); ++c) {
      if (fnmatch(glob.c_str(), names[c].c_str(), 0) != 0) continue;
      matched = chosen[c] = true;
    }
    if (!matched) {
      std::vector<std::string> some(names.begin(),
                                    names.begin() + std::min<size_t>(6, names.size()));
      return absl::InvalidArgumentError(
          absl::StrCat("--", flag, ": '", glob, "' matches none of model ", model, "'s ",
                       names.size(), " channels (", absl::StrJoin(some, ", "), ", ...)"));
    }
  }
  std::vector<int> index;
  for (size_t c = 0; c < names.size(); ++c)
    if (chosen[c]) index.push_back(static_cast<int>(c));
  return index;
}

// Where `reload` asks: --admin_server, else --server's host at its port + 2
// (undriven-server's default admin port), else --server itself.
std::string AdminAddress(std::string* why) {
  if (std::string a = absl::GetFlag(FLAGS_admin_server); !a.empty()) {
    *why = "--admin_server";
    return a;
  }
  const std::string server = absl::GetFlag(FLAGS_server);
  const size_t colon = server.rfind(':');
  int port = 0;
  if (colon != std::string::npos && absl::SimpleAtoi(server.substr(colon + 1), &port) && port > 0 &&
      port + 2 <= 65535) {
    *why = "--server's port + 2, the server's default admin port; --admin_server to change";
    return absl::StrCat(server.substr(0, colon), ":", port + 2);
  }
  *why = "--server";
  return server;
}

// The connection: TLS files, API key, admin channel.
absl::StatusOr<std::unique_ptr<MotionClient>> Connect() {
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> creds = ChannelCredentials(
      {absl::GetFlag(FLAGS_tls_ca), absl::GetFlag(FLAGS_tls_cert), absl::GetFlag(FLAGS_tls_key)});
  if (!creds.ok()) return absl::InvalidArgumentError(creds.status().message());
  ClientOptions o;
  o.api_key = absl::GetFlag(FLAGS_api_key);
  if (const char* env = std::getenv("UNDRIVEN_API_KEY"); o.api_key.empty() && env != nullptr) {
    o.api_key = env;
  }
  std::string why;
  o.admin_channel = grpc::CreateChannel(AdminAddress(&why), *creds);
  return std::make_unique<MotionClient>(grpc::CreateChannel(absl::GetFlag(FLAGS_server), *creds),
                                        std::move(o));
}

}  // namespace undriven
