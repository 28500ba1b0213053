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
//   undriven vmc      --to=HOST:PORT [--listen=PORT [--follow_channels=GLOBS]]
//   undriven web      [--port=8080] [--web_host=127.0.0.1] [--web_root=build/web]
//   undriven tokens | encode --file=F | reload [--model=NAME] | health [--model=NAME]
//   undriven crowd    [--count=100] [--seconds=5] [--quantize] [--format=summary|csv --out=F]
//
// The commands are one table (kCommands, below): its names, help lines and
// what each needs (stream options, stop signals, a connection) are the
// usage text, the list in errors and the dispatch. The commands themselves
// are in client/cli/, one file per group (client/cli/cli.h).
#include <algorithm>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/cli/cli.h"
#include "engine/util/command_line.h"

namespace undriven {
namespace {

// What a command gets: the flags the command line gave and, for the
// commands that stream, their options (parsed before anything connects).
struct Invocation {
  const std::map<std::string, std::string>& specified;
  std::string model;
  StreamOptions stream;
  PushOptions push;
  // Bridges run until interrupted unless --seconds is given.
  double bridge_seconds() const {
    return specified.count("seconds") ? absl::GetFlag(FLAGS_seconds) : 0;
  }
};

struct Command {
  const char* name;
  const char* help;     // for --help: the lines after the name
  bool stream_options;  // parses stream's flags first (and fails there on a bad one)
  bool push_options;
  bool stops;     // Ctrl-C closes its session and writes what came (CatchStopSignals)
  bool connects;  // needs a MotionClient (health makes its own channel)
  absl::Status (*run)(MotionClient* client, const Invocation& in);
};

const Command kCommands[] = {
    {"info", "the model's features, tokens and window", false, false, false, true,
     [](MotionClient* c, const Invocation& in) { return Info(*c, in.model); }},
    {"stream", "a session's frames to the terminal or a file (--format, --out)", true, false, true,
     true, [](MotionClient* c, const Invocation& in) { return Stream(*c, in.stream); }},
    {"follow",
     "as stream, with some channels of a take driven at its time codes (--file,\n"
     "          --channels='JawOpen,Mouth*') and the rest generated around them",
     true, false, true, true,
     [](MotionClient* c, const Invocation& in) { return Follow(*c, in.stream); }},
    {"push",
     "token segments into a session (--session, --tokens or --file), or an action by\n"
     "          name (--session --action=bow [--style] [--seconds]: then the session's idle)",
     false, true, false, true,
     [](MotionClient* c, const Invocation& in) { return Push(*c, in.push); }},
    {"drive",
     "a token session fed 'token frames' lines from stdin (and 'action NAME [seconds]',\n"
     "          'style NAME [seconds]' lines)",
     false, false, true, true,
     [](MotionClient* c, const Invocation& in) {
       return Drive(*c, in.model, absl::GetFlag(FLAGS_seed));
     }},
    {"labels", "the actions and styles (faces: emotions) a model plays, with their shares", false,
     false, false, true,
     [](MotionClient* c, const Invocation& in) { return Labels(*c, in.model); }},
    {"livelink",
     "a face session to Unreal as the Live Link Face app sends it (UDP, --to,\n"
     "          --subject), in real time, until interrupted (or for --seconds)",
     true, false, true, true,
     [](MotionClient* c, const Invocation& in) {
       return LiveLink(*c, in.stream, in.bridge_seconds());
     }},
    {"vmc",
     "a face or body session as a VMC Performer (OSC over UDP to VSeeFace, VNyan,\n"
     "          Warudo...; --to, --blend_names, --no_bundle), in real time, until interrupted;\n"
     "          with --listen=PORT also a VMC Assistant: follows a tracker's blendshapes (or,\n"
     "          with --follow_channels=GLOBS, only those channels), idles when it stops",
     true, false, true, true,
     [](MotionClient* c, const Invocation& in) { return Vmc(*c, in.stream, in.bridge_seconds()); }},
    {"web",
     "a page for browsers (http://--web_host:--port/) with a character driven by a\n"
     "          body and a face session, built-in or a VRM (--avatar, --avatar_dir), over a\n"
     "          WebSocket bridge, until interrupted",
     false, false, false, true,
     [](MotionClient* c, const Invocation& in) { return Web(*c, in.bridge_seconds()); }},
    {"tokens", "what each token looks like (decoded frame summary, training frequency)", false,
     false, false, true,
     [](MotionClient* c, const Invocation& in) { return Tokens(*c, in.model); }},
    {"encode", "the tokens of a take (--file: Live Link CSV or BVH), as push segments", false,
     false, false, true,
     [](MotionClient* c, const Invocation& in) {
       return Encode(*c, in.model, absl::GetFlag(FLAGS_file));
     }},
    {"crowd",
     "a crowd of --count characters over one stream for --seconds (--format=summary\n"
     "          prints a line a second; --format=csv --out=F writes every character's frames;\n"
     "          --first_character/--characters or --watch=3,17,200-299: only those characters)",
     false, false, true, true,
     [](MotionClient* c, const Invocation& in) { return CrowdCommand(*c, in.specified); }},
    {"reload", "ask the server to look for new model versions", false, false, false, true,
     [](MotionClient* c, const Invocation& in) { return Reload(*c, in.model); }},
    {"health", "grpc.health.v1 Check (--model: one model): prints the status, exit 0 if SERVING",
     false, false, false, false, [](MotionClient*, const Invocation&) { return Health(); }},
};

std::vector<std::string> CommandNames() {
  std::vector<std::string> names;
  for (const Command& c : kCommands) names.emplace_back(c.name);
  return names;
}

std::string Usage() {
  std::string u =
      absl::StrCat("undriven: command-line client for the motion service.\nusage: undriven ",
                   absl::StrJoin(CommandNames(), "|"), "\n       [--server=host:port] [flags]\n");
  for (const Command& c : kCommands) {
    const std::string name = c.name;
    absl::StrAppend(&u, "  ", name, std::string(name.size() < 8 ? 8 - name.size() : 2, ' '), c.help,
                    "\n");
  }
  return u;
}

// Parses the command's own flags, then runs it against the server.
absl::Status Run(const std::string& command, const std::map<std::string, std::string>& specified) {
  const Command* cmd = nullptr;
  for (const Command& c : kCommands)
    if (command == c.name) cmd = &c;
  if (cmd == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("unknown command '", command, "': must be ", JoinChoices(CommandNames())));
  }
  Invocation in{specified, absl::GetFlag(FLAGS_model), {}, {}};
  if (cmd->stream_options) {
    absl::StatusOr<StreamOptions> o = StreamOptionsFromFlags(specified);
    if (!o.ok()) return o.status();
    in.stream = *std::move(o);
  }
  if (cmd->stops) CatchStopSignals();
  if (cmd->push_options) {
    absl::StatusOr<PushOptions> o = PushOptionsFromFlags(specified);
    if (!o.ok()) return o.status();
    in.push = *std::move(o);
  }
  if (!cmd->connects) return cmd->run(nullptr, in);
  absl::StatusOr<std::unique_ptr<MotionClient>> client = Connect();
  if (!client.ok()) return client.status();
  return cmd->run(client->get(), in);
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const std::string usage = undriven::Usage();
  const undriven::ParsedCommandLine cl = undriven::ParseCommandLineOrExit(argc, argv, usage);
  if (cl.positional.size() != 1) {
    return undriven::ExitCode(
        "undriven",
        absl::InvalidArgumentError(absl::StrCat(
            "expected one command: ", absl::StrJoin(undriven::CommandNames(), ", "), " (--help)")));
  }
  return undriven::ExitCode("undriven", undriven::Run(cl.positional[0], cl.specified));
}
