// undriven-soak: hours of avatars coming and going against one server.
//
// Keeps --sessions paced sessions alive for --seconds with churn: each avatar
// lives a random 10..120 s, a third of them in token mode with tokens pushed
// every few seconds, and ends by CloseSession (half), by vanishing (its
// stream cancelled, the session left to the server's idle reaper) or by
// dropping its stream and re-subscribing at once; a new avatar takes its
// slot. Every --reload_every seconds the newest checkpoint of --reload_model
// is republished and the admin port asked to reload. Reports, as one
// key=value line: sessions created, frames, gaps on every stream (must be 0),
// stream endings by status code (each must be one the proto documents),
// reloads, and the server's RSS at the start and end (from /proc).
// Loopback only; it stops by itself.
//
//   undriven-soak --server=127.0.0.1:50051 --sessions=500 --seconds=300 --server_pid=PID
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/util/command_line.h"
#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50051", "the server (loopback only)");
ABSL_FLAG(std::string, admin_server, "127.0.0.1:50053", "its admin port (reloads)");
ABSL_FLAG(int, sessions, 500, "avatars alive at once");
ABSL_FLAG(double, seconds, 300, "length of the run (<= 7200)");
ABSL_FLAG(double, fps, 30, "frames per second per session");
ABSL_FLAG(int, server_pid, 0, "the server's pid, for its RSS");
ABSL_FLAG(std::string, reload_root, "", "republish the newest version of --reload_model here ...");
ABSL_FLAG(std::string, reload_model, "face", "... every --reload_every seconds, and reload");
ABSL_FLAG(double, reload_every, 30, "seconds between reloads");
ABSL_FLAG(uint64_t, seed, 1, "seed of the churn");

namespace undriven {
namespace {

using Clock = std::chrono::steady_clock;

double RssMb(int pid) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return -1;
}

// One subscription: counts frames and gaps, keeps the final status.
class Stream : public grpc::ClientReadReactor<v1::FrameStreamMessage> {
 public:
  Stream(v1::MotionService::Stub* stub, const std::string& id) {
    req_.set_session_id(id);
    stub->async()->Subscribe(&ctx_, &req_, this);
    StartRead(&msg_);
    StartCall();
  }
  void OnReadDone(bool ok) override {
    if (!ok) return;
    if (msg_.has_chunk()) {
      const auto& ch = msg_.chunk();
      for (int i = 0; i < ch.time_codes_size(); ++i) {
        const uint64_t seq = ch.first_sequence() + i;
        if (have_ && seq != last_ + 1) gaps_.fetch_add(1);
        have_ = true;
        last_ = seq;
      }
      frames_.fetch_add(ch.time_codes_size());
    } else if (msg_.has_status()) {
      stream_status_ = msg_.status().code();
    }
    StartRead(&msg_);
  }
  void OnDone(const grpc::Status& s) override {
    std::lock_guard<std::mutex> l(mu_);
    status_ = s;
    done_ = true;
  }
  void Cancel() { ctx_.TryCancel(); }
  bool done() {
    std::lock_guard<std::mutex> l(mu_);
    return done_;
  }
  // After done(): the RPC status, and the StreamStatus code if one came.
  grpc::Status status() {
    std::lock_guard<std::mutex> l(mu_);
    return status_;
  }
  int stream_status() const { return stream_status_; }
  std::atomic<int64_t> frames_{0}, gaps_{0};

 private:
  grpc::ClientContext ctx_;
  v1::SubscribeRequest req_;
  v1::FrameStreamMessage msg_;
  bool have_ = false;
  uint64_t last_ = 0;
  int stream_status_ = -1;
  std::mutex mu_;
  bool done_ = false;
  grpc::Status status_;
};

enum class Ending { kClose, kVanish, kResubscribe };

struct Avatar {
  std::string id;
  bool tokens = false;
  Clock::time_point end, next_push;
  Ending ending = Ending::kClose;
  std::unique_ptr<Stream> stream;
  std::vector<std::unique_ptr<Stream>> finished;  // dropped streams, waiting for OnDone
};

struct Totals {
  int64_t created = 0, create_failures = 0, frames = 0, gaps = 0, pushes = 0, push_failures = 0;
  int64_t reloads = 0, reload_failures = 0, resubscribes = 0;
  std::map<std::string, int64_t> endings;  // "rpc:<code>/stream:<code>" -> count
  int64_t undocumented = 0;
};

class Soak {
 public:
  explicit Soak(uint64_t seed)
      : rng_(seed),
        stub_(v1::MotionService::NewStub(
            grpc::CreateChannel(absl::GetFlag(FLAGS_server), grpc::InsecureChannelCredentials()))),
        admin_(v1::AdminService::NewStub(grpc::CreateChannel(
            absl::GetFlag(FLAGS_admin_server), grpc::InsecureChannelCredentials()))) {}

  // `pid` > 0: the server's RSS once every avatar is up (after a tenth of the
  // run, at most 60 s) and at the end, before the avatars are closed.
  void Run(double seconds, int n, int pid);
  const Totals& totals() const { return t_; }
  double rss_start_mb = -1, rss_end_mb = -1;

 private:
  template <typename F>
  grpc::Status Call(F f) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    return f(&ctx);
  }
  void Spawn(Avatar* a, Clock::time_point now);
  void Push(Avatar* a);
  void End(Avatar* a, Clock::time_point now);
  void Collect(Avatar* a, bool final);
  void Record(Stream* s);
  void MaybeReload(Clock::time_point now);

  std::mt19937_64 rng_;
  std::unique_ptr<v1::MotionService::Stub> stub_;
  std::unique_ptr<v1::AdminService::Stub> admin_;
  Totals t_;
  Clock::time_point next_reload_;
};

void Soak::Spawn(Avatar* a, Clock::time_point now) {
  v1::CreateSessionRequest req;
  a->tokens = rng_() % 3 == 0;
  req.set_mode(a->tokens ? v1::MODE_TOKENS : v1::MODE_AUTO_RANDOM);
  req.set_fps(absl::GetFlag(FLAGS_fps));
  req.set_seed(rng_());
  v1::CreateSessionResponse resp;
  grpc::Status s =
      Call([&](grpc::ClientContext* c) { return stub_->CreateSession(c, req, &resp); });
  if (!s.ok()) {
    ++t_.create_failures;
    a->id.clear();
    return;
  }
  ++t_.created;
  a->id = resp.session_id();
  a->end = now + std::chrono::milliseconds(10000 + rng_() % 110000);
  a->next_push = now;
  const int e = static_cast<int>(rng_() % 10);
  a->ending = e < 5 ? Ending::kClose : e < 8 ? Ending::kVanish : Ending::kResubscribe;
  a->stream = std::make_unique<Stream>(stub_.get(), a->id);
}

void Soak::Push(Avatar* a) {
  v1::PushTokensRequest req;
  req.set_session_id(a->id);
  for (int i = 0; i < 10; ++i) {
    auto* seg = req.add_segments();
    seg->set_token(static_cast<int>(rng_() % 64));
    seg->set_frames(20);
  }
  v1::PushTokensResponse resp;
  grpc::Status s = Call([&](grpc::ClientContext* c) { return stub_->PushTokens(c, req, &resp); });
  ++t_.pushes;
  if (!s.ok()) ++t_.push_failures;
}

void Soak::End(Avatar* a, Clock::time_point now) {
  if (a->ending == Ending::kClose) {
    v1::CloseSessionRequest req;
    req.set_session_id(a->id);
    v1::CloseSessionResponse resp;
    (void)Call([&](grpc::ClientContext* c) { return stub_->CloseSession(c, req, &resp); });
  } else {
    a->stream
        ->Cancel();  // vanish (the server's idle reaper ends the session) or drop and come back
  }
  a->finished.push_back(std::move(a->stream));
  if (a->ending == Ending::kResubscribe) {
    ++t_.resubscribes;
    a->stream = std::make_unique<Stream>(stub_.get(), a->id);
    a->ending = Ending::kClose;
    a->end = now + std::chrono::milliseconds(5000 + rng_() % 20000);
    return;
  }
  a->id.clear();
}

void Soak::Record(Stream* s) {
  t_.frames += s->frames_.load();
  t_.gaps += s->gaps_.load();
  const grpc::StatusCode rpc = s->status().error_code();
  const int stream = s->stream_status();
  t_.endings[absl::StrCat("rpc:", rpc, "/stream:", stream)]++;
  // Documented endings: a stream we cancelled (CANCELLED) or that a new
  // subscriber took over (ABORTED), one whose session
  // was closed (OK + StreamStatus OK), ended idle / slow / by shutdown
  // (StreamStatus DEADLINE_EXCEEDED / RESOURCE_EXHAUSTED / UNAVAILABLE).
  const bool ok =
      rpc == grpc::StatusCode::CANCELLED || rpc == grpc::StatusCode::ABORTED ||
      (rpc == grpc::StatusCode::OK && (stream == 0 || stream == 4 || stream == 8 || stream == 14));
  if (!ok) ++t_.undocumented;
}

void Soak::Collect(Avatar* a, bool final) {
  for (auto it = a->finished.begin(); it != a->finished.end();) {
    if (!(*it)->done()) {
      ++it;
      continue;
    }
    Record(it->get());
    it = a->finished.erase(it);
  }
  if (final && a->stream) {
    a->stream->Cancel();
    while (!a->stream->done()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    Record(a->stream.get());
    a->stream.reset();
  }
}

void Soak::MaybeReload(Clock::time_point now) {
  const std::string root = absl::GetFlag(FLAGS_reload_root),
                    model = absl::GetFlag(FLAGS_reload_model);
  if (root.empty() || now < next_reload_) return;
  next_reload_ = now + std::chrono::milliseconds(
                           static_cast<int64_t>(absl::GetFlag(FLAGS_reload_every) * 1000));
  absl::StatusOr<LoadedCheckpoint> c = ReadLatestVersion(root, model);
  if (!c.ok() || !PublishVersion(root, model, 0, c->checkpoint).ok()) {
    ++t_.reload_failures;
    return;
  }
  v1::ReloadRequest req;
  req.set_model(model);
  v1::ReloadResponse resp;
  grpc::Status s = Call([&](grpc::ClientContext* ctx) { return admin_->Reload(ctx, req, &resp); });
  if (s.ok() && resp.results_size() == 1 && resp.results(0).outcome() == "loaded") {
    ++t_.reloads;
  } else {
    ++t_.reload_failures;
  }
}

int Live(const std::vector<Avatar>& avatars) {
  int live = 0;
  for (const Avatar& a : avatars) live += !a.id.empty();
  return live;
}

void Soak::Run(double seconds, int n, int pid) {
  std::vector<Avatar> avatars(n);
  const auto start = Clock::now();
  const auto stop = start + std::chrono::milliseconds(static_cast<int64_t>(seconds * 1000));
  next_reload_ = start + std::chrono::milliseconds(
                             static_cast<int64_t>(absl::GetFlag(FLAGS_reload_every) * 1000));
  const auto warm =
      start + std::chrono::milliseconds(static_cast<int64_t>(std::min(60.0, seconds / 10) * 1000));
  auto next_sample = start;
  for (auto now = Clock::now(); now < stop; now = Clock::now()) {
    if (pid > 0 && rss_start_mb < 0 && now >= warm) rss_start_mb = RssMb(pid);
    if (pid > 0 && now >= next_sample) {
      // The trend, not two points: a leak keeps climbing, warm-up levels off.
      std::fprintf(stderr, "soak t=%.0fs rss_mb=%.1f live_sessions=%d\n",
                   std::chrono::duration<double>(now - start).count(), RssMb(pid), Live(avatars));
      next_sample = now + std::chrono::seconds(60);
    }
    for (Avatar& a : avatars) {
      Collect(&a, false);
      if (a.id.empty()) {
        Spawn(&a, now);
      } else if (now >= a.end) {
        End(&a, now);
      } else if (a.tokens && now >= a.next_push) {
        Push(&a);
        a.next_push = now + std::chrono::seconds(5);
      }
    }
    MaybeReload(now);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  if (pid > 0) rss_end_mb = RssMb(pid);
  for (Avatar& a : avatars) {
    if (!a.id.empty()) {
      v1::CloseSessionRequest req;
      req.set_session_id(a.id);
      v1::CloseSessionResponse resp;
      (void)Call([&](grpc::ClientContext* c) { return stub_->CloseSession(c, req, &resp); });
    }
    for (auto& s : a.finished) s->Cancel();
    while (!a.finished.empty()) {
      Collect(&a, false);
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
    Collect(&a, true);
  }
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl =
      undriven::ParseCommandLineOrExit(argc, argv,
                                       "undriven-soak: avatars coming and going against one server "
                                       "for a long time (loopback only).");
  const std::string server = absl::GetFlag(FLAGS_server);
  const double seconds = absl::GetFlag(FLAGS_seconds);
  const int n = absl::GetFlag(FLAGS_sessions);
  if (!cl.positional.empty() || !(seconds > 0 && seconds <= 7200) || n < 1 ||
      (server.rfind("127.", 0) != 0 && server.rfind("localhost", 0) != 0)) {
    return undriven::ExitCode(
        "undriven-soak", absl::InvalidArgumentError(
                             "need a loopback --server, 0 < --seconds <= 7200, --sessions >= 1"));
  }
  const int pid = absl::GetFlag(FLAGS_server_pid);
  undriven::Soak soak(absl::GetFlag(FLAGS_seed));
  soak.Run(seconds, n, pid);
  const double rss0 = soak.rss_start_mb, rss1 = soak.rss_end_mb;
  const undriven::Totals& t = soak.totals();
  std::string endings;
  for (const auto& [k, v] : t.endings)
    absl::StrAppend(&endings, endings.empty() ? "" : ",", k, "=", v);
  std::printf(
      "seconds=%.0f sessions=%d created=%lld create_failures=%lld frames=%lld gaps=%lld "
      "resubscribes=%lld "
      "pushes=%lld push_failures=%lld reloads=%lld reload_failures=%lld undocumented_endings=%lld "
      "rss_start_mb=%.1f rss_end_mb=%.1f endings=%s\n",
      seconds, n, static_cast<long long>(t.created), static_cast<long long>(t.create_failures),
      static_cast<long long>(t.frames), static_cast<long long>(t.gaps),
      static_cast<long long>(t.resubscribes), static_cast<long long>(t.pushes),
      static_cast<long long>(t.push_failures), static_cast<long long>(t.reloads),
      static_cast<long long>(t.reload_failures), static_cast<long long>(t.undocumented), rss0, rss1,
      endings.c_str());
  return t.gaps == 0 && t.undocumented == 0 && t.create_failures == 0 ? 0 : 1;
}
