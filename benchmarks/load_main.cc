// undriven-load: a load generator for the motion service.
//
// Simulates N avatar clients: each creates a session (auto-random or token
// mode) at F fps and subscribes with an asynchronous (callback API) reader;
// sessions start over --ramp seconds. For D seconds it records every frame's
// arrival against the session's own schedule (frame n of a session is due
// n / F after its frame 0 arrived), then cancels every stream and reports:
// frames received, sequence gaps, lateness p50 / p99 / max, and — given
// --server_pid — the server's CPU seconds per delivered frame (from
// /proc/<pid>/stat). Loopback only; it stops by itself after D seconds.
//
// --reload_root / --reload_model: every --reload_every seconds, republish
// the newest checkpoint of that model as a new version and call
// AdminService.Reload (hot reload under load).
//
//   undriven-load --server=127.0.0.1:50051 --sessions=500 --fps=30 --seconds=10 [--mode=tokens]
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <fstream>
#include <limits>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"

namespace undriven {
namespace {

using Clock = std::chrono::steady_clock;

struct Options {
  std::string server = "127.0.0.1:50051";
  int sessions = 100;
  double fps = 30;
  double seconds = 10;
  double ramp = 2;
  std::string mode = "random";
  int server_pid = 0;
  std::string reload_root, reload_model;
  double reload_every = 5;
  int channels = 4;
  int frames_per_message = 1;
};

double CpuSeconds(int pid) {
  if (pid <= 0) return -1;
  std::ifstream f("/proc/" + std::to_string(pid) + "/stat");
  std::string line;
  if (!std::getline(f, line)) return -1;
  // Fields after the ")" of the command name: state is field 3; utime 14, stime 15.
  std::istringstream in(line.substr(line.rfind(')') + 2));
  std::string tok;
  std::vector<std::string> fields;
  while (in >> tok) fields.push_back(tok);
  if (fields.size() < 13) return -1;
  const double ticks = static_cast<double>(sysconf(_SC_CLK_TCK));
  return (std::stod(fields[11]) + std::stod(fields[12])) / ticks;
}

class Reader : public grpc::ClientReadReactor<v1::FrameStreamMessage> {
 public:
  // Frames are counted while the steady clock is in [*measure_from,
  // *measure_until) (ticks), set once every session exists: frames that
  // arrive while the run is being torn down are not counted.
  Reader(v1::MotionService::Stub* stub, const std::string& session, const std::atomic<Clock::rep>* measure_from,
         const std::atomic<Clock::rep>* measure_until, double fps)
      : measure_from_(measure_from), measure_until_(measure_until), fps_(fps) {
    req_.set_session_id(session);
    stub->async()->Subscribe(&ctx_, &req_, this);
    StartRead(&msg_);
    StartCall();
  }
  void OnReadDone(bool ok) override {
    if (!ok) return;
    const auto now = Clock::now();
    if (msg_.has_chunk()) {
      const auto& ch = msg_.chunk();
      for (int i = 0; i < ch.time_codes_size(); ++i) {
        const uint64_t seq = ch.first_sequence() + i;
        if (have_seq_ && seq != last_seq_ + 1) ++gaps_;
        last_seq_ = seq;
        if (!have_seq_) {
          have_seq_ = true;
          first_seq_ = seq;
          t0_ = now;
        }
        const Clock::rep ticks = now.time_since_epoch().count();
        if (ticks >= measure_from_->load(std::memory_order_relaxed) &&
            ticks < measure_until_->load(std::memory_order_relaxed)) {
          const double due = std::chrono::duration<double>(t0_ - Clock::time_point()).count() +
                             static_cast<double>(seq - first_seq_) / fps_;
          const double arrived = std::chrono::duration<double>(now - Clock::time_point()).count();
          lateness_.push_back(std::max(0.0, arrived - due));
          ++frames_;
        }
      }
    }
    StartRead(&msg_);
  }
  void OnDone(const grpc::Status& s) override {
    std::lock_guard<std::mutex> l(mu_);
    status_ = s;
    done_ = true;
    cv_.notify_all();
  }
  void Cancel() { ctx_.TryCancel(); }
  void Wait() {
    std::unique_lock<std::mutex> l(mu_);
    cv_.wait(l, [&] { return done_; });
  }
  // Read after Wait().
  int64_t frames_ = 0, gaps_ = 0;
  std::vector<double> lateness_;
  grpc::Status status_;

 private:
  grpc::ClientContext ctx_;
  v1::SubscribeRequest req_;
  v1::FrameStreamMessage msg_;
  const std::atomic<Clock::rep>* measure_from_;
  const std::atomic<Clock::rep>* measure_until_;
  Clock::time_point t0_;
  double fps_;
  bool have_seq_ = false;
  uint64_t first_seq_ = 0, last_seq_ = 0;
  std::mutex mu_;
  std::condition_variable cv_;
  bool done_ = false;
};

double Percentile(std::vector<double>& v, double p) {
  if (v.empty()) return 0;
  size_t k = static_cast<size_t>(std::min<double>(v.size() - 1, std::floor(p * (v.size() - 1))));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

int Run(const Options& o) {
  std::vector<std::shared_ptr<grpc::Channel>> channels;
  std::vector<std::unique_ptr<v1::MotionService::Stub>> stubs;
  for (int i = 0; i < o.channels; ++i) {
    grpc::ChannelArguments args;
    args.SetInt("grpc.channel_id", i);  // distinct connections
    channels.push_back(grpc::CreateCustomChannel(o.server, grpc::InsecureChannelCredentials(), args));
    stubs.push_back(v1::MotionService::NewStub(channels.back()));
  }
  auto admin = v1::AdminService::NewStub(channels[0]);
  const auto start = Clock::now();
  // The window opens 0.5 s after the ramp — or after the last session was
  // created, if creating them took longer (an overloaded server): frames
  // counted before every session exists would not be comparable.
  auto measure_from = start + std::chrono::milliseconds(static_cast<int64_t>(o.ramp * 1000) + 500);
  std::atomic<Clock::rep> measure_from_ticks{std::numeric_limits<Clock::rep>::max()};
  std::atomic<Clock::rep> measure_until_ticks{std::numeric_limits<Clock::rep>::max()};
  std::vector<std::string> ids;
  std::vector<std::unique_ptr<Reader>> readers;
  int create_failures = 0;
  std::string first_error;
  for (int i = 0; i < o.sessions; ++i) {
    auto when = start + std::chrono::microseconds(static_cast<int64_t>(o.ramp * 1e6 * i / std::max(1, o.sessions)));
    std::this_thread::sleep_until(when);
    v1::CreateSessionRequest req;
    req.set_fps(o.fps);
    req.set_seed(i + 1);
    req.set_frames_per_message(o.frames_per_message);
    req.set_mode(o.mode == "tokens" ? v1::MODE_TOKENS : v1::MODE_AUTO_RANDOM);
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    v1::CreateSessionResponse resp;
    grpc::Status s = stubs[i % o.channels]->CreateSession(&ctx, req, &resp);
    if (!s.ok()) {
      if (first_error.empty()) first_error = s.error_message();
      ++create_failures;
      continue;
    }
    if (o.mode == "tokens") {
      grpc::ClientContext pctx;
      pctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
      v1::PushTokensRequest push;
      push.set_session_id(resp.session_id());
      const int K = std::max(1, resp.header().codebook_size());
      const int total = static_cast<int>(o.fps * (o.seconds + o.ramp + 2));
      for (int f = 0; f < total; f += 20) {
        auto* seg = push.add_segments();
        seg->set_token((i * 7 + f / 20) % K);
        seg->set_frames(20);
      }
      v1::PushTokensResponse presp;
      (void)stubs[i % o.channels]->PushTokens(&pctx, push, &presp);
    }
    ids.push_back(resp.session_id());
    readers.push_back(
        std::make_unique<Reader>(stubs[i % o.channels].get(), resp.session_id(), &measure_from_ticks,
                                 &measure_until_ticks, o.fps));
  }
  const double ramp_overrun_s =
      std::max(0.0, std::chrono::duration<double>(Clock::now() + std::chrono::milliseconds(500) - measure_from).count());
  measure_from = std::max(measure_from, Clock::now() + std::chrono::milliseconds(500));
  const auto end = measure_from + std::chrono::milliseconds(static_cast<int64_t>(o.seconds * 1000));
  measure_until_ticks.store(end.time_since_epoch().count());
  measure_from_ticks.store(measure_from.time_since_epoch().count());
  std::this_thread::sleep_until(measure_from);
  const double cpu0 = CpuSeconds(o.server_pid);
  int reloads = 0, reload_failures = 0;
  std::thread reloader;
  std::atomic<bool> stop{false};
  if (!o.reload_root.empty()) {
    reloader = std::thread([&] {
      // Publishing stands in for a trainer, which would not run at the
      // clients' priority: the readers' lateness should show the server's
      // reload cost, not this thread's copy and fsync.
      (void)setpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)), 10);
      auto next = Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(o.reload_every * 1000));
      while (!stop) {
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
        if (Clock::now() < next) continue;
        next += std::chrono::milliseconds(static_cast<int64_t>(o.reload_every * 1000));
        absl::StatusOr<LoadedCheckpoint> c = ReadLatestVersion(o.reload_root, o.reload_model);
        if (!c.ok() || !PublishVersion(o.reload_root, o.reload_model, 0, c->checkpoint).ok()) {
          ++reload_failures;
          continue;
        }
        grpc::ClientContext ctx;
        ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
        v1::ReloadRequest req;
        req.set_model(o.reload_model);
        v1::ReloadResponse resp;
        grpc::Status s = admin->Reload(&ctx, req, &resp);
        if (s.ok() && resp.results_size() > 0 && resp.results(0).outcome() == "loaded") ++reloads;
        else ++reload_failures;
      }
    });
  }
  std::this_thread::sleep_until(end);
  const double cpu1 = CpuSeconds(o.server_pid);
  stop = true;
  if (reloader.joinable()) reloader.join();
  for (auto& r : readers) r->Cancel();
  std::vector<double> lateness;
  int64_t frames = 0, gaps = 0;
  int broken = 0;
  for (auto& r : readers) {
    r->Wait();
    frames += r->frames_;
    gaps += r->gaps_;
    lateness.insert(lateness.end(), r->lateness_.begin(), r->lateness_.end());
    if (!r->status_.ok() && r->status_.error_code() != grpc::StatusCode::CANCELLED) ++broken;
  }
  for (size_t i = 0; i < ids.size(); ++i) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::CloseSessionRequest req;
    req.set_session_id(ids[i]);
    v1::CloseSessionResponse resp;
    (void)stubs[i % o.channels]->CloseSession(&ctx, req, &resp);
  }
  const double expected = static_cast<double>(readers.size()) * o.fps * o.seconds;
  const double p50 = Percentile(lateness, 0.5) * 1e3, p99 = Percentile(lateness, 0.99) * 1e3;
  const double mx = lateness.empty() ? 0 : *std::max_element(lateness.begin(), lateness.end()) * 1e3;
  const double cpu = cpu0 >= 0 && cpu1 >= 0 ? cpu1 - cpu0 : -1;
  std::printf(
      "sessions=%zu fps=%.0f frames_per_message=%d seconds=%.1f mode=%s frames=%lld expected=%.0f (%.1f%%) gaps=%lld broken=%d "
      "create_failures=%d lateness_ms p50=%.2f p99=%.2f max=%.2f server_cpu_s=%.2f server_cpu_us_per_frame=%.2f "
      "reloads=%d reload_failures=%d ramp_overrun_s=%.2f\n",
      readers.size(), o.fps, o.frames_per_message, o.seconds, o.mode.c_str(), static_cast<long long>(frames), expected,
      100.0 * frames / std::max(1.0, expected), static_cast<long long>(gaps), broken, create_failures, p50, p99, mx,
      cpu, cpu >= 0 && frames > 0 ? cpu / frames * 1e6 : -1.0, reloads, reload_failures, ramp_overrun_s);
  if (!first_error.empty()) std::fprintf(stderr, "first CreateSession error: %s\n", first_error.c_str());
  return 0;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  undriven::Options o;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    size_t eq = a.find('=');
    std::string k = a.substr(0, eq), v = eq == std::string::npos ? "" : a.substr(eq + 1);
    bool ok = true;
    if (k == "--server") o.server = v;
    else if (k == "--sessions") ok = absl::SimpleAtoi(v, &o.sessions);
    else if (k == "--fps") ok = absl::SimpleAtod(v, &o.fps);
    else if (k == "--seconds") ok = absl::SimpleAtod(v, &o.seconds);
    else if (k == "--ramp") ok = absl::SimpleAtod(v, &o.ramp);
    else if (k == "--mode") o.mode = v;
    else if (k == "--server_pid") ok = absl::SimpleAtoi(v, &o.server_pid);
    else if (k == "--reload_root") o.reload_root = v;
    else if (k == "--reload_model") o.reload_model = v;
    else if (k == "--reload_every") ok = absl::SimpleAtod(v, &o.reload_every);
    else if (k == "--channels") ok = absl::SimpleAtoi(v, &o.channels);
    else if (k == "--frames_per_message") ok = absl::SimpleAtoi(v, &o.frames_per_message);
    else ok = false;
    if (!ok || o.sessions < 1 || o.fps <= 0 || o.seconds <= 0 || o.seconds > 600 || o.channels < 1 ||
        o.frames_per_message < 1 || o.frames_per_message > 8 ||
        (o.mode != "random" && o.mode != "tokens")) {
      std::fprintf(stderr,
                   "usage: undriven-load [--server=127.0.0.1:50051] [--sessions=100] [--fps=30] [--seconds=10 (<= 600)]\n"
                   "  [--ramp=2] [--mode=random|tokens] [--server_pid=PID] [--channels=4]\n"
                   "  [--frames_per_message=1 (1..8: frames the server sends per message, ahead of time)]\n"
                   "  [--reload_root=DIR --reload_model=NAME --reload_every=5]\n");
      return 2;
    }
  }
  if (o.server.rfind("127.", 0) != 0 && o.server.rfind("localhost", 0) != 0 && o.server.rfind("[::1]", 0) != 0) {
    std::fprintf(stderr, "undriven-load: loopback targets only (127.0.0.0/8, localhost, [::1])\n");
    return 2;
  }
  return undriven::Run(o);
}
