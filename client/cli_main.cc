// undriven: command-line client for the motion service.
//
//   undriven info     [--server=localhost:50051] [--model=NAME]
//   undriven stream   [--mode=default|random|ar|clips|tokens] [--action=A] [--style=S]
//                     [--draw=default|uniform|data_frequency] [--seconds=5] [--fps=0]
//                     [--seed=0] [--unpaced] [--frames_per_message=1] [--tokens="3:20,7:40"]
//                     [--format=terminal|csv|bvh|livelink] [--out=FILE]
//   undriven follow   --file=take.csv|.bvh --channels='JawOpen,Mouth*' [--hold=0.5]
//                     [stream's flags]: the take's channels driven, the rest generated
//   undriven push     --session=ID (--tokens="3:20,7:40" | --file=F) [--replace]
//                     or --session=ID --action=A [--style=S] [--seconds=S]
//   undriven drive    (reads "token frames" / "action NAME [s]" lines from stdin)
//   undriven labels   [--model=NAME]
//   undriven livelink --to=HOST:PORT [--subject=NAME]
//   undriven vmc      --to=HOST:PORT [--listen=PORT]
//   undriven web      [--port=8080] [--web_host=127.0.0.1] [--web_root=build/web]
//   undriven tokens | encode --file=F | reload [--model=NAME] | health [--model=NAME]
//   undriven crowd    [--count=100] [--seconds=5] [--quantize] [--format=summary|csv --out=F]
//
// `stream` creates a session, prints or records its frames for --seconds of
// motion and closes it; --format=bvh / livelink write a file Blender or
// Unreal opens (through the engine's exporters). --help lists every flag.
#include <fnmatch.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <iostream>
#include <map>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/mutex.h"
#include "client/client.h"
#include "client/livelink_udp.h"
#include "client/osc.h"
#include "client/resume.h"
#include "client/terminal_view.h"
#include "client/vmc.h"
#include "client/vmc_body.h"
#include "client/web_bridge.h"
#include "engine/data/body_features.h"
#include "engine/data/bvh.h"
#include "engine/data/face_features.h"
#include "engine/util/command_line.h"
#include "engine/util/file.h"
#include "proto/grpc/health/v1/health.grpc.pb.h"

ABSL_FLAG(std::string, server, "localhost:50051", "the server's host:port");
ABSL_FLAG(std::string, admin_server, "",
          "reload: the server's admin address (default: --server's host at its port + 2, where "
          "undriven-server puts it unless told otherwise; or its main port, with an admin "
          "--api_key)");
ABSL_FLAG(std::string, api_key, "",
          "API key secret, sent as 'authorization: Bearer <key>' (default: $UNDRIVEN_API_KEY)");
ABSL_FLAG(std::string, tls_ca, "",
          "TLS: PEM CA of the server's certificate (TLS on when any --tls_ flag is set)");
ABSL_FLAG(std::string, tls_cert, "", "mTLS: PEM client certificate");
ABSL_FLAG(std::string, tls_key, "", "mTLS: PEM key of --tls_cert");
ABSL_FLAG(std::string, model, "", "model name (empty: the server's default model)");
ABSL_FLAG(std::string, mode, "default",
          "stream: default (the model's best source, measured by the trainer; `undriven info` "
          "shows it), random, ar (the token prior), clips (the training takes' own tokens, "
          "one take at a time) or tokens (--tokens, then the default)");
ABSL_FLAG(double, seconds, 5,
          "stream: seconds of motion to receive; push --action: how long it plays (not given: "
          "once through one take)");
ABSL_FLAG(std::string, action, "",
          "stream, vmc, livelink, web, crowd, push: play this action (the model's labels: "
          "`undriven labels`), e.g. bow, walk, wave-right-hand");
ABSL_FLAG(std::string, style, "",
          "stream, vmc, livelink, web, crowd, push: in this style (a face: emotion), e.g. tired, "
          "happy, sad");
ABSL_FLAG(double, fps, 0, "stream: frame rate (0: the model's)");
ABSL_FLAG(uint64_t, seed, 0,
          "stream, drive, crowd, bridges: the session's seed (same seed, same motion; 0: the "
          "server picks a new one each time and the CLI prints it)");
ABSL_FLAG(bool, unpaced, false, "stream: as fast as the client reads, not in real time");
ABSL_FLAG(std::string, draw, "default",
          "stream, random tokens: default (the model's), uniform or data_frequency (by how often "
          "the training data uses each token)");
ABSL_FLAG(bool, uniform, false, "stream: the same as --draw=uniform");
ABSL_FLAG(int, top_k, 0,
          "stream, crowd, bridges, AR tokens: sample among the k likeliest (0: the model's)");
ABSL_FLAG(double, temperature, 0,
          "stream, crowd, bridges, AR tokens: the prior's temperature, up to 100 (0: the "
          "model's; above 1 samples more evenly)");
ABSL_FLAG(int, frames_per_message, 1,
          "stream: frames per message, made up to n-1 periods ahead (1..8)");
ABSL_FLAG(std::string, tokens, "",
          "stream, push: token segments 'token:frames,...', e.g. 3:20,7:40");
ABSL_FLAG(std::string, format, "terminal", "stream: terminal, csv, bvh (body) or livelink (face)");
ABSL_FLAG(std::string, out, "", "stream: output file (needed for every --format but terminal)");
ABSL_FLAG(std::string, session, "", "push: the session id");
ABSL_FLAG(std::string, file, "",
          "push: read the token segments from this file instead of --tokens; encode, follow: the "
          "take (a face's Live Link CSV, a body's BVH)");
ABSL_FLAG(bool, replace, false, "push: replace the queued tokens instead of appending");
ABSL_FLAG(std::string, channels, "",
          "follow: the take's channels that drive the session, comma-separated globs of the "
          "model's feature names, e.g. 'JawOpen,Mouth*' (a face's mouth) or 'root_*' (a body's "
          "path)");
ABSL_FLAG(std::string, write_take, "",
          "follow: also write the take as it is followed (the model's channels at its frame "
          "rate, in --format) to this file, to compare with what streams");
ABSL_FLAG(double, hold, 0,
          "follow: seconds a driven channel keeps its last value without a newer one before "
          "generation takes it back (0: the server's 0.5)");
ABSL_FLAG(std::string, to, "",
          "livelink, vmc: where the app listens, host:port (default: livelink 127.0.0.1:11111, "
          "Unreal's Live Link Face port; vmc 127.0.0.1:39539, the VMC receiver port)");
ABSL_FLAG(std::string, blend_names, "arkit",
          "vmc: blendshape names, arkit (perfect-sync PascalCase, as Live Link Face writes them) "
          "or vrm0 (VRM 0.x presets Blink, A, I, U, E, O, Joy, ...; client/vmc.h has the table)");
ABSL_FLAG(bool, no_bundle, false,
          "vmc: send each frame as single OSC messages instead of one bundle (some receivers "
          "reject bundles)");
ABSL_FLAG(bool, no_resume, false,
          "stream: end with the error when the server goes away, instead of resuming the "
          "session on another replica");
ABSL_FLAG(std::string, vmc_map, UNDRIVEN_VMC_MAP,
          "vmc, body models: the humanoid mapping of the rig (client/vmc_body.h)");
ABSL_FLAG(std::string, listen, "",
          "vmc: also act as a VMC Assistant: PORT or HOST:PORT where a tracker sends VMC "
          "blendshapes; the avatar follows it and idles in --mode when it stops");
ABSL_FLAG(double, hold_seconds, 0.25,
          "vmc --listen: how long each tracker frame's token (or, with --follow_channels, its "
          "values) holds before idling takes over");
ABSL_FLAG(std::string, follow_channels, "",
          "vmc --listen: drive only these channels from the tracker (comma-separated globs of the "
          "model's feature names, e.g. 'JawOpen,Mouth*'); the rest stays generated around them "
          "(default: every frame's token)");
ABSL_FLAG(std::string, subject, "Undriven", "livelink: the Live Link subject name");
ABSL_FLAG(std::string, device_id, "",
          "livelink: the device id in each packet (default: a UUID, as the app sends, stable for "
          "this machine and --subject; receivers such as PyLiveLinkFace need that shape)");
ABSL_FLAG(int, port, 8080, "web: the HTTP / WebSocket port");
ABSL_FLAG(std::vector<std::string>, allow_origin, {},
          "web: other origins whose pages may open sessions, exactly as the browser sends them "
          "(https://studio.example:8443; * for any). Default: only pages this bridge served, "
          "and clients that send no Origin");
ABSL_FLAG(std::string, web_host, "127.0.0.1", "web: the address to listen on (0.0.0.0: all)");
ABSL_FLAG(std::string, web_root, UNDRIVEN_WEB_ROOT,
          "web: the built page (client/web/build.sh writes it to build/web)");
ABSL_FLAG(int, count, 100, "crowd: characters in the crowd");
ABSL_FLAG(int, first_character, 0,
          "crowd: stream characters from this index on (the others go on moving unseen)");
ABSL_FLAG(int, characters, 0, "crowd: stream this many characters (0: to the last)");
ABSL_FLAG(std::string, watch, "",
          "crowd: stream only these characters, wherever they are (e.g. 3,17,200-299; the "
          "others go on moving unseen); instead of --first_character / --characters");
ABSL_FLAG(bool, quantize, false,
          "crowd: 16-bit fixed-point values (half the bytes; error at most half a step of each "
          "channel's range / 65535)");
ABSL_FLAG(bool, force, false,
          "reload: serve the newest version even if it scores worse than the serving one");

namespace undriven {
namespace {

constexpr char kUsage[] =
    "undriven: command-line client for the motion service.\n"
    "usage: undriven info|stream|follow|push|drive|labels|livelink|vmc|web|tokens|encode|crowd|\n"
    "       reload|health\n"
    "       [--server=host:port] [flags]\n"
    "  info    the model's features, tokens and window\n"
    "  stream  a session's frames to the terminal or a file (--format, --out)\n"
    "  follow  as stream, with some channels of a take driven at its time codes (--file,\n"
    "          --channels='JawOpen,Mouth*') and the rest generated around them\n"
    "  push    token segments into a session (--session, --tokens or --file), or an action by\n"
    "          name (--session --action=bow [--style] [--seconds]: then the session's idle)\n"
    "  drive   a token session fed 'token frames' lines from stdin (and 'action NAME [seconds]',\n"
    "          'style NAME [seconds]' lines)\n"
    "  labels  the actions and styles (faces: emotions) a model plays, with their shares\n"
    "  livelink  a face session to Unreal as the Live Link Face app sends it (UDP, --to,\n"
    "          --subject), in real time, until interrupted (or for --seconds)\n"
    "  vmc     a face or body session as a VMC Performer (OSC over UDP to VSeeFace, VNyan, "
    "Warudo...;\n"
    "          --to, --blend_names, --no_bundle), in real time, until interrupted; with\n"
    "          --listen=PORT also a VMC Assistant: follows a tracker's blendshapes, idles when\n"
    "          it stops\n"
    "  web     a page for browsers (http://--web_host:--port/?model=face&mode=random) that\n"
    "          shows live sessions, over a WebSocket bridge, until interrupted\n"
    "  tokens  what each token looks like (decoded frame summary, training frequency)\n"
    "  encode  the tokens of a take (--file: Live Link CSV or BVH), as push segments\n"
    "  crowd   a crowd of --count characters over one stream for --seconds (--format=summary\n"
    "          prints a line a second; --format=csv --out=F writes every character's frames;\n"
    "          --first_character/--characters or --watch=3,17,200-299: only those characters)\n"
    "  reload  ask the server to look for new model versions\n"
    "  health  grpc.health.v1 Check (--model: one model): prints the status, exit 0 if SERVING";

// Errors from the server read "CODE: message".
absl::Status FromServer(const absl::Status& s) {
  if (s.ok()) return s;
  return absl::Status(
      s.code() == absl::StatusCode::kInvalidArgument ? absl::StatusCode::kUnknown : s.code(),
      absl::StrCat(absl::StatusCodeToString(s.code()), ": ", s.message()));
}

// Ctrl-C / SIGTERM: the first one asks the command to stop (it closes its
// session, writes what it received and exits 0); a second one exits at once.
std::atomic<int> g_stop_signal{0};

void OnStopSignal(int sig) {
  if (g_stop_signal.exchange(sig) != 0) {
    std::signal(sig, SIG_DFL);
    std::raise(sig);
  }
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

struct StreamOptions {
  std::string model;
  v1::Mode mode = v1::MODE_UNSPECIFIED;
  std::string mode_name;
  v1::TokenDraw draw = v1::TOKEN_DRAW_UNSPECIFIED;
  double seconds = 5, fps = 0;
  uint64_t seed = 0;  // 0: the server picks one
  bool unpaced = false;
  int frames_per_message = 1;
  std::vector<std::pair<int, int>> tokens;
  std::string format, out;
  std::string action, style;  // named control (empty: any)
  // Which flags the command line gave (for the checks against the model).
  std::map<std::string, std::string> specified;
  v1::Mode fallback = v1::MODE_UNSPECIFIED;  // token mode: the model's default
};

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
  o.mode = o.mode_name == "ar"       ? v1::MODE_AUTO_AUTOREGRESSIVE
           : o.mode_name == "tokens" ? v1::MODE_TOKENS
           : o.mode_name == "random" ? v1::MODE_AUTO_RANDOM
           : o.mode_name == "clips"  ? v1::MODE_AUTO_CLIPS
                                     : v1::MODE_UNSPECIFIED;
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

struct PushOptions {
  std::string session;
  std::vector<std::pair<int, int>> segments;
  bool replace = false;
  std::string action, style;  // a named push instead of segments
  double seconds = 0;         // 0: once
};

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
                MovingChannels* channels, int64_t max = -1) {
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

// `follow`: a take's chosen channels, driven into the session at their time
// codes (seconds from the stream's frame 0).
struct FollowPlan {
  std::vector<std::string> channels;
  std::vector<float> values;  // samples x channels, sample-major
  int samples = 0;
  double fps = 30;  // the take's samples per second
  double hold = 0;  // PushChannelsRequest.hold_seconds
  int initial = 0;  // samples sent with CreateSession
};

// Samples [from, to) of `plan` into `req`.
void AddSamples(const FollowPlan& plan, int from, int to, v1::PushChannelsRequest* req) {
  const size_t C = plan.channels.size();
  for (const std::string& c : plan.channels) req->add_channels(c);
  req->set_hold_seconds(plan.hold);
  for (int i = from; i < to; ++i) {
    req->add_time_codes(i / plan.fps);
    for (size_t c = 0; c < C; ++c) req->add_values(plan.values[static_cast<size_t>(i) * C + c]);
  }
}

absl::Status Stream(MotionClient& client, StreamOptions o, const FollowPlan* follow = nullptr,
                    const v1::ModelInfo* known = nullptr) {
  absl::StatusOr<v1::ModelInfo> info = known ? *known : client.GetModelInfo(o.model);
  if (!info.ok()) return FromServer(info.status());
  if (absl::Status c = CheckAgainstModel(*info, &o); !c.ok()) return c;
  v1::CreateSessionRequest req;
  SetTokenSource(o, &req);
  if (follow) AddSamples(*follow, 0, follow->initial, req.mutable_initial_channels());
  req.set_fps(o.fps);
  req.set_unpaced(o.unpaced);
  req.set_frames_per_message(static_cast<uint32_t>(o.frames_per_message));
  // The session resumes on another replica when its own goes away
  // (client/resume.h), unless --no_resume.
  ResumableSession::Options ro;
  ro.resume = !absl::GetFlag(FLAGS_no_resume);
  ro.on_resume = [](const ResumeEvent& e) {
    std::fprintf(stderr,
                 "stream: session %s broke (%s); resumed as %s at frame %llu after %.0f ms "
                 "without frames (%d attempts)\n",
                 e.old_session.c_str(), e.cause.ToString().c_str(), e.new_session.c_str(),
                 static_cast<unsigned long long>(e.next_sequence),
                 absl::ToDoubleMilliseconds(e.without_frames), e.attempts);
  };
  absl::StatusOr<std::unique_ptr<ResumableSession>> rs =
      ResumableSession::Create(&client, req, std::move(ro));
  if (!rs.ok()) return FromServer(rs.status());
  ResumableSession& s = **rs;
  const v1::StreamHeader& h = s.header();
  const int64_t want = std::max<int64_t>(1, static_cast<int64_t>(o.seconds * h.fps() + 0.5));
  std::vector<std::string> names(h.feature_names().begin(), h.feature_names().end());
  std::fprintf(
      stderr, "session %s: model %s v%lld, %d features at %.0f fps, %s%s, %s; %lld frames\n",
      s.session_id().c_str(), h.model_name().c_str(), static_cast<long long>(h.model_version()),
      h.dim(), h.fps(), TokensName(h), LabelNote(o.action, o.style).c_str(),
      SeedNote(h.seed(), o.seed != 0).c_str(), static_cast<long long>(want));
  // The rest of a followed take, pushed as room frees (a drive holds 4,096
  // samples waiting at most).
  std::atomic<bool> done{false};
  std::thread pusher;
  if (follow && follow->initial < follow->samples) {
    pusher = std::thread([&client, follow, &done, id = s.session_id()] {
      int next = follow->initial;
      while (next < follow->samples && !done.load() && !Interrupted()) {
        const int to = std::min(follow->samples, next + 256);
        v1::PushChannelsRequest push;
        push.set_session_id(id);
        AddSamples(*follow, next, to, &push);
        absl::StatusOr<int> pending = client.PushChannels(push);
        if (pending.ok()) {
          next = to;
        } else if (pending.status().code() == absl::StatusCode::kResourceExhausted) {
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        } else {
          std::fprintf(stderr, "follow: %s; the rest of the take is not driven\n",
                       FromServer(pending.status()).ToString().c_str());
          return;
        }
      }
    });
  }
  Eigen::MatrixXf frames(h.dim(), want);
  MovingChannels channels(h.dim());
  int64_t got = 0;
  absl::Status st = s.Run([&](const v1::FrameChunk& ch) {
    if (Interrupted()) return false;
    const int64_t take = std::min<int64_t>(want - got, ch.time_codes_size());
    if (o.format == "terminal") PrintChunk(ch, names, h.dim(), &channels, take);
    for (int i = 0; i < take; ++i, ++got) {
      frames.col(got) = Eigen::Map<const Eigen::VectorXf>(
          ch.values().data() + static_cast<size_t>(i) * h.dim(), h.dim());
    }
    return got < want;
  });
  done = true;
  if (pusher.joinable()) pusher.join();
  (void)s.Close();
  const bool interrupted = Interrupted() && got < want;
  if (!interrupted && !st.ok() && st.code() != absl::StatusCode::kCancelled) {
    if (got == 0 || o.format == "terminal") return FromServer(st);
    // Keep what came before the error, then report it.
    std::fprintf(stderr, "stream: %s after %lld frames\n", FromServer(st).ToString().c_str(),
                 static_cast<long long>(got));
  }
  if (interrupted) SayInterrupted("stream", got, "frames");
  if (o.format != "terminal") {
    if (absl::Status w =
            WriteOutput(o.format, o.out, SpecFromInfo(*info, h.fps()), frames.leftCols(got));
        !w.ok()) {
      return w;
    }
    std::fprintf(stderr, "wrote %lld frames to %s\n", static_cast<long long>(got), o.out.c_str());
  }
  if (!interrupted && !st.ok() && st.code() != absl::StatusCode::kCancelled) return FromServer(st);
  return absl::OkStatus();
}

// One line of `drive`'s input: "token frames", or "action NAME [seconds]" /
// "style NAME [seconds]" (no seconds: once through one take).
struct DriveLine {
  std::pair<int, int> seg;
  std::string action, style;  // set: a named push
  double seconds = 0;
  bool named() const { return !action.empty() || !style.empty(); }
};

// Reads lines until one parses (true) or input ends (false).
bool ReadDriveLine(DriveLine* out) {
  std::string line;
  while (!Interrupted() && std::getline(std::cin, line)) {
    std::vector<std::string> w = absl::StrSplit(line, ' ', absl::SkipWhitespace());
    if ((w.size() == 2 || w.size() == 3) && (w[0] == "action" || w[0] == "style")) {
      DriveLine d;
      (w[0] == "action" ? d.action : d.style) = w[1];
      if (w.size() == 3 && !(absl::SimpleAtod(w[2], &d.seconds) && d.seconds > 0)) {
        std::fprintf(stderr, "drive: want '%s NAME [seconds > 0]', got '%s'\n", w[0].c_str(),
                     line.c_str());
        continue;
      }
      *out = d;
      return true;
    }
    int t, f;
    if (std::sscanf(line.c_str(), "%d %d", &t, &f) == 2) {
      *out = DriveLine{{t, f}, "", "", 0};
      return true;
    }
    if (!absl::StripAsciiWhitespace(line).empty())
      std::fprintf(stderr, "drive: want 'token frames' or 'action NAME [seconds]', got '%s'\n",
                   line.c_str());
  }
  return false;
}

// `undriven drive`: a token session fed "token frames" lines. From a pipe or
// a file the first line's tokens play from the first frame; at the end of
// input the pushed frames play out, then the session closes.
absl::Status Drive(MotionClient& client, const std::string& model, uint64_t seed) {
  v1::CreateSessionRequest req;
  req.set_model(model);
  req.set_mode(v1::MODE_TOKENS);
  req.set_seed(seed);
  // Between pushes: takes of this label (the model's default without one).
  req.set_action(absl::GetFlag(FLAGS_action));
  req.set_style(absl::GetFlag(FLAGS_style));
  // Frames (counted from the first received) by which every pushed token
  // has played: pushes append to what is queued, or start now when the
  // queue already ran dry.
  int64_t pushed_until = 0;
  bool input_open = true;
  std::optional<DriveLine> pending;  // a first line that is a named push
  if (!isatty(STDIN_FILENO)) {
    DriveLine first;
    if (!ReadDriveLine(&first)) {
      input_open = false;
    } else if (first.named()) {
      pending = first;
    } else {
      AddSegments({first.seg}, req.mutable_initial_tokens());
      pushed_until = first.seg.second;
    }
  }
  std::string session_id;  // from the header, for named pushes
  std::unique_ptr<MotionClient::Drive> d = client.StartDrive(req);
  absl::Mutex mu;
  int64_t received = 0;
  int64_t print_limit = -1;  // once input ended: frames up to pushed_until only
  double fps = 0;
  bool ended = false;
  v1::StreamStatus final_status;
  bool have_status = false;
  std::thread reader([&] {
    v1::FrameStreamMessage m;
    std::vector<std::string> names;
    int dim = 0;
    std::optional<MovingChannels> channels;
    while (d->Read(&m)) {
      if (m.has_header()) {
        names.assign(m.header().feature_names().begin(), m.header().feature_names().end());
        dim = m.header().dim();
        channels.emplace(dim);
        absl::MutexLock l(&mu);
        fps = m.header().fps();
        session_id = m.header().session_id();
        std::fprintf(stderr,
                     "driving session %s (model %s v%lld, %s); type 'token frames' "
                     "lines, EOF to stop\n",
                     m.header().session_id().c_str(), m.header().model_name().c_str(),
                     static_cast<long long>(m.header().model_version()),
                     SeedNote(m.header().seed(), seed != 0).c_str());
      } else if (m.has_chunk() && dim > 0) {
        absl::MutexLock l(&mu);
        const int64_t n = m.chunk().time_codes_size();
        const int64_t show =
            print_limit < 0 ? n : std::max<int64_t>(0, std::min(n, print_limit - received));
        PrintChunk(m.chunk(), names, dim, &*channels, show);
        received += n;
      } else if (m.has_status()) {
        absl::MutexLock l(&mu);
        final_status = m.status();
        have_status = true;
      }
    }
    absl::MutexLock l(&mu);
    ended = true;
  });
  DriveLine line;
  while (input_open && (pending || ReadDriveLine(&line))) {
    if (pending) line = *std::exchange(pending, std::nullopt);
    if (line.named()) {
      // A script plays in order: the action starts once what was pushed
      // before it has played.
      std::string id;
      {
        absl::MutexLock l(&mu);
        auto have_id = [&] { return !session_id.empty() || ended; };
        mu.AwaitWithTimeout(absl::Condition(&have_id), absl::Seconds(10));
        auto played = [&] { return ended || Interrupted() || received >= pushed_until; };
        const double wait_s = fps > 0 ? std::max<int64_t>(0, pushed_until - received) / fps + 2 : 5;
        mu.AwaitWithTimeout(absl::Condition(&played), absl::Seconds(wait_s));
        id = session_id;
      }
      if (id.empty()) break;
      absl::StatusOr<int64_t> n = client.PushAction(id, line.action, line.style, line.seconds);
      if (!n.ok()) {
        // A wrong name is the user's to fix; the session goes on.
        std::fprintf(stderr, "drive: %s\n", std::string(FromServer(n.status()).message()).c_str());
        continue;
      }
      absl::MutexLock l(&mu);
      pushed_until = std::max(pushed_until, received + *n);
      continue;
    }
    if (!d->Push({line.seg}, false)) break;  // the stream ended; Finish says why
    absl::MutexLock l(&mu);
    pushed_until = std::max(pushed_until, received) + line.seg.second;
  }
  {
    // End of input: let the pushed frames play (at most their duration plus
    // 2 s), then close our side; the server ends the session and the stream.
    absl::MutexLock l(&mu);
    print_limit = pushed_until;
    auto played = [&] { return ended || Interrupted() || (fps > 0 && received >= pushed_until); };
    const double wait_s = fps > 0 ? std::max<int64_t>(0, pushed_until - received) / fps + 2 : 5;
    mu.AwaitWithTimeout(absl::Condition(&played), absl::Seconds(wait_s));
  }
  d->CloseWrites();
  reader.join();  // Read returned false: no other thread is in Read now
  absl::Status s = d->Finish();
  if (!s.ok() && s.code() != absl::StatusCode::kCancelled) return FromServer(s);
  // The stream's last message says how the session ended.
  if (have_status && final_status.code() != 0) {
    return FromServer(
        absl::Status(static_cast<absl::StatusCode>(final_status.code()), final_status.message()));
  }
  if (Interrupted()) SayInterrupted("drive", received, "frames");
  std::fprintf(stderr, "session ended after %lld frames: %s\n",
               static_cast<long long>(have_status ? final_status.frames_sent() : received),
               have_status && !final_status.message().empty() ? final_status.message().c_str()
                                                              : "closed at the end of input");
  return absl::OkStatus();
}

// Makes the datagrams of one frame (raw values in header order).
using DatagramFn = std::function<absl::Status(const float* values, uint64_t sequence,
                                              double seconds, std::vector<std::string>* out)>;
// Called once the session exists (its id and header), before frames flow.
using SessionFn = std::function<void(const std::string& session, const v1::StreamHeader&)>;

// The bridges' loop: a real-time session whose frames become UDP datagrams
// for an app, as they arrive. `seconds` <= 0: until interrupted. `check`
// runs on the header before the first frame (e.g. "is this a face?").
absl::Status StreamToUdp(MotionClient& client, const StreamOptions& o_in, double seconds,
                         const std::string& bridge, const std::string& to,
                         const std::function<absl::Status(const v1::StreamHeader&)>& check,
                         const DatagramFn& make, const SessionFn& started = nullptr) {
  absl::StatusOr<UdpSender> udp = UdpSender::Open(to);
  if (!udp.ok()) return absl::InvalidArgumentError(absl::StrCat("--to: ", udp.status().message()));
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(o_in.model);
  if (!info.ok()) return FromServer(info.status());
  StreamOptions o = o_in;
  if (absl::Status c = CheckAgainstModel(*info, &o); !c.ok()) return c;
  v1::CreateSessionRequest req;
  SetTokenSource(o, &req);
  // Bridges that take tokens while they stream (vmc --listen) need a token
  // session; the chosen mode is what it idles in.
  if (started && o.mode != v1::MODE_TOKENS) {
    req.set_mode(v1::MODE_TOKENS);
    req.set_fallback_mode(o.mode);
  }
  absl::StatusOr<v1::CreateSessionResponse> s = client.CreateSession(req);
  if (!s.ok()) return FromServer(s.status());
  const v1::StreamHeader& h = s->header();
  if (absl::Status c = check(h); !c.ok()) {
    (void)client.CloseSession(s->session_id());
    return absl::InvalidArgumentError(absl::StrCat("model ", h.model_name(), ": ", c.message()));
  }
  const double fps = h.fps();
  const int64_t want = seconds > 0 ? static_cast<int64_t>(seconds * fps + 0.5) : -1;
  std::fprintf(stderr, "%s: session %s (model %s v%lld, %.0f fps, %s, %s) -> %s%s\n",
               bridge.c_str(), s->session_id().c_str(), h.model_name().c_str(),
               static_cast<long long>(h.model_version()), fps, TokensName(h),
               SeedNote(h.seed(), o.seed != 0).c_str(), to.c_str(),
               want < 0 ? "; Ctrl-C to stop" : "");
  if (started) started(s->session_id(), h);
  int64_t sent = 0;
  absl::Status error;
  std::vector<std::string> datagrams;
  absl::Status st = client.Subscribe(s->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
    if (Interrupted()) return false;
    for (int i = 0; i < ch.time_codes_size() && (want < 0 || sent < want); ++i) {
      datagrams.clear();
      error = make(ch.values().data() + static_cast<size_t>(i) * h.dim(), ch.first_sequence() + i,
                   ch.time_codes(i), &datagrams);
      for (const std::string& d : datagrams) {
        if (!error.ok()) break;
        error = udp->Send(d);
      }
      if (!error.ok()) return false;
      if (++sent % static_cast<int64_t>(std::max(1.0, fps * 10)) == 0)
        std::fprintf(stderr, "%s: %lld frames sent\n", bridge.c_str(),
                     static_cast<long long>(sent));
    }
    return want < 0 || sent < want;
  });
  (void)client.CloseSession(s->session_id());
  if (!error.ok()) return error;
  if (Interrupted()) {
    SayInterrupted(bridge.c_str(), sent, "frames sent");
    return absl::OkStatus();
  }
  if (!st.ok() && st.code() != absl::StatusCode::kCancelled) return FromServer(st);
  std::fprintf(stderr, "%s: %lld frames sent\n", bridge.c_str(), static_cast<long long>(sent));
  return absl::OkStatus();
}

std::string ToOr(const char* fallback) {
  const std::string to = absl::GetFlag(FLAGS_to);
  return to.empty() ? fallback : to;
}

// `undriven livelink`: one Live Link Face datagram per frame.
absl::Status LiveLink(MotionClient& client, const StreamOptions& o, double seconds) {
  LiveLinkFaceFrame f;
  f.subject = absl::GetFlag(FLAGS_subject);
  f.device_id = absl::GetFlag(FLAGS_device_id);
  if (f.device_id.empty()) {
    f.device_id = DefaultLiveLinkDeviceId(f.subject);
  } else if (!IsUuidShaped(f.device_id)) {
    std::fprintf(stderr,
                 "livelink: note: --device_id '%s' is not a 36-character UUID as the app sends; "
                 "Unreal takes it, receivers such as PyLiveLinkFace do not\n",
                 f.device_id.c_str());
  }
  if (absl::StatusOr<std::string> probe = EncodeLiveLinkFacePacket(f); !probe.ok())
    return probe.status();
  std::array<int, kLiveLinkFaceValues> map{};
  auto check = [&](const v1::StreamHeader& h) {
    absl::StatusOr<std::array<int, kLiveLinkFaceValues>> m = LiveLinkFaceMapping(
        std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()));
    if (!m.ok()) return m.status();
    map = *m;
    // Integer rates as n/1, others in thousandths.
    const double fps = h.fps();
    const bool whole = fps == static_cast<int32_t>(fps);
    f.fps_numerator = whole ? static_cast<int32_t>(fps) : static_cast<int32_t>(fps * 1000 + 0.5);
    f.fps_denominator = whole ? 1 : 1000;
    return absl::OkStatus();
  };
  auto make = [&](const float* v, uint64_t seq, double, std::vector<std::string>* out) {
    for (int k = 0; k < kLiveLinkFaceValues; ++k) f.values[k] = map[k] < 0 ? 0 : v[map[k]];
    f.frame = static_cast<int32_t>(seq & 0x7fffffff);
    absl::StatusOr<std::string> packet = EncodeLiveLinkFacePacket(f);
    if (!packet.ok()) return packet.status();
    out->push_back(*std::move(packet));
    return absl::OkStatus();
  };
  return StreamToUdp(client, o, seconds, absl::StrCat("livelink (subject '", f.subject, "')"),
                     ToOr("127.0.0.1:11111"), check, make);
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

void FollowTracker(MotionClient& client, const v1::StreamHeader& h, const std::string& session,
                   UdpReceiver* rx, double hold, const std::atomic<bool>* stop) {
  absl::StatusOr<VmcTrackerInput> in = VmcTrackerInput::Create(
      std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()));
  if (!in.ok()) {
    std::fprintf(stderr, "vmc: cannot follow a tracker: %s\n", in.status().ToString().c_str());
    return;
  }
  const int hold_frames = std::max(1, static_cast<int>(hold * h.fps() + 0.5));
  std::vector<int> channels;
  if (const std::string globs = absl::GetFlag(FLAGS_follow_channels); !globs.empty()) {
    absl::StatusOr<std::vector<int>> m =
        MatchChannels("follow_channels", globs,
                      std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()),
                      h.model_name());
    if (!m.ok()) {
      std::fprintf(stderr, "vmc: %s\n", m.status().ToString().c_str());
      return;
    }
    channels = *std::move(m);
  }
  std::string datagram;
  int64_t bad = 0, followed = 0;
  absl::Time last = absl::InfinitePast();
  absl::Time pushed_at = absl::InfinitePast();
  int pushed_token = -1;
  int64_t pushes = 0;
  bool following = false;
  while (!stop->load()) {
    if (!rx->Receive(100, &datagram)) {
      if (following && absl::Now() - last > absl::Seconds(hold)) {
        following = false;
        std::fprintf(stderr, "vmc: tracker quiet; idling (%lld frames followed, %lld pushes)\n",
                     static_cast<long long>(followed), static_cast<long long>(pushes));
        pushed_token = -1;  // the next tracker frame pushes at once
      }
      continue;
    }
    absl::StatusOr<std::vector<OscReceived>> msgs = DecodeOscPacket(datagram);
    if (!msgs.ok()) {
      if (bad++ < 5)
        std::fprintf(stderr, "vmc: ignored a datagram: %s\n", msgs.status().ToString().c_str());
      continue;
    }
    bool complete = false;
    for (const OscReceived& m : *msgs) complete = in->Add(m) || complete;
    if (!complete) continue;
    if (!channels.empty()) {
      // --follow_channels: only those are the tracker's, as "now" samples;
      // the rest of the face stays generated around them.
      v1::PushChannelsRequest req;
      req.set_session_id(session);
      req.set_hold_seconds(hold);
      for (int c : channels) {
        req.add_channels(h.feature_names(c));
        req.add_values(in->frame()[static_cast<size_t>(c)]);
      }
      if (absl::StatusOr<int> p = client.PushChannels(req); !p.ok()) {
        std::fprintf(stderr, "vmc: driving the tracker's channels: %s\n",
                     FromServer(p.status()).ToString().c_str());
        continue;
      }
      if (!following) {
        std::fprintf(stderr, "vmc: following the tracker's %zu channels\n", channels.size());
        following = true;
      }
      ++followed;
      last = absl::Now();
      continue;
    }
    absl::StatusOr<std::vector<int>> tokens = client.EncodeFrames(h.model_name(), in->frame());
    if (!tokens.ok() || tokens->empty()) {
      std::fprintf(stderr, "vmc: encoding the tracker's frame: %s\n",
                   tokens.ok() ? "no token" : tokens.status().ToString().c_str());
      continue;
    }
    // A push only when the token changes, or when the held one is half
    // played out (a tracker holding still keeps it going): one RPC per
    // tracker frame (the encode), not two.
    const absl::Time now = absl::Now();
    if (tokens->front() != pushed_token || now - pushed_at > absl::Seconds(hold / 2)) {
      absl::StatusOr<int64_t> q =
          client.PushTokens(session, {{tokens->front(), hold_frames}}, true);
      if (!q.ok()) {
        std::fprintf(stderr, "vmc: pushing the tracker's token: %s\n",
                     q.status().ToString().c_str());
        continue;
      }
      pushed_token = tokens->front();
      pushed_at = now;
      ++pushes;
    }
    if (!following) {
      std::fprintf(stderr, "vmc: following the tracker (token %d)\n", tokens->front());
      following = true;
    }
    if (++followed % 100 == 0) {
      std::fprintf(stderr, "vmc: %lld tracker frames followed (token %d)\n",
                   static_cast<long long>(followed), tokens->front());
    }
    last = absl::Now();
  }
}

// `undriven vmc`: a VMC Performer; one OSC bundle per frame (or single
// messages with --no_bundle).
absl::Status Vmc(MotionClient& client, const StreamOptions& o, double seconds) {
  const std::string names = absl::GetFlag(FLAGS_blend_names);
  if (absl::Status s = CheckChoice("blend_names", names, {"arkit", "vrm0"}); !s.ok()) return s;
  const bool bundle = !absl::GetFlag(FLAGS_no_bundle);
  std::optional<VmcFaceMapper> mapper;
  std::optional<VmcBodyMapper> body;
  auto check = [&](const v1::StreamHeader& h) -> absl::Status {
    if (h.kind() == "body") {
      // Bodies: humanoid bones through the rig's mapping file.
      const std::string path = absl::GetFlag(FLAGS_vmc_map);
      absl::StatusOr<std::string> text = ReadFile(path);
      if (!text.ok()) return text.status();
      absl::StatusOr<VmcBodyMapping> map = VmcBodyMapping::Parse(*text, path);
      if (!map.ok()) return map.status();
      absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(h.model_name());
      if (!info.ok()) return FromServer(info.status());
      absl::StatusOr<BodyRig> rig = BodyRigFromSpec(SpecFromInfo(*info, h.fps()));
      if (!rig.ok()) return rig.status();
      absl::StatusOr<VmcBodyMapper> m = VmcBodyMapper::Create(*rig, *map, h.fps());
      if (!m.ok())
        return absl::InvalidArgumentError(absl::StrCat(path, ": ", m.status().message()));
      body = *std::move(m);
      return absl::OkStatus();
    }
    absl::StatusOr<VmcFaceMapper> m = VmcFaceMapper::Create(
        std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()),
        names == "vrm0" ? VmcBlendNames::kVrm0 : VmcBlendNames::kArkit);
    if (!m.ok()) return m.status();
    mapper = *std::move(m);
    return absl::OkStatus();
  };
  auto make = [&](const float* v, uint64_t, double t, std::vector<std::string>* out) {
    std::vector<std::string> messages;
    for (const OscMessage& m : body ? body->Frame(v, t) : mapper->Frame(v, t))
      messages.push_back(m.Encode());
    if (bundle) {
      out->push_back(EncodeOscBundle(messages, kOscImmediately));
    } else {
      *out = std::move(messages);
    }
    return absl::OkStatus();
  };
  const std::string listen = absl::GetFlag(FLAGS_listen);
  if (listen.empty()) {
    return StreamToUdp(client, o, seconds, "vmc", ToOr("127.0.0.1:39539"), check, make);
  }
  // Assistant: a tracker's VMC frames on --listen become the session's
  // tokens; when it goes quiet the session idles in --mode on its own.
  const std::string at = listen.find(':') == std::string::npos ? "127.0.0.1:" + listen : listen;
  absl::StatusOr<UdpReceiver> rx = UdpReceiver::Open(at);
  if (!rx.ok())
    return absl::InvalidArgumentError(absl::StrCat("--listen: ", rx.status().message()));
  std::atomic<bool> stop{false};
  std::thread follower;
  auto started = [&](const std::string& session, const v1::StreamHeader& h) {
    follower = std::thread([&, session, h] {
      FollowTracker(client, h, session, &*rx, absl::GetFlag(FLAGS_hold_seconds), &stop);
    });
  };
  std::fprintf(stderr, "vmc: listening for a tracker's VMC on %s (port %d)\n", at.c_str(),
               rx->port());
  absl::Status st =
      StreamToUdp(client, o, seconds, "vmc", ToOr("127.0.0.1:39539"), check, make, started);
  stop = true;
  if (follower.joinable()) follower.join();
  return st;
}

// `undriven tokens`: the token catalogue, one line per token.
absl::Status Tokens(MotionClient& client, const std::string& model) {
  absl::StatusOr<v1::TokenCatalogue> c = client.GetTokenCatalogue(model);
  if (!c.ok()) return FromServer(c.status());
  std::printf("model %s version %lld: %d tokens\n", c->model().c_str(),
              static_cast<long long>(c->version()), c->tokens_size());
  for (const v1::TokenEntry& t : c->tokens())
    std::printf("token %3d  %s\n", t.token(), t.summary().c_str());
  return absl::OkStatus();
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

// `undriven encode --file=F`: the tokens of a Live Link Face CSV (faces) or
// a BVH on the model's rig (bodies), as segments ready for `push`.
absl::Status Encode(MotionClient& client, const std::string& model, const std::string& file) {
  if (file.empty()) return absl::InvalidArgumentError("encode needs --file (a .csv or .bvh take)");
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(model);
  if (!info.ok()) return FromServer(info.status());
  absl::StatusOr<MotionClip> clip = ReadTake(*info, file);
  if (!clip.ok()) return clip.status();
  const FeatureSpec spec = SpecFromInfo(*info, info->fps());
  const Eigen::MatrixXf& x = clip->frames;
  std::vector<float> values(x.data(), x.data() + x.size());
  absl::StatusOr<std::vector<int>> tokens = client.EncodeFrames(model, values);
  if (!tokens.ok()) return FromServer(tokens.status());
  // Runs of equal tokens as token:frames segments.
  std::string segs;
  for (size_t i = 0; i < tokens->size();) {
    size_t j = i;
    while (j < tokens->size() && (*tokens)[j] == (*tokens)[i]) ++j;
    absl::StrAppend(&segs, segs.empty() ? "" : ",", (*tokens)[i], ":", j - i);
    i = j;
  }
  std::fprintf(stderr, "%s: %zu frames at %.0f fps\n", file.c_str(), tokens->size(), spec.fps);
  std::printf("%s\n", segs.c_str());
  return absl::OkStatus();
}

absl::Status Info(MotionClient& client, const std::string& model) {
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(model);
  if (!info.ok()) return FromServer(info.status());
  std::printf(
      "model %s version %lld: %s, %d features at %.0f fps, %d tokens, window %d, token prior: %s\n",
      info->name().c_str(), static_cast<long long>(info->version()), info->kind().c_str(),
      info->dim(), info->fps(), info->codebook_size(), info->window(),
      info->has_token_prior() ? "yes" : "no");
  std::printf(
      "default tokens: %s (%s); autoregressive top-k %d, temperature %g, token lengths: %s; "
      "sources: %s\n",
      info->default_token_source().c_str(),
      info->default_token_source_measured() ? "the best on held-out takes, measured by "
                                              "undriven-train mode"
                                            : "built in: this version records no choice",
      info->default_top_k(), info->default_temperature(),
      info->default_ar_segments() == "clip" ? "the policy's clip" : "the data's",
      absl::StrJoin(info->token_sources(), ", ").c_str());
  if (info->actions_size() + info->styles_size() > 0) {
    std::printf("labels: %d actions, %d %s (undriven labels lists them)\n", info->actions_size(),
                info->styles_size(), info->kind() == "face" ? "emotions" : "styles");
  }
  std::printf("step: %s, %s, %lld multiply-adds per frame\n",
              info->window_rank() == 0 && info->hidden_rank() == 0
                  ? "exact"
                  : absl::StrCat("low rank (window rank ", info->window_rank(), ", hidden rank ",
                                 info->hidden_rank(), ")")
                        .c_str(),
              info->step_precision().empty() ? "fp32" : info->step_precision().c_str(),
              static_cast<long long>(info->step_macs_per_frame()));
  return absl::OkStatus();
}

// `undriven labels`: what a client may ask for by name.
absl::Status Labels(MotionClient& client, const std::string& model) {
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(model);
  if (!info.ok()) return FromServer(info.status());
  if (info->actions_size() + info->styles_size() == 0) {
    std::printf("model %s version %lld has no labels (undriven-train labels adds them)\n",
                info->name().c_str(), static_cast<long long>(info->version()));
    return absl::OkStatus();
  }
  auto print = [](const char* what, const google::protobuf::RepeatedPtrField<v1::Label>& ls) {
    std::printf("%s (%d):\n", what, ls.size());
    for (const v1::Label& l : ls)
      std::printf("  %-24s %5.1f %% of the training frames\n", l.name().c_str(), 100 * l.share());
  };
  std::printf("model %s version %lld\n", info->name().c_str(),
              static_cast<long long>(info->version()));
  if (info->actions_size() > 0) print("actions (--action)", info->actions());
  if (info->styles_size() > 0)
    print(info->kind() == "face" ? "emotions (--style)" : "styles (--style)", info->styles());
  return absl::OkStatus();
}

absl::Status Push(MotionClient& client, const PushOptions& o) {
  if (!o.action.empty() || !o.style.empty()) {
    absl::StatusOr<int64_t> n = client.PushAction(o.session, o.action, o.style, o.seconds);
    if (!n.ok()) return FromServer(n.status());
    std::printf("playing %s%s%s for %lld frames%s, then the session's idle\n",
                o.action.empty() ? "" : o.action.c_str(),
                o.action.empty() || o.style.empty() ? "" : ", ", o.style.c_str(),
                static_cast<long long>(*n), o.seconds > 0 ? "" : " (one take)");
    return absl::OkStatus();
  }
  absl::StatusOr<int64_t> q = client.PushTokens(o.session, o.segments, o.replace);
  if (!q.ok()) return FromServer(q.status());
  std::printf("queued frames: %lld\n", static_cast<long long>(*q));
  return absl::OkStatus();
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

absl::Status Reload(MotionClient& client, const std::string& model) {
  std::string why;
  const std::string admin = AdminAddress(&why);
  std::fprintf(stderr, "reload: asking %s (%s)\n", admin.c_str(), why.c_str());
  absl::StatusOr<v1::ReloadResponse> r = client.Reload(model, absl::GetFlag(FLAGS_force));
  if (!r.ok() && r.status().code() == absl::StatusCode::kUnavailable) {
    return absl::UnavailableError(
        absl::StrCat("no admin service at ", admin, " (", r.status().message(),
                     "); the server's log names its admin address ('admin on ...'): pass it as "
                     "--admin_server=HOST:PORT"));
  }
  if (!r.ok()) return FromServer(r.status());
  for (const auto& x : r->results()) {
    std::printf("%s: version %lld (%s)\n", x.model().c_str(), static_cast<long long>(x.version()),
                x.outcome().c_str());
  }
  return absl::OkStatus();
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

// `undriven web`: serves the page and bridges its WebSockets to sessions
// until SIGINT / SIGTERM (or --seconds, when given).
absl::Status Web(MotionClient& client, double seconds) {
  // Block the stop signals before civetweb starts its threads, so that only
  // sigtimedwait below sees them.
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGINT);
  sigaddset(&stop, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop, nullptr);
  WebBridgeOptions o;
  o.host = absl::GetFlag(FLAGS_web_host);
  o.port = absl::GetFlag(FLAGS_port);
  o.document_root = absl::GetFlag(FLAGS_web_root);
  o.allowed_origins = absl::GetFlag(FLAGS_allow_origin);
  absl::StatusOr<std::unique_ptr<WebBridge>> bridge = WebBridge::Start(&client, o);
  if (!bridge.ok()) return bridge.status();
  std::fprintf(stderr, "web: http://%s:%d/?model=%s (server %s)%s\n", o.host.c_str(),
               (*bridge)->port(),
               absl::GetFlag(FLAGS_model).empty() ? "face" : absl::GetFlag(FLAGS_model).c_str(),
               absl::GetFlag(FLAGS_server).c_str(), seconds > 0 ? "" : "; Ctrl-C to stop");
  const absl::Time end = absl::Now() + absl::Seconds(seconds > 0 ? seconds : 1e9);
  for (;;) {
    const absl::Duration left = end - absl::Now();
    if (left <= absl::ZeroDuration()) break;
    const absl::Duration wait = std::min(left, absl::Seconds(10));
    timespec ts = absl::ToTimespec(wait);
    const int sig = sigtimedwait(&stop, nullptr, &ts);
    if (sig == SIGINT || sig == SIGTERM) break;
    std::fprintf(stderr, "web: %d pages open, %lld frames sent\n", (*bridge)->pages(),
                 static_cast<long long>((*bridge)->frames_sent()));
  }
  std::fprintf(stderr, "web: stopping; %lld frames sent\n",
               static_cast<long long>((*bridge)->frames_sent()));
  return absl::OkStatus();
}

// "3,17,200-299" into ascending character indices inside a crowd of `count`.
absl::StatusOr<std::vector<uint32_t>> ParseCharacterSet(const std::string& text, int count) {
  std::vector<uint32_t> set;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    part = absl::StripAsciiWhitespace(part);
    const std::vector<absl::string_view> ends = absl::StrSplit(part, absl::MaxSplits('-', 1));
    uint32_t lo = 0, hi = 0;
    if (!absl::SimpleAtoi(ends[0], &lo) || !absl::SimpleAtoi(ends.back(), &hi) || hi < lo) {
      return absl::InvalidArgumentError(
          absl::StrCat("--watch: '", part, "' is not an index or a range lo-hi"));
    }
    if (hi >= static_cast<uint32_t>(count)) {
      return absl::InvalidArgumentError(absl::StrCat("--watch: ", hi, " is past the crowd's ",
                                                     count, " characters (0..", count - 1, ")"));
    }
    for (uint32_t c = lo; c <= hi; ++c) set.push_back(c);
  }
  if (set.empty()) return absl::InvalidArgumentError("--watch names no character");
  std::sort(set.begin(), set.end());
  set.erase(std::unique(set.begin(), set.end()), set.end());
  return set;
}

// `undriven crowd`: a crowd over one stream. Checks what it receives as an
// avatar client must rely on it: ticks without gaps, every character once
// per tick, in order.
absl::Status CrowdCommand(MotionClient& client,
                          const std::map<std::string, std::string>& specified) {
  const int count = absl::GetFlag(FLAGS_count);
  if (count < 1) return absl::InvalidArgumentError("--count must be >= 1");
  const int first_char = absl::GetFlag(FLAGS_first_character);
  const int watched = absl::GetFlag(FLAGS_characters);
  if (first_char < 0 || first_char >= count)
    return absl::InvalidArgumentError(
        absl::StrCat("--first_character must be 0..", count - 1, " (--count=", count, ")"));
  if (watched < 0 || first_char + watched > count)
    return absl::InvalidArgumentError(absl::StrCat(
        "--first_character + --characters must be <= --count=", count, " (--characters=0: all)"));
  const uint32_t end_char = static_cast<uint32_t>(watched == 0 ? count : first_char + watched);
  // The characters each tick must carry, in order.
  std::vector<uint32_t> expect;
  const std::string watch = absl::GetFlag(FLAGS_watch);
  if (!watch.empty()) {
    if (specified.count("first_character") || specified.count("characters"))
      return absl::InvalidArgumentError(
          "--watch and --first_character / --characters are exclusive");
    absl::StatusOr<std::vector<uint32_t>> set = ParseCharacterSet(watch, count);
    if (!set.ok()) return set.status();
    expect = *std::move(set);
  } else {
    for (uint32_t c = static_cast<uint32_t>(first_char); c < end_char; ++c) expect.push_back(c);
  }
  std::string format = absl::GetFlag(FLAGS_format);
  if (!specified.count("format")) format = "summary";
  if (absl::Status s = CheckChoice("format", format, {"summary", "csv"}); !s.ok()) return s;
  const std::string out_path = absl::GetFlag(FLAGS_out);
  if (format == "csv" && out_path.empty())
    return absl::InvalidArgumentError("--format=csv writes a file: --out is required");
  const std::string mode = absl::GetFlag(FLAGS_mode);
  if (absl::Status s = CheckChoice("mode", mode, {"default", "random", "ar", "clips", "tokens"});
      !s.ok())
    return s;
  const double seconds = absl::GetFlag(FLAGS_seconds);
  if (!(seconds > 0)) return absl::InvalidArgumentError("--seconds must be > 0");
  const double fps = absl::GetFlag(FLAGS_fps);
  if (!(fps >= 0)) return absl::InvalidArgumentError("--fps must be >= 0");
  v1::CreateCrowdRequest req;
  v1::CreateSessionRequest* d = req.mutable_defaults();
  d->set_model(absl::GetFlag(FLAGS_model));
  d->set_mode(mode == "ar"       ? v1::MODE_AUTO_AUTOREGRESSIVE
              : mode == "tokens" ? v1::MODE_TOKENS
              : mode == "random" ? v1::MODE_AUTO_RANDOM
              : mode == "clips"  ? v1::MODE_AUTO_CLIPS
                                 : v1::MODE_UNSPECIFIED);
  d->set_action(absl::GetFlag(FLAGS_action));
  d->set_style(absl::GetFlag(FLAGS_style));
  d->set_fps(fps);
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  d->set_seed(seed);
  d->set_top_k(absl::GetFlag(FLAGS_top_k));
  d->set_temperature(absl::GetFlag(FLAGS_temperature));
  req.set_count(static_cast<uint32_t>(count));
  req.set_encoding(absl::GetFlag(FLAGS_quantize) ? v1::CROWD_ENCODING_UINT16
                                                 : v1::CROWD_ENCODING_FLOAT);
  absl::StatusOr<v1::CreateCrowdResponse> crowd = client.CreateCrowd(req);
  if (!crowd.ok()) return FromServer(crowd.status());
  const v1::CrowdHeader& h = crowd->header();
  const int dim = h.stream().dim();
  const int64_t want_ticks = std::max<int64_t>(1, static_cast<int64_t>(seconds * h.stream().fps()));
  std::FILE* out = nullptr;
  if (format == "csv") {
    out = std::fopen(out_path.c_str(), "w");
    if (!out) return absl::NotFoundError(absl::StrCat("cannot write ", out_path));
    std::fprintf(out, "tick,character,sequence,time_code,token,model_version");
    for (const std::string& n : h.stream().feature_names()) std::fprintf(out, ",%s", n.c_str());
    std::fprintf(out, "\n");
  }
  std::fprintf(stderr, "crowd %s: %d characters of %s v%lld (%s), %d values each, %.0f fps, %s\n",
               h.crowd_id().c_str(), count, h.stream().model_name().c_str(),
               static_cast<long long>(h.stream().model_version()), h.stream().kind().c_str(), dim,
               h.stream().fps(), SeedNote(h.stream().seed(), seed != 0).c_str());
  int64_t ticks = 0, frames = 0, bytes = 0, messages = 0;
  uint64_t next_tick = 0;
  size_t pos = 0;  // of the tick's next character in `expect`
  absl::Status bad;
  std::vector<float> values;
  const auto t0 = std::chrono::steady_clock::now();
  auto last_print = t0;
  absl::Status st = client.SubscribeCrowd(
      h.crowd_id(), nullptr,
      [&](const v1::CrowdFrames& f) {
        if (Interrupted()) return false;
        if (absl::Status s = DecodeCrowdFrames(h, f, &values); !s.ok()) {
          bad = s;
          return false;
        }
        const bool named = f.character_indices_size() > 0;
        auto character = [&](uint32_t i) {
          return named ? f.character_indices(static_cast<int>(i)) : f.first_character() + i;
        };
        for (uint32_t i = 0; i < f.characters(); ++i) {
          if (f.tick() != next_tick || pos + i >= expect.size() ||
              character(i) != expect[pos + i]) {
            bad = absl::DataLossError(absl::StrCat(
                "expected tick ", next_tick, " with character ",
                pos + i < expect.size() ? absl::StrCat(expect[pos + i]) : "none (tick complete)",
                ", got tick ", f.tick(), " with character ", character(i)));
            return false;
          }
        }
        ++messages;
        bytes += static_cast<int64_t>(f.ByteSizeLong());
        frames += f.characters();
        if (out) {
          for (uint32_t i = 0; i < f.characters(); ++i) {
            const uint32_t c = character(i);
            const uint64_t seq = h.first_sequences(static_cast<int>(c)) + f.tick();
            std::fprintf(out, "%llu,%u,%llu,%.6f,%d,%lld",
                         static_cast<unsigned long long>(f.tick()), c,
                         static_cast<unsigned long long>(seq), seq / h.stream().fps(),
                         f.tokens(static_cast<int>(i)),
                         static_cast<long long>(f.model_versions(static_cast<int>(i))));
            for (int k = 0; k < dim; ++k)
              std::fprintf(out, ",%.6g", values[static_cast<size_t>(i) * dim + k]);
            std::fprintf(out, "\n");
          }
        }
        pos += f.characters();
        if (pos < expect.size()) return true;
        pos = 0;
        ++next_tick;
        ++ticks;
        const auto now = std::chrono::steady_clock::now();
        if (format == "summary" && now - last_print >= std::chrono::seconds(1)) {
          last_print = now;
          const double el = std::chrono::duration<double>(now - t0).count();
          std::printf("t=%.1fs ticks=%lld character_frames=%lld messages=%lld MB/s=%.2f\n", el,
                      static_cast<long long>(ticks), static_cast<long long>(frames),
                      static_cast<long long>(messages), bytes / el / 1e6);
          std::fflush(stdout);
        }
        return ticks < want_ticks;
      },
      watch.empty() ? static_cast<uint32_t>(first_char) : 0,
      watch.empty() ? static_cast<uint32_t>(watched) : 0,
      watch.empty() ? std::vector<uint32_t>{} : expect);
  if (out) std::fclose(out);
  absl::StatusOr<uint64_t> closed = client.CloseCrowd(h.crowd_id());
  if (!bad.ok()) return bad;
  const bool interrupted = Interrupted();
  if (!interrupted && !st.ok() && st.code() != absl::StatusCode::kCancelled) return FromServer(st);
  if (interrupted) SayInterrupted("crowd", ticks, "ticks");
  const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "crowd=%s characters=%d streamed=%s ticks=%lld character_frames=%lld expected=%lld "
      "gaps=0 messages=%lld bytes=%lld seconds=%.2f MB/s=%.2f\n",
      h.crowd_id().c_str(), count,
      (watch.empty() ? absl::StrCat(first_char, "..", end_char - 1)
                     : absl::StrCat(expect.size(), " watched"))
          .c_str(),
      static_cast<long long>(ticks), static_cast<long long>(frames),
      static_cast<long long>((interrupted ? ticks : want_ticks) *
                             static_cast<int64_t>(expect.size())),
      static_cast<long long>(messages), static_cast<long long>(bytes), el, bytes / el / 1e6);
  if (!closed.ok()) return FromServer(closed.status());
  return absl::OkStatus();
}

// `undriven health`: grpc.health.v1 Check (service "" = the whole server),
// for container health checks: OK only when SERVING.
absl::Status Health() {
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> creds = ChannelCredentials(
      {absl::GetFlag(FLAGS_tls_ca), absl::GetFlag(FLAGS_tls_cert), absl::GetFlag(FLAGS_tls_key)});
  if (!creds.ok()) return absl::InvalidArgumentError(creds.status().message());
  auto stub =
      grpc::health::v1::Health::NewStub(grpc::CreateChannel(absl::GetFlag(FLAGS_server), *creds));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(3));
  grpc::health::v1::HealthCheckRequest req;
  req.set_service(absl::GetFlag(FLAGS_model));
  grpc::health::v1::HealthCheckResponse resp;
  if (grpc::Status s = stub->Check(&ctx, req, &resp); !s.ok()) return FromServer(FromGrpc(s));
  const std::string name = grpc::health::v1::HealthCheckResponse::ServingStatus_Name(resp.status());
  std::printf("%s\n", name.c_str());
  if (resp.status() != grpc::health::v1::HealthCheckResponse::SERVING)
    return absl::UnavailableError(absl::StrCat(absl::GetFlag(FLAGS_server), " is ", name));
  return absl::OkStatus();
}

// `follow`: the channels of --file that --channels names (comma-separated
// globs: 'JawOpen,Mouth*') drive a session at the take's time codes; the rest
// of each frame is generated, streamed as `stream` does (--seconds: the
// take's length unless given).
absl::Status Follow(MotionClient& client, StreamOptions o) {
  const std::string file = absl::GetFlag(FLAGS_file);
  if (file.empty())
    return absl::InvalidArgumentError("follow needs --file (a .csv face take or .bvh body take)");
  const std::string globs = absl::GetFlag(FLAGS_channels);
  if (globs.empty()) {
    return absl::InvalidArgumentError(
        "follow needs --channels: the take's channels to drive, e.g. 'JawOpen,Mouth*'");
  }
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(o.model);
  if (!info.ok()) return FromServer(info.status());
  absl::StatusOr<MotionClip> take = ReadTake(*info, file);
  if (!take.ok()) return take.status();
  absl::StatusOr<std::vector<int>> index = MatchChannels(
      "channels", globs,
      std::vector<std::string>(info->feature_names().begin(), info->feature_names().end()),
      info->name());
  if (!index.ok()) return index.status();
  FollowPlan plan;
  for (int c : *index) plan.channels.push_back(info->feature_names(c));
  const Eigen::MatrixXf& x = take->frames;
  if (const std::string path = absl::GetFlag(FLAGS_write_take); !path.empty()) {
    const std::string format = o.format == "terminal" ? "csv" : o.format;
    if (absl::Status w = WriteOutput(format, path, SpecFromInfo(*info, info->fps()), x); !w.ok())
      return w;
  }
  plan.samples = static_cast<int>(x.cols());
  plan.fps = info->fps();
  plan.hold = absl::GetFlag(FLAGS_hold);
  plan.values.reserve(static_cast<size_t>(plan.samples) * index->size());
  for (int f = 0; f < plan.samples; ++f)
    for (int c : *index) plan.values.push_back(x(c, f));
  // What fits in CreateSession (1 MiB) goes with it: driven from frame 0.
  const int per_sample = static_cast<int>(index->size()) * 4 + 8;
  plan.initial = std::min({plan.samples, 2048, (512 << 10) / per_sample});
  if (o.specified.count("seconds") == 0) o.seconds = plan.samples / plan.fps;
  std::fprintf(stderr, "follow: %s: %d frames at %.0f fps, driving %zu channels: %s\n",
               file.c_str(), plan.samples, plan.fps, plan.channels.size(),
               absl::StrJoin(plan.channels, ",").c_str());
  return Stream(client, std::move(o), &plan, &*info);
}

// Parses the command's own flags, then runs it against the server.
absl::Status Run(const std::string& command, const std::map<std::string, std::string>& specified) {
  const std::string model = absl::GetFlag(FLAGS_model);
  const std::vector<std::string> commands = {"info",   "stream",   "follow", "push",  "drive",
                                             "labels", "livelink", "vmc",    "web",   "tokens",
                                             "encode", "crowd",    "reload", "health"};
  if (std::find(commands.begin(), commands.end(), command) == commands.end()) {
    return absl::InvalidArgumentError(
        absl::StrCat("unknown command '", command, "': must be ", JoinChoices(commands)));
  }
  absl::StatusOr<StreamOptions> stream;
  absl::StatusOr<PushOptions> push;
  const bool bridge = command == "livelink" || command == "vmc";
  const bool streams = command == "stream" || command == "follow";
  if ((streams || bridge) && !(stream = StreamOptionsFromFlags(specified)).ok())
    return stream.status();
  if (streams || command == "drive" || command == "crowd" || bridge) CatchStopSignals();
  if (command == "push" && !(push = PushOptionsFromFlags(specified)).ok()) return push.status();
  if (command == "health") return Health();
  absl::StatusOr<std::unique_ptr<MotionClient>> client = Connect();
  if (!client.ok()) return client.status();
  MotionClient& c = **client;
  if (command == "stream") return Stream(c, *stream);
  if (command == "follow") return Follow(c, *stream);
  if (command == "push") return Push(c, *push);
  if (command == "info") return Info(c, model);
  if (command == "labels") return Labels(c, model);
  if (command == "drive") return Drive(c, model, absl::GetFlag(FLAGS_seed));
  // Bridges run until interrupted unless --seconds is given.
  const double bridge_seconds = specified.count("seconds") ? absl::GetFlag(FLAGS_seconds) : 0;
  if (command == "livelink") return LiveLink(c, *stream, bridge_seconds);
  if (command == "vmc") return Vmc(c, *stream, bridge_seconds);
  if (command == "web") return Web(c, bridge_seconds);
  if (command == "tokens") return Tokens(c, model);
  if (command == "encode") return Encode(c, model, absl::GetFlag(FLAGS_file));
  if (command == "crowd") return CrowdCommand(c, specified);
  return Reload(c, model);
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl =
      undriven::ParseCommandLineOrExit(argc, argv, undriven::kUsage);
  if (cl.positional.size() != 1) {
    return undriven::ExitCode(
        "undriven",
        absl::InvalidArgumentError(
            "expected one command: info, stream, follow, push, drive, livelink, vmc, web, "
            "tokens, encode, crowd, reload or health (--help)"));
  }
  return undriven::ExitCode("undriven", undriven::Run(cl.positional[0], cl.specified));
}
