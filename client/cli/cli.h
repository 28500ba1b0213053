// The `undriven` CLI's pieces (client/cli_main.cc has the command table):
// the options its streaming commands share, the checks against a model,
// output, signals, and one function per command, grouped by file:
//   cli_common.cc       options, checks, output, signals, takes, channels
//   stream_commands.cc  stream, follow, drive, push
//   bridge_commands.cc  livelink, vmc, web
//   model_commands.cc   info, labels, tokens, encode, reload, health
//   crowd_command.cc    crowd
// The flags are defined once (cli_flags.cc) and declared here.
#ifndef UNDRIVEN_CLIENT_CLI_CLI_H_
#define UNDRIVEN_CLIENT_CLI_CLI_H_

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/declare.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/client.h"
#include "client/terminal_view.h"
#include "engine/data/dataset.h"
#include "proto/undriven/v1/motion.pb.h"

ABSL_DECLARE_FLAG(std::string, server);
ABSL_DECLARE_FLAG(std::string, admin_server);
ABSL_DECLARE_FLAG(std::string, api_key);
ABSL_DECLARE_FLAG(std::string, tls_ca);
ABSL_DECLARE_FLAG(std::string, tls_cert);
ABSL_DECLARE_FLAG(std::string, tls_key);
ABSL_DECLARE_FLAG(std::string, model);
ABSL_DECLARE_FLAG(std::string, mode);
ABSL_DECLARE_FLAG(double, seconds);
ABSL_DECLARE_FLAG(std::string, action);
ABSL_DECLARE_FLAG(std::string, style);
ABSL_DECLARE_FLAG(double, fps);
ABSL_DECLARE_FLAG(uint64_t, seed);
ABSL_DECLARE_FLAG(bool, unpaced);
ABSL_DECLARE_FLAG(std::string, draw);
ABSL_DECLARE_FLAG(bool, uniform);
ABSL_DECLARE_FLAG(int, top_k);
ABSL_DECLARE_FLAG(double, temperature);
ABSL_DECLARE_FLAG(int, frames_per_message);
ABSL_DECLARE_FLAG(std::string, tokens);
ABSL_DECLARE_FLAG(std::string, format);
ABSL_DECLARE_FLAG(std::string, out);
ABSL_DECLARE_FLAG(std::string, session);
ABSL_DECLARE_FLAG(std::string, file);
ABSL_DECLARE_FLAG(bool, replace);
ABSL_DECLARE_FLAG(std::string, channels);
ABSL_DECLARE_FLAG(std::string, write_take);
ABSL_DECLARE_FLAG(double, hold);
ABSL_DECLARE_FLAG(std::string, to);
ABSL_DECLARE_FLAG(std::string, blend_names);
ABSL_DECLARE_FLAG(bool, no_bundle);
ABSL_DECLARE_FLAG(bool, no_resume);
ABSL_DECLARE_FLAG(std::string, vmc_map);
ABSL_DECLARE_FLAG(std::string, avatar);
ABSL_DECLARE_FLAG(std::string, avatar_dir);
ABSL_DECLARE_FLAG(std::string, listen);
ABSL_DECLARE_FLAG(double, hold_seconds);
ABSL_DECLARE_FLAG(std::string, follow_channels);
ABSL_DECLARE_FLAG(std::string, subject);
ABSL_DECLARE_FLAG(std::string, device_id);
ABSL_DECLARE_FLAG(int, port);
ABSL_DECLARE_FLAG(std::vector<std::string>, allow_origin);
ABSL_DECLARE_FLAG(std::string, web_host);
ABSL_DECLARE_FLAG(std::string, web_root);
ABSL_DECLARE_FLAG(int, count);
ABSL_DECLARE_FLAG(int, first_character);
ABSL_DECLARE_FLAG(int, characters);
ABSL_DECLARE_FLAG(std::string, watch);
ABSL_DECLARE_FLAG(bool, quantize);
ABSL_DECLARE_FLAG(bool, force);

namespace undriven {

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

struct PushOptions {
  std::string session;
  std::vector<std::pair<int, int>> segments;
  bool replace = false;
  std::string action, style;  // a named push instead of segments
  double seconds = 0;         // 0: once
};

// The take `follow` drives a session with (stream_commands.cc).
struct FollowPlan;

// Errors from the server read "CODE: message".
absl::Status FromServer(const absl::Status& s);
// Ctrl-C / SIGTERM: the first one asks the command to stop (it closes its
// session, writes what it received and exits 0); a second one exits at once.
void CatchStopSignals();
bool Interrupted();
void SayInterrupted(const char* command, int64_t frames, const char* what);
// What a session was made with, for people: "seed 8412...; --seed=8412...
// repeats this motion".
std::string SeedNote(uint64_t seed, bool asked);
void AddSegments(const std::vector<std::pair<int, int>>& segments,
                 google::protobuf::RepeatedPtrField<v1::TokenSegment>* out);
absl::StatusOr<StreamOptions> StreamOptionsFromFlags(
    const std::map<std::string, std::string>& specified);
std::string LabelList(const google::protobuf::RepeatedPtrField<v1::Label>& labels);
absl::Status CheckLabels(const v1::ModelInfo& info, const std::string& action,
                         const std::string& style);
// The stream options against what the model is (before a session exists).
absl::Status CheckAgainstModel(const v1::ModelInfo& info, StreamOptions* o);
absl::StatusOr<PushOptions> PushOptionsFromFlags(
    const std::map<std::string, std::string>& specified);
FeatureSpec SpecFromInfo(const v1::ModelInfo& info, double fps);
// Writes frames as --format (csv, livelink, bvh) to `path`.
absl::Status WriteOutput(const std::string& format, const std::string& path,
                         const FeatureSpec& spec, const Eigen::MatrixXf& frames);
// Prints the first `max` frames of `ch` (all of them for max < 0), a line each.
void PrintChunk(const v1::FrameChunk& ch, const std::vector<std::string>& names, int dim,
                MovingChannels* channels, int64_t max = -1);
std::string LabelNote(const std::string& action, const std::string& style);
const char* TokensName(const v1::StreamHeader& h);
void SetTokenSource(const StreamOptions& o, v1::CreateSessionRequest* req);
// A take (a face's Live Link CSV, a body's BVH) in the model's features at its fps.
absl::StatusOr<MotionClip> ReadTake(const v1::ModelInfo& info, const std::string& file);
// The channels of `names` that comma-separated `globs` match ('JawOpen,Mouth*'),
// in the model's order, each once; a glob matching none is InvalidArgument.
absl::StatusOr<std::vector<int>> MatchChannels(const std::string& flag, const std::string& globs,
                                               const std::vector<std::string>& names,
                                               const std::string& model);
std::string AdminAddress(std::string* why);
absl::StatusOr<std::unique_ptr<MotionClient>> Connect();

// The commands.
absl::Status Stream(MotionClient& client, StreamOptions o, const FollowPlan* follow = nullptr,
                    const v1::ModelInfo* known = nullptr);
absl::Status Follow(MotionClient& client, StreamOptions o);
absl::Status Drive(MotionClient& client, const std::string& model, uint64_t seed);
absl::Status Push(MotionClient& client, const PushOptions& o);
absl::Status LiveLink(MotionClient& client, const StreamOptions& o, double seconds);
absl::Status Vmc(MotionClient& client, const StreamOptions& o, double seconds);
absl::Status Web(MotionClient& client, double seconds);
absl::Status Info(MotionClient& client, const std::string& model);
absl::Status Labels(MotionClient& client, const std::string& model);
absl::Status Tokens(MotionClient& client, const std::string& model);
absl::Status Encode(MotionClient& client, const std::string& model, const std::string& file);
absl::Status Reload(MotionClient& client, const std::string& model);
absl::Status Health();
absl::Status CrowdCommand(MotionClient& client,
                          const std::map<std::string, std::string>& specified);

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_CLI_CLI_H_
