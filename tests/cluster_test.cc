// Three replicas behind nginx (deploy/local-cluster.sh), 30 face sessions
// through it (random, autoregressive and pushed tokens, paced). One replica
// is killed with SIGKILL mid-stream, then another drained with SIGTERM:
// every session must go on with consecutive sequence numbers (no gap, no
// repeat), and the first frame after a resume must not jump further than
// normal frame-to-frame change does. Prints the failover figures.
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/client.h"
#include "client/resume.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

bool PortFree(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  const bool ok = ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  ::close(fd);
  return ok;
}

std::string Slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::string Shell(const std::string& cmd) {
  std::string out;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) return out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  ::pclose(p);
  return out;
}

// Sessions a replica holds now, from its Prometheus endpoint.
int SessionsOn(int metrics_port) {
  const std::string text = Shell(
      absl::StrCat("curl -s --max-time 2 http://127.0.0.1:", metrics_port, "/metrics 2>/dev/null"));
  int total = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (!absl::StartsWith(line, "undriven_sessions_active{")) continue;
    const size_t sp = line.rfind(' ');
    total += std::atoi(std::string(line.substr(sp + 1)).c_str());
  }
  return total;
}

struct Received {
  std::vector<uint64_t> seq;
  std::vector<std::vector<float>> frames;
  std::vector<ResumeEvent> resumes;
  std::vector<size_t> resumed_at;  // index into seq of each resume's first frame
  absl::Status end;
  absl::Time last_frame;
};

class Cluster : public ::testing::Test {
 protected:
  void SetUp() override {
    if (Shell("command -v nginx || ls /usr/sbin/nginx 2>/dev/null").empty())
      GTEST_SKIP() << "nginx is not installed (deploy/install-deps.sh installs nginx-core)";
    for (base_ = 20000 + static_cast<int>(::getpid() % 2000) * 10; base_ < 60000; base_ += 211) {
      bool free = true;
      for (int i = 0; i <= 3 && free; ++i) free = PortFree(base_ + i) && PortFree(base_ + 100 + i);
      if (free) break;
    }
    dir_ = absl::StrCat(::testing::TempDir(), "/undriven-cluster-", ::getpid());
    env_ = absl::StrCat("UNDRIVEN_CLUSTER_DIR=", dir_, " UNDRIVEN_CLUSTER_PORT=", base_,
                        " UNDRIVEN_SERVER=", UNDRIVEN_TOOLS_DIR, "/../server/undriven-server",
                        " UNDRIVEN_MODELS=", UNDRIVEN_MODELS_DIR,
                        " UNDRIVEN_MODEL_NAMES=face UNDRIVEN_DRAIN_SECONDS=1 ");
    const std::string up =
        Shell(absl::StrCat(env_, UNDRIVEN_SOURCE_DIR, "/deploy/local-cluster.sh up 3 2>&1"));
    ASSERT_NE(up.find("local-cluster: nginx"), std::string::npos) << up;
    started_ = true;
  }
  void TearDown() override {
    if (started_)
      Shell(absl::StrCat(env_, UNDRIVEN_SOURCE_DIR, "/deploy/local-cluster.sh down 2>&1"));
  }
  int ReplicaPid(int i) {
    return std::atoi(Slurp(absl::StrCat(dir_, "/replica-", i, ".pid")).c_str());
  }

  int base_ = 0;
  std::string dir_, env_;
  bool started_ = false;
};

TEST_F(Cluster, SessionsSurviveAKilledAndADrainedReplica) {
  // CLUSTER_SESSIONS: more for a chaos run by hand (RESULTS §8: 1,000).
  const int kSessions = std::getenv("CLUSTER_SESSIONS") != nullptr
                            ? std::max(3, std::atoi(std::getenv("CLUSTER_SESSIONS")))
                            : 30;
  // A connection per 100 sessions: nginx takes 128 concurrent streams on one
  // (http2_max_concurrent_streams), as avatar clients spread over connections.
  std::vector<std::unique_ptr<MotionClient>> clients;
  for (int c = 0; c < (kSessions + 99) / 100; ++c) {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // a connection of its own
    clients.push_back(std::make_unique<MotionClient>(grpc::CreateCustomChannel(
        absl::StrCat("127.0.0.1:", base_), grpc::InsecureChannelCredentials(), args)));
  }
  std::vector<Received> got(kSessions);
  std::vector<std::unique_ptr<ResumableSession>> sessions(kSessions);
  std::atomic<bool> stop{false};
  std::vector<std::thread> readers;
  for (int i = 0; i < kSessions; ++i) {
    v1::CreateSessionRequest req;
    req.set_model("face");
    req.set_seed(100 + i);
    req.set_mode(i % 3 == 0   ? v1::MODE_AUTO_RANDOM
                 : i % 3 == 1 ? v1::MODE_AUTO_AUTOREGRESSIVE
                              : v1::MODE_TOKENS);
    ResumableSession::Options o;
    o.give_up = absl::Seconds(20);
    Received* r = &got[i];
    o.on_resume = [r](const ResumeEvent& e) {
      r->resumes.push_back(e);
      r->resumed_at.push_back(r->seq.size());
    };
    absl::StatusOr<std::unique_ptr<ResumableSession>> s =
        ResumableSession::Create(clients[static_cast<size_t>(i / 100)].get(), req, std::move(o));
    ASSERT_TRUE(s.ok()) << s.status();
    sessions[i] = *std::move(s);
    if (i % 3 == 2) {
      ASSERT_TRUE(sessions[i]->PushTokens({{i % 64, 300}, {(i * 7) % 64, 300}}, false).ok());
    }
  }
  for (int i = 0; i < kSessions; ++i) {
    readers.emplace_back([&, i] {
      got[i].end = sessions[i]->Run([&, i](const v1::FrameChunk& ch) {
        const int dim = sessions[i]->header().dim();
        for (int f = 0; f < ch.time_codes_size(); ++f) {
          got[i].seq.push_back(ch.first_sequence() + f);
          const float* v = ch.values().data() + static_cast<size_t>(f) * dim;
          got[i].frames.emplace_back(v, v + dim);
        }
        got[i].last_frame = absl::Now();
        return !stop.load();
      });
    });
  }
  absl::SleepFor(absl::Seconds(3));
  // The sessions are spread over the replicas.
  int on[4] = {0, 0, 0, 0};
  for (int r = 1; r <= 3; ++r) on[r] = SessionsOn(base_ + 100 + r);
  std::printf("sessions per replica: %d %d %d\n", on[1], on[2], on[3]);
  EXPECT_EQ(on[1] + on[2] + on[3], kSessions);
  EXPECT_GE(std::count_if(on + 1, on + 4, [](int n) { return n > 0; }), 2) << "not spread";
  // Kill the busiest replica outright.
  const int killed = static_cast<int>(std::max_element(on + 1, on + 4) - on);
  ASSERT_EQ(::kill(ReplicaPid(killed), SIGKILL), 0);
  absl::SleepFor(absl::Seconds(4));
  // Drain the busiest survivor.
  int drained = 0, most = -1;
  for (int r = 1; r <= 3; ++r) {
    if (r == killed) continue;
    const int n = SessionsOn(base_ + 100 + r);
    if (n > most) most = n, drained = r;
  }
  const int killed_sessions = on[killed];
  ASSERT_EQ(::kill(ReplicaPid(drained), SIGTERM), 0);
  absl::SleepFor(absl::Seconds(6));
  const absl::Time stop_at = absl::Now();
  stop = true;
  for (auto& s : sessions) (void)s->Close();
  for (auto& t : readers) t.join();

  // A stalled session is one far behind the others (a loaded machine slows
  // them all alike).
  std::vector<size_t> counts;
  for (const Received& r : got) counts.push_back(r.seq.size());
  std::sort(counts.begin(), counts.end());
  const size_t typical = counts[counts.size() / 2];
  ASSERT_GT(typical, 150u) << "hardly any frames arrived";
  // Normal frame-to-frame change (L2, raw units), over frames not at a resume.
  std::vector<double> normal, jumps, without_ms;
  int resumed_sessions = 0;
  for (int i = 0; i < kSessions; ++i) {
    const Received& r = got[i];
    EXPECT_TRUE(r.end.ok() || r.end.code() == absl::StatusCode::kCancelled)
        << "session " << i << ": " << r.end;
    std::string events;
    for (const ResumeEvent& e : r.resumes) {
      absl::StrAppend(&events, " [", absl::ToInt64Milliseconds(e.without_frames), " ms, ",
                      e.attempts, " attempts, ", e.cause.ToString(), "]");
    }
    EXPECT_GT(r.seq.size(), typical * 8 / 10)
        << "session " << i << " (now " << sessions[i]->session_id() << ", "
        << sessions[i]->resumes() << " resumes) stalled: last frame "
        << absl::ToInt64Milliseconds(stop_at - r.last_frame) << " ms before the end;" << events;
    for (size_t k = 1; k < r.seq.size(); ++k)
      ASSERT_EQ(r.seq[k], r.seq[k - 1] + 1) << "session " << i << ": gap or repeat at " << k;
    auto change = [&](size_t k) {
      double d = 0;
      for (size_t c = 0; c < r.frames[k].size(); ++c) {
        const double x = r.frames[k][c] - r.frames[k - 1][c];
        d += x * x;
      }
      return std::sqrt(d);
    };
    for (size_t k = 1; k < r.frames.size(); ++k) {
      if (std::find(r.resumed_at.begin(), r.resumed_at.end(), k) == r.resumed_at.end())
        normal.push_back(change(k));
    }
    for (size_t n = 0; n < r.resumes.size(); ++n) {
      if (r.resumed_at[n] > 0 && r.resumed_at[n] < r.frames.size()) {
        jumps.push_back(change(r.resumed_at[n]));
        if (std::getenv("CLUSTER_DEBUG") != nullptr) {  // which channels jumped
          const size_t k = r.resumed_at[n];
          std::vector<std::pair<double, int>> d;
          for (size_t c = 0; c < r.frames[k].size(); ++c)
            d.push_back({std::abs(r.frames[k][c] - r.frames[k - 1][c]), static_cast<int>(c)});
          std::sort(d.rbegin(), d.rend());
          std::printf("jump %.3f: ch%d %.3f ch%d %.3f ch%d %.3f | next %.3f\n", jumps.back(),
                      d[0].second, d[0].first, d[1].second, d[1].first, d[2].second, d[2].first,
                      k + 1 < r.frames.size() ? change(k + 1) : 0.0);
        }
      }
      without_ms.push_back(absl::ToDoubleMilliseconds(r.resumes[n].without_frames));
    }
    resumed_sessions += !r.resumes.empty();
  }
  std::sort(normal.begin(), normal.end());
  std::sort(jumps.begin(), jumps.end());
  std::sort(without_ms.begin(), without_ms.end());
  ASSERT_FALSE(jumps.empty());
  const double p99 = normal[static_cast<size_t>(0.99 * (normal.size() - 1))];
  const double p50 = normal[normal.size() / 2];
  std::printf(
      "failover: killed replica %d (%d sessions), drained replica %d (%d); %d sessions resumed, "
      "%zu resumes\n"
      "  frame-to-frame change: normal p50 %.4f p99 %.4f; at a resume: median %.4f max %.4f\n"
      "  time without frames: median %.0f ms, max %.0f ms\n",
      killed, killed_sessions, drained, most, resumed_sessions, jumps.size(), p50, p99,
      jumps[jumps.size() / 2], jumps.back(), without_ms[without_ms.size() / 2], without_ms.back());
  // Every session on the killed replica resumed once, every one on the
  // drained replica (its own and those that had moved there) once more.
  EXPECT_GE(static_cast<int>(jumps.size()), killed_sessions + most);
  // The typical resume moves no more than normal motion's p99 does; none
  // jumps as an eyelid snapping open mid-blink did (2.3-2.4 x p99, before the
  // output stage continued blinks in progress). A resume inside a blink moves
  // the eyelids as a blink frame does (0.65-0.70 = 1.4-1.5 x p99 seen on an
  // AMD EPYC, both kernels): normal motion's p99 is itself in blink frames.
  // RESULTS §8 has the figures.
  EXPECT_LE(jumps[jumps.size() / 2], p99) << "resumed streams jump further than normal motion";
  EXPECT_LE(jumps.back(), 2.0 * p99) << "a resumed stream jumped far beyond normal motion";
  EXPECT_LT(without_ms.back(), 5000);
}

}  // namespace
}  // namespace undriven
