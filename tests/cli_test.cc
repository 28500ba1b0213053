// The `undriven` CLI as a new user meets it, against a server on the shipped
// face model: seeds, the terminal view, exact counts, tokens from the first
// frame, Ctrl-C, flags checked before any frame, a second server beside the
// first, health per model.
#include <cmath>
#include <cstdlib>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "command_util.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

using testing_util::Count;
using testing_util::RunCommand;

std::string Server(const std::string& flags = "") {
  return testing_util::StartShippedFaceServer(UNDRIVEN_SERVER_BIN, UNDRIVEN_MODELS_DIR, flags);
}
const std::string kCli = std::string(UNDRIVEN_CLI_BIN) + " --server=127.0.0.1:$port ";

// The terminal's frame lines ("#N t=... token T vV | a=.. b=.. c=..").
struct FrameLine {
  int token = -1;
  std::vector<std::string> names;
};
std::vector<FrameLine> FrameLines(const std::string& output) {
  std::vector<FrameLine> lines;
  std::istringstream in(output);
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] != '#') continue;
    FrameLine f;
    const size_t tok = line.find(" token ");
    const size_t bar = line.find('|');
    if (tok == std::string::npos || bar == std::string::npos) continue;
    (void)absl::SimpleAtoi(absl::StripAsciiWhitespace(line.substr(tok + 7, 4)), &f.token);
    for (absl::string_view part :
         absl::StrSplit(line.substr(bar + 1), ' ', absl::SkipWhitespace())) {
      f.names.emplace_back(part.substr(0, part.find('=')));
    }
    lines.push_back(f);
  }
  return lines;
}

// The frame lines before and after the "===" a script echoes between two commands.
std::pair<std::vector<FrameLine>, std::vector<FrameLine>> FrameLinesAroundMark(
    const std::string& output) {
  const size_t split = output.find("===");
  EXPECT_NE(split, std::string::npos) << output;
  if (split == std::string::npos) return {};
  return {FrameLines(output.substr(0, split)), FrameLines(output.substr(split))};
}

// Every line of `lines` in [from, to) has `token`.
bool AllToken(const std::vector<FrameLine>& lines, size_t from, size_t to, int token) {
  for (size_t i = from; i < to && i < lines.size(); ++i) {
    if (lines[i].token != token) return false;
  }
  return to <= lines.size();
}

// Seed 0 (no --seed) is a new seed each time, printed so that it repeats.
TEST(Cli, UnseededSessionsDifferAndThePrintedSeedRepeatsOne) {
  const std::string stream = kCli + "stream --unpaced --seconds=1 --format=csv --out=";
  const std::string crowd = kCli + "crowd --count=3 --seconds=0.3 --format=csv --out=";
  const std::string script =
      Server() + stream + "$log.a.csv 2> $log.a.err; " + stream + "$log.b.csv; " +
      "cat $log.a.err; seed=$(sed -n \"s/.*--seed=\\([0-9]*\\) repeats.*/\\1/p\" $log.a.err); " +
      "echo seed=$seed; " + stream + "$log.c.csv --seed=$seed; " +
      "cmp -s $log.a.csv $log.b.csv; echo ab=$?; cmp -s $log.a.csv $log.c.csv; echo ac=$?; " +
      crowd + "$log.x.csv; " + crowd + "$log.y.csv; " +
      "cut -d, -f7- $log.x.csv > $log.xv; cut -d, -f7- $log.y.csv > $log.yv; "
      "cmp -s $log.xv $log.yv; echo crowds=$?; kill -TERM $pid; wait $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("(picked by the server; --seed="), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("seed=\n"), std::string::npos) << r.output;  // a seed was printed
  EXPECT_NE(r.output.find("ab=1"), std::string::npos) << r.output;     // two runs differ
  EXPECT_NE(r.output.find("ac=0"), std::string::npos) << r.output;     // its seed repeats it
  EXPECT_NE(r.output.find("crowds=1"), std::string::npos) << r.output;
}

// Each line names three different channels; --seconds frames exactly.
TEST(Cli, TerminalShowsExactCountsAndThreeDifferentChannels) {
  const std::string script = Server() + kCli + "stream --unpaced --seconds=4; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  const std::vector<FrameLine> lines = FrameLines(r.output);
  EXPECT_EQ(lines.size(), 120u) << r.output;
  EXPECT_NE(r.output.find("; 120 frames"), std::string::npos) << r.output;
  for (const FrameLine& l : lines) {
    ASSERT_EQ(l.names.size(), 3u) << r.output;
    EXPECT_EQ(std::set<std::string>(l.names.begin(), l.names.end()).size(), 3u)
        << l.names[0] << " " << l.names[1] << " " << l.names[2];
  }
}

// --tokens play from the first frame, paced or not.
TEST(Cli, GivenTokensPlayFromTheFirstFrame) {
  const std::string script = Server() + kCli +
                             "stream --tokens=3:40,17:60 --unpaced --seconds=4; echo ===; " + kCli +
                             "stream --tokens=5:15 --seconds=0.5; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  const auto [unpaced, paced] = FrameLinesAroundMark(r.output);
  ASSERT_EQ(unpaced.size(), 120u) << r.output;
  EXPECT_TRUE(AllToken(unpaced, 0, 40, 3)) << r.output;
  EXPECT_TRUE(AllToken(unpaced, 40, 100, 17)) << r.output;
  ASSERT_EQ(paced.size(), 15u) << r.output;
  EXPECT_TRUE(AllToken(paced, 0, 15, 5)) << r.output;
}

// `drive` from a pipe: every pushed frame, in order, nothing else; a bad
// token fails the command with the server's reason.
TEST(Cli, DrivePlaysExactlyWhatIsPushedAndFailsOnABadToken) {
  const std::string drive = kCli + "drive --model=face";
  const std::string script = Server() + "printf \"3 30\\n12 60\\n\" | " + drive +
                             "; echo drive_rc=$?; echo ===; printf \"999 30\\n\" | " + drive +
                             "; echo bad_rc=$?; printf \"3 10\\n999 5\\n\" | " + drive +
                             "; echo later_rc=$?; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  const std::vector<FrameLine> lines = FrameLinesAroundMark(r.output).first;
  ASSERT_EQ(lines.size(), 90u) << r.output;
  EXPECT_TRUE(AllToken(lines, 0, 30, 3)) << r.output;
  EXPECT_TRUE(AllToken(lines, 30, 90, 12)) << r.output;
  EXPECT_NE(r.output.find("drive_rc=0"), std::string::npos) << r.output;
  // The server's count: the 90 pushed frames, and any idle frame it sent
  // before the close reached it (the CLI prints only the pushed ones).
  int64_t sent = -1;
  const size_t at = r.output.find("session ended after ");
  ASSERT_NE(at, std::string::npos) << r.output;
  ASSERT_TRUE(
      absl::SimpleAtoi(r.output.substr(at + 20, r.output.find(' ', at + 20) - (at + 20)), &sent))
      << r.output;
  EXPECT_GE(sent, 90) << r.output;
  EXPECT_LE(sent, 93) << r.output;
  EXPECT_NE(r.output.find("token 999 is outside [0, 64)"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("bad_rc=0"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("later_rc=0"), std::string::npos) << r.output;
}

// Ctrl-C: what came is written, the session is closed (the server logs no
// idle or slow-reader close for it), the exit is 0.
TEST(Cli, InterruptWritesWhatCameAndClosesTheSession) {
  const std::string udp =
      "/usr/bin/python3 -c \"import socket,time; s=socket.socket(socket.AF_INET, "
      "socket.SOCK_DGRAM); s.bind((\\\"127.0.0.1\\\", 0)); print(s.getsockname()[1], flush=True); "
      "time.sleep(12)\" > $log.udp & for i in $(seq 50); do [ -s $log.udp ] && break; sleep 0.1; "
      "done; ";
  const std::string script =
      Server("--idle_timeout_seconds=1 --stall_timeout_seconds=1") + udp + kCli +
      "stream --seconds=60 --format=livelink --out=$log.i.csv 2> $log.s & c=$!; " + kCli +
      "livelink --to=127.0.0.1:$(cat $log.udp) 2> $log.l & l=$!; "
      // Both streaming (a slow build may take a while to start), then a second more.
      "for i in $(seq 100); do grep -q \"^session \" $log.s && grep -q \" -> \" $log.l && break; "
      "sleep 0.1; done; sleep 1; kill -INT $c $l; wait $c; "
      "echo stream_rc=$?; wait $l; echo livelink_rc=$?; cat $log.s $log.l; "
      "echo rows=$(wc -l < $log.i.csv); "
      "sleep 2.5; echo closes=$(grep -c \"closing session\" $log); kill -TERM $pid; wait $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("stream_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("livelink_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("stream: interrupted after "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("): interrupted after "), std::string::npos) << r.output;  // livelink
  EXPECT_NE(r.output.find("closes=0"), std::string::npos) << r.output;
  const size_t rows_at = r.output.find("rows=");
  ASSERT_NE(rows_at, std::string::npos) << r.output;
  int rows = 0;
  ASSERT_TRUE(absl::SimpleAtoi(
      r.output.substr(rows_at + 5, r.output.find('\n', rows_at) - rows_at - 5), &rows));
  // Every frame it said it received is in the file, after the CSV header.
  const size_t said = r.output.find("stream: interrupted after ");
  ASSERT_NE(said, std::string::npos);
  int frames = -1;
  ASSERT_TRUE(absl::SimpleAtoi(
      r.output.substr(said + 26, r.output.find(' ', said + 26) - said - 26), &frames));
  EXPECT_GT(frames, 0) << r.output;
  EXPECT_EQ(rows, frames + 1) << r.output;
}

// Flags are checked against the model before a frame is made.
TEST(Cli, FlagsThatDoNotApplyAreErrorsBeforeStreaming) {
  const std::string script = Server() + kCli +
                             "stream --format=bvh --out=$log.bvh --seconds=30; echo bvh_rc=$?; " +
                             "ls $log.bvh 2>/dev/null | wc -l; " + kCli +
                             "stream --mode=ar --draw=uniform; echo ardraw_rc=$?; " + kCli +
                             "stream --mode=random --top_k=3; echo topk_rc=$?; " + kCli +
                             "stream --unpaced --seconds=0.2 --draw=uniform; echo draw_rc=$?; " +
                             kCli + "stream --mode=random --tokens=3:20; echo tokens_rc=$?; " +
                             kCli + "stream --tokens=64:20; echo range_rc=$?; " + kCli +
                             "stream --model=fase; echo fase_rc=$?; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("--format=bvh needs a body model; model face (face) is not one"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("bvh_rc=2\n0\n"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--draw applies to random tokens; --mode=ar samples the token prior"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("ardraw_rc=2"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--top_k applies to autoregressive tokens"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("topk_rc=2"), std::string::npos) << r.output;
  // The shipped face's default is the takes' tokens: --draw means random tokens.
  EXPECT_NE(r.output.find("uniform random tokens"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("draw_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--tokens plays the given tokens: use --mode=tokens"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("token 64 is outside [0, 64)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("range_rc=2"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("model 'fase' is not served (this server serves face)"),
            std::string::npos)
      << r.output;
  // Nothing was streamed by a command that failed its checks.
  EXPECT_EQ(Count(r.output, "session "), 1u) << r.output;  // only --draw=uniform's
}

// Named control from the CLI: the shipped face's emotions listed, one
// streamed and pushed by name, unknown names refused before any session.
TEST(Cli, EmotionsAreListedPlayedAndAnUnknownOneIsRefused) {
  const std::string script =
      Server() + kCli + "labels; echo labels_rc=$?; " + kCli +
      "stream --style=sad --seconds=1; echo sad_rc=$?; echo ===; " + kCli +
      "stream --style=saad; echo bad_rc=$?; " + kCli +
      "stream --mode=random --style=sad; echo mix_rc=$?; printf \"3 10\\nstyle happy "
      "1\\nstyle bored\\n\" | " +
      kCli + "drive; echo drive_rc=$?; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("emotions (--style) (4):"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("labels_rc=0"), std::string::npos) << r.output;
  const auto [sad, rest] = FrameLinesAroundMark(r.output);
  EXPECT_EQ(sad.size(), 30u) << r.output;
  EXPECT_NE(r.output.find("the takes' tokens, style sad, "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("sad_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--style=saad: model face's emotions are angry, fearful, happy, sad"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("bad_rc=2"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--action / --style play takes of that label"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("mix_rc=2"), std::string::npos) << r.output;
  // drive: the tokens, then the emotion for a second; the unknown one is
  // reported and the session goes on.
  EXPECT_NE(r.output.find("unknown style 'bored'"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("drive_rc=0"), std::string::npos) << r.output;
  EXPECT_TRUE(AllToken(rest, 0, 10, 3)) << r.output;
  EXPECT_GE(rest.size(), 40u) << r.output;
}

// A CSV's columns by header name (the CLI's --format=csv and Live Link CSVs).
std::map<std::string, std::vector<double>> CsvColumns(const std::string& text) {
  std::map<std::string, std::vector<double>> cols;
  std::istringstream in(text);
  std::string line;
  if (!std::getline(in, line)) return cols;
  std::vector<std::string> names = absl::StrSplit(line, ',');
  while (std::getline(in, line)) {
    std::vector<std::string> v = absl::StrSplit(line, ',');
    for (size_t i = 0; i < names.size() && i < v.size(); ++i) {
      double x = 0;
      if (absl::SimpleAtod(v[i], &x)) cols[names[i]].push_back(x);
    }
  }
  return cols;
}

// `follow`: a take's mouth drives the session; the mouth of what streams is
// the take's (after a catch-up of a few frames), the eyes and brows are the
// model's own; a glob matching nothing is refused before anything streams.
TEST(Cli, FollowDrivesTheChosenChannelsAndGeneratesTheRest) {
  const std::string script =
      Server() + kCli + "stream --mode=random --seed=1 --unpaced --seconds=3 --format=livelink " +
      "--out=$log.take.csv; " + kCli + "follow --file=$log.take.csv --channels=JawOpen,Mouth* " +
      "--seed=9 --unpaced --format=csv --out=$log.follow.csv; echo follow_rc=$?; " + kCli +
      "follow --file=$log.take.csv --channels=Nope* --unpaced; echo bad_rc=$?; " +
      "echo; echo TAKE; cat $log.take.csv; echo FOLLOW; cat $log.follow.csv; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("follow_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("driving 24 channels: JawOpen,"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("'Nope*' matches none of model face's"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("bad_rc=2"), std::string::npos) << r.output;
  const size_t take_at = r.output.find("\nTAKE\n"), follow_at = r.output.find("\nFOLLOW\n");
  ASSERT_NE(take_at, std::string::npos) << r.output;
  ASSERT_NE(follow_at, std::string::npos) << r.output;
  auto take = CsvColumns(r.output.substr(take_at + 6, follow_at - take_at - 6));
  auto follow = CsvColumns(r.output.substr(follow_at + 8));
  ASSERT_EQ(take["JawOpen"].size(), 90u) << r.output;
  ASSERT_EQ(follow["JawOpen"].size(), 90u) << r.output;
  for (const char* driven : {"JawOpen", "MouthClose", "MouthSmileLeft", "MouthPucker"}) {
    int exact = 0, first = -1;
    for (size_t i = 0; i < 90; ++i) {
      if (std::abs(follow[driven][i] - take[driven][i]) <= 2e-5) {
        ++exact;
        if (first < 0) first = static_cast<int>(i);
      }
    }
    EXPECT_GE(exact, 80) << driven;
    EXPECT_LT(first, 10) << driven;
  }
  // Not driven: another seed's face.
  for (const char* own : {"EyeBlinkLeft", "BrowInnerUp", "EyeLookUpLeft"}) {
    double diff = 0;
    for (size_t i = 0; i < 90; ++i) diff = std::max(diff, std::abs(follow[own][i] - take[own][i]));
    EXPECT_GT(diff, 0.01) << own;
  }
}

// A body follows a walk's path: the take is a BVH the CLI streamed; the
// followed stream's root velocity and yaw rate are the take's (once caught
// up), its pose the model's own (another seed: the joints differ).
TEST(Cli, FollowDrivesABodysPathFromABvh) {
  const std::string script =
      Server("--models=face,body") + kCli +
      "stream --model=body --action=walk --seed=2 --unpaced --seconds=4 --format=bvh " +
      "--out=$log.walk.bvh; " + kCli + "follow --model=body --file=$log.walk.bvh " +
      "--channels=root_vel_*,root_yaw_rate --seed=7 --unpaced --format=csv --out=$log.f.csv " +
      "--write_take=$log.take.csv; echo follow_rc=$?; echo; echo TAKE; cat $log.take.csv; " +
      "echo FOLLOW; cat $log.f.csv; kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("follow_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("driving 3 channels: root_vel_x,root_vel_z,root_yaw_rate"),
            std::string::npos)
      << r.output;
  const size_t take_at = r.output.find("\nTAKE\n"), follow_at = r.output.find("\nFOLLOW\n");
  ASSERT_NE(take_at, std::string::npos) << r.output;
  ASSERT_NE(follow_at, std::string::npos) << r.output;
  auto take = CsvColumns(r.output.substr(take_at + 6, follow_at - take_at - 6));
  auto follow = CsvColumns(r.output.substr(follow_at + 8));
  const size_t n = take["root_vel_x"].size();
  ASSERT_GE(n, 100u) << r.output;
  ASSERT_EQ(follow["root_vel_x"].size(), n) << r.output;
  for (const char* driven : {"root_vel_x", "root_vel_z", "root_yaw_rate"}) {
    int exact = 0;
    for (size_t i = 20; i < n; ++i)
      exact +=
          std::abs(follow[driven][i] - take[driven][i]) <= 1e-3 * (1 + std::abs(take[driven][i]));
    EXPECT_GE(exact, static_cast<int>(n - 20) - 2) << driven;
  }
  // Not driven: the pose is generated (a joint's rotation differs somewhere).
  double diff = 0;
  for (const auto& [name, values] : take) {
    if (name.rfind("root_", 0) == 0 || follow[name].size() != values.size()) continue;
    for (size_t i = 0; i < n; ++i) diff = std::max(diff, std::abs(follow[name][i] - values[i]));
  }
  EXPECT_GT(diff, 0.05);
}

// As a user streams it: a standing wave stands (its root went ~44 cm/s
// before, shaking on the policy's leg jitter; the takes: ~3), and a run
// goes faster than a walk (root motion from the takes' tokens). Walks and
// runs over four seeds each: one 6-s draw of either can be a slow take
// (the shipped body's walks there range 66-126 cm/s, its runs 121-225).
TEST(Cli, AStandingWaveStandsAndARunOutrunsAWalk) {
  const std::string speed =
      "/usr/bin/python3 " + std::string(UNDRIVEN_MODELS_DIR) + "/../benchmarks/root_speed.py ";
  std::string script = Server("--models=face,body");
  const std::vector<std::pair<std::string, int>> streams = {{"wave-right-hand", 5},
                                                            {"walk", 1},
                                                            {"walk", 2},
                                                            {"walk", 3},
                                                            {"walk", 4},
                                                            {"run", 1},
                                                            {"run", 2},
                                                            {"run", 3},
                                                            {"run", 4}};
  for (const auto& [a, seed] : streams) {
    const std::string file = "$log." + a + "." + std::to_string(seed) + ".csv";
    script += kCli + "stream --model=body --action=" + a +
              " --unpaced --seconds=6 --seed=" + std::to_string(seed) +
              " --format=csv --out=" + file + "; " + speed + file + "; ";
  }
  script += "kill -TERM $pid";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  auto speeds = [&](const std::string& action, int seed) {
    const size_t at = r.output.find(action + "." + std::to_string(seed) + ".csv: ");
    double mean = -1, net = -1;
    if (at != std::string::npos) {
      const size_t m = r.output.find("mean speed ", at);
      const size_t n = r.output.find("net per 1-s window ", at);
      if (m != std::string::npos) mean = std::atof(r.output.c_str() + m + 11);
      if (n != std::string::npos) net = std::atof(r.output.c_str() + n + 19);
    }
    return std::make_pair(mean, net);
  };
  const auto [wave_mean, wave_net] = speeds("wave-right-hand", 5);
  ASSERT_GE(wave_mean, 0) << r.output;
  EXPECT_LT(wave_mean, 10) << r.output;
  EXPECT_LT(wave_net, 10) << r.output;
  double walk_net = 0, run_net = 0;
  for (int seed = 1; seed <= 4; ++seed) {
    const double walk = speeds("walk", seed).second, run = speeds("run", seed).second;
    ASSERT_GE(walk, 0) << r.output;
    ASSERT_GE(run, 0) << r.output;
    walk_net += walk / 4;
    run_net += run / 4;
  }
  EXPECT_GT(walk_net, 60) << r.output;
  EXPECT_GT(run_net, 1.2 * walk_net) << r.output;
  std::printf("wave %.1f (%.1f), walk (net, 4 seeds) %.1f, run %.1f cm/s\n", wave_mean, wave_net,
              walk_net, run_net);
}

// Two servers on two ports: the admin (and metrics) ports follow --port, and
// `reload` finds the admin port from --server; health answers per model.
TEST(Cli, SecondServerStartsAndReloadAndHealthFindTheirServer) {
  const std::string free_port =
      "/usr/bin/python3 -c \"import socket; s=socket.socket(); s.bind((\\\"127.0.0.1\\\", 0)); "
      "print(s.getsockname()[1])\"";
  const std::string server = std::string(UNDRIVEN_SERVER_BIN) +
                             " --model_root=" + UNDRIVEN_MODELS_DIR +
                             " --models=face --drain_seconds=0 --port=";
  const std::string script =
      "a=$(" + free_port + "); b=$(" + free_port + "); log=$(mktemp); " + server +
      "$a > $log.a 2>&1 & pa=$!; " + server + "$b > $log.b 2>&1 & pb=$!; " +
      "for i in $(seq 100); do grep -q listening $log.a && grep -q listening $log.b && break; "
      "sleep 0.1; done; cat $log.a $log.b; " +
      UNDRIVEN_CLI_BIN +
      " reload --server=127.0.0.1:$b; echo reload_rc=$?; echo admin=$((b + 2)); " +
      UNDRIVEN_CLI_BIN + " health --server=127.0.0.1:$a --model=face; echo health_rc=$?; " +
      UNDRIVEN_CLI_BIN + " health --server=127.0.0.1:$a --model=body; echo body_rc=$?; " +
      "kill -TERM $pa $pb; wait $pa $pb";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_EQ(Count(r.output, "listening on port"), 2u) << r.output;
  EXPECT_EQ(r.output.find("cannot listen"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("reload_rc=0"), std::string::npos) << r.output;
  const size_t admin = r.output.find("admin=");
  ASSERT_NE(admin, std::string::npos) << r.output;
  const std::string port = r.output.substr(admin + 6, r.output.find('\n', admin) - admin - 6);
  EXPECT_NE(r.output.find("reload: asking 127.0.0.1:" + port + " (--server's port + 2"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("face: version 1 ("), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("SERVING\nhealth_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("body_rc=1"), std::string::npos) << r.output;  // not served here
}

// A burst of idle connections past the file-descriptor limit (gRPC 1.51's
// listener stopped accepting for good after one EMFILE): afterwards the
// server takes new clients, and the cap shows in the log and the count.
TEST(ServerLimits, ABurstToTheFileLimitLeavesTheServerAccepting) {
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
  GTEST_SKIP() << "the accept guard is not interposed under a sanitizer (server/accept_guard.cc)";
#endif
  const std::string burst =
      "/usr/bin/python3 -c \"import socket,sys,time; p=int(sys.argv[1]); s=[]\n"
      "for i in range(400):\n"
      "  c=socket.socket(); c.settimeout(2)\n"
      "  try: c.connect((\\\"127.0.0.1\\\", p)); s.append(c)\n"
      "  except OSError: pass\n"
      "time.sleep(1); print(\\\"held\\\", len(s)); [c.close() for c in s]\" $port; ";
  const std::string script =
      "log=$(mktemp); (ulimit -n 256; exec " + std::string(UNDRIVEN_SERVER_BIN) +
      " --model_root=" + UNDRIVEN_MODELS_DIR +
      " --models=face --port=0 --admin_port=-1 --metrics_port=0 --drain_seconds=0) > $log 2>&1 & "
      "pid=$!; for i in $(seq 100); do grep -q listening $log && break; sleep 0.1; done; "
      "port=$(sed -n \"s/^listening on port //p\" $log); " +
      burst + "sleep 0.5; " + kCli + "health; echo health_rc=$?; " + kCli +
      "stream --unpaced --seconds=0.2 > /dev/null; echo stream_rc=$?; kill -TERM $pid; wait $pid; "
      "cat $log";
  testing_util::CommandResult r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("file descriptors: limit 256; connections are refused within 64"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("held "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("SERVING\nhealth_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("stream_rc=0"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace undriven
