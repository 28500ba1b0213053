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

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/util/command_line.h"
#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50051", "the server (loopback addresses only)");
ABSL_FLAG(int, sessions, 100, "concurrent sessions");
ABSL_FLAG(double, fps, 30, "frames per second per session");
ABSL_FLAG(double, seconds, 10, "length of the measurement window (<= 600)");
ABSL_FLAG(double, ramp, 2, "sessions start evenly over this many seconds");
ABSL_FLAG(std::string, mode, "random", "random (auto) or tokens (pushed token sessions)");
ABSL_FLAG(int, server_pid, 0, "the server's pid, for its CPU seconds per frame (/proc/<pid>/stat)");
ABSL_FLAG(std::string, reload_root, "",
          "republish the newest version of --reload_model under this root ...");
ABSL_FLAG(std::string, reload_model, "",
          "... and ask the server to reload it, every --reload_every seconds");
ABSL_FLAG(double, reload_every, 5, "seconds between reloads");
ABSL_FLAG(std::string, admin_server, "127.0.0.1:50053",
          "the server's admin port (for the reloads)");
ABSL_FLAG(int, channels, 4, "gRPC connections the sessions are spread over");
ABSL_FLAG(int, frames_per_message, 1,
          "frames the server sends per message, made ahead of time (1..8)");
ABSL_FLAG(bool, crowd, false,
          "crowds instead of sessions: --crowds crowds of --characters characters each, one "
          "stream per crowd (CreateCrowd / SubscribeCrowd); lateness and gaps per character frame");
ABSL_FLAG(int, crowds, 1, "--crowd: crowds");
ABSL_FLAG(int, characters, 1000, "--crowd: characters per crowd");
ABSL_FLAG(bool, quantize, false, "--crowd: 16-bit values (CROWD_ENCODING_UINT16)");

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
  std::string reload_root, reload_model, admin_server;
  double reload_every = 5;
  int channels = 4;
  int frames_per_message = 1;
  bool crowd = false;
  int crowds = 1, characters = 1000;
  bool quantize = false;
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

// What both readers share: the call, its end (status, Wait), Cancel, the
// counts, and the measurement window: frames are counted while the steady
// clock is in [*measure_from, *measure_until) (ticks), set once every
// session exists, so frames that arrive while the run is being torn down are
// not counted.
template <typename Msg>
class MeasuredReader : public grpc::ClientReadReactor<Msg> {
 public:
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
  grpc::Status status_;

 protected:
  MeasuredReader(const std::atomic<Clock::rep>* measure_from,
                 const std::atomic<Clock::rep>* measure_until)
      : measure_from_(measure_from), measure_until_(measure_until) {}
  bool Measuring(Clock::time_point now) const {
    const Clock::rep ticks = now.time_since_epoch().count();
    return ticks >= measure_from_->load(std::memory_order_relaxed) &&
           ticks < measure_until_->load(std::memory_order_relaxed);
  }

  grpc::ClientContext ctx_;
  Msg msg_;

 private:
  const std::atomic<Clock::rep>* measure_from_;
  const std::atomic<Clock::rep>* measure_until_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool done_ = false;
};

// One session's stream: each frame is due (its sequence - the first's) / fps
// after the first arrived.
class Reader : public MeasuredReader<v1::FrameStreamMessage> {
 public:
  Reader(v1::MotionService::Stub* stub, const std::string& session,
         const std::atomic<Clock::rep>* measure_from, const std::atomic<Clock::rep>* measure_until,
         double fps)
      : MeasuredReader(measure_from, measure_until), fps_(fps) {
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
        if (Measuring(now)) {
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
  std::vector<double> lateness_;  // read after Wait()

 private:
  v1::SubscribeRequest req_;
  Clock::time_point t0_;
  double fps_;
  bool have_seq_ = false;
  uint64_t first_seq_ = 0, last_seq_ = 0;
};

// One crowd's stream: per message (one tick's frames of a range of
// characters), every character frame in it arrived at the same time; its
// due time is tick / fps after CreateCrowd returned (the server's tick 0 is
// due at creation, a little before that), so a subscription that starts late
// shows as lateness, not as a shifted schedule. Lateness is kept per message
// with its number of character frames (a weighted sample).
class CrowdReader : public MeasuredReader<v1::CrowdStreamMessage> {
 public:
  CrowdReader(v1::MotionService::Stub* stub, const std::string& crowd,
              const std::atomic<Clock::rep>* measure_from,
              const std::atomic<Clock::rep>* measure_until, double fps, Clock::time_point created)
      : MeasuredReader(measure_from, measure_until), fps_(fps), t0_(created) {
    req_.set_crowd_id(crowd);
    stub->async()->SubscribeCrowd(&ctx_, &req_, this);
    StartRead(&msg_);
    StartCall();
  }
  void OnReadDone(bool ok) override {
    if (!ok) return;
    const auto now = Clock::now();
    if (msg_.has_header()) {
      count_ = msg_.header().count();
    } else if (msg_.has_frames()) {
      const auto& f = msg_.frames();
      // Every character exactly once per tick, ticks consecutive.
      if (f.tick() != tick_ || f.first_character() != next_char_) {
        const uint64_t have = tick_ * count_ + next_char_;
        const uint64_t got = f.tick() * count_ + f.first_character();
        gaps_ += got > have ? static_cast<int64_t>(got - have) : 1;
      }
      if (!started_) {
        started_ = true;
        first_tick_ = f.tick();  // 0: the crowd is new
      }
      tick_ = f.tick();
      next_char_ = f.first_character() + f.characters();
      if (next_char_ >= count_) {
        next_char_ = 0;
        ++tick_;
      }
      if (Measuring(now)) {
        const double late = std::chrono::duration<double>(now - t0_).count() -
                            static_cast<double>(f.tick() - first_tick_) / fps_;
        lateness_.emplace_back(std::max(0.0, late), f.characters());
        frames_ += f.characters();
      }
    }
    StartRead(&msg_);
  }
  std::vector<std::pair<double, uint32_t>> lateness_;  // (seconds, character frames)

 private:
  v1::SubscribeCrowdRequest req_;
  double fps_;
  uint64_t count_ = 0, tick_ = 0, first_tick_ = 0;
  uint32_t next_char_ = 0;
  Clock::time_point t0_;
  bool started_ = false;
};

// The p-quantile of weighted samples.
double WeightedPercentile(std::vector<std::pair<double, uint32_t>>& v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  uint64_t total = 0;
  for (const auto& [x, w] : v) total += w;
  const double want = p * static_cast<double>(total - 1);
  uint64_t seen = 0;
  for (const auto& [x, w] : v) {
    seen += w;
    if (static_cast<double>(seen) > want) return x;
  }
  return v.back().first;
}

double Percentile(std::vector<double>& v, double p) {
  if (v.empty()) return 0;
  size_t k = static_cast<size_t>(std::min<double>(v.size() - 1, std::floor(p * (v.size() - 1))));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

// The sessions of a run: their ids, readers and stubs.
struct Fleet {
  std::vector<std::shared_ptr<grpc::Channel>> channels;
  std::vector<std::unique_ptr<v1::MotionService::Stub>> stubs;
  std::vector<std::string> ids;
  std::vector<std::unique_ptr<Reader>> readers;
  int create_failures = 0;
  std::string first_error;
  v1::MotionService::Stub* stub(size_t i) const { return stubs[i % stubs.size()].get(); }
};

void Connect(const Options& o, Fleet* f) {
  for (int i = 0; i < o.channels; ++i) {
    grpc::ChannelArguments args;
    args.SetInt("grpc.channel_id", i);  // distinct connections
    args.SetMaxReceiveMessageSize(-1);  // the bare floor's catch-up chunks of large frames
    f->channels.push_back(
        grpc::CreateCustomChannel(o.server, grpc::InsecureChannelCredentials(), args));
    f->stubs.push_back(v1::MotionService::NewStub(f->channels.back()));
  }
}

// Token sessions get enough tokens for the whole run (a new one every 20 frames).
void PushRunTokens(const Options& o, int i, const v1::CreateSessionResponse& resp,
                   v1::MotionService::Stub* stub) {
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
  (void)stub->PushTokens(&pctx, push, &presp);
}

// Creates the sessions over the ramp and subscribes a reader to each.
void CreateSessions(const Options& o, Clock::time_point start, const std::atomic<Clock::rep>* from,
                    const std::atomic<Clock::rep>* until, Fleet* f) {
  for (int i = 0; i < o.sessions; ++i) {
    std::this_thread::sleep_until(start + std::chrono::microseconds(static_cast<int64_t>(
                                              o.ramp * 1e6 * i / std::max(1, o.sessions))));
    v1::CreateSessionRequest req;
    req.set_fps(o.fps);
    req.set_seed(i + 1);
    req.set_frames_per_message(o.frames_per_message);
    req.set_mode(o.mode == "tokens" ? v1::MODE_TOKENS : v1::MODE_AUTO_RANDOM);
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    v1::CreateSessionResponse resp;
    grpc::Status s = f->stub(i)->CreateSession(&ctx, req, &resp);
    if (!s.ok()) {
      if (f->first_error.empty()) f->first_error = s.error_message();
      ++f->create_failures;
      continue;
    }
    if (o.mode == "tokens") PushRunTokens(o, i, resp, f->stub(i));
    f->ids.push_back(resp.session_id());
    f->readers.push_back(
        std::make_unique<Reader>(f->stub(i), resp.session_id(), from, until, o.fps));
  }
}

// Every `reload_every` seconds until Stop(): republish the newest checkpoint
// of the model as a new version and ask the server to reload.
class Reloader {
 public:
  Reloader(const Options& o, const std::shared_ptr<grpc::Channel>& channel)
      : o_(o), admin_(v1::AdminService::NewStub(channel)) {
    if (!o.reload_root.empty()) thread_ = std::thread([this] { Loop(); });
  }
  void Stop() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  int reloads = 0, failures = 0;

 private:
  void Loop() {
    // Publishing stands in for a trainer, which would not run at the
    // clients' priority: the readers' lateness should show the server's
    // reload cost, not this thread's copy and fsync.
    (void)setpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)), 10);
    const auto every = std::chrono::milliseconds(static_cast<int64_t>(o_.reload_every * 1000));
    auto next = Clock::now() + every;
    while (!stop_) {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
      if (Clock::now() < next) continue;
      next += every;
      absl::StatusOr<LoadedCheckpoint> c = ReadLatestVersion(o_.reload_root, o_.reload_model);
      if (!c.ok() || !PublishVersion(o_.reload_root, o_.reload_model, 0, c->checkpoint).ok()) {
        ++failures;
        continue;
      }
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
      v1::ReloadRequest req;
      req.set_model(o_.reload_model);
      v1::ReloadResponse resp;
      grpc::Status s = admin_->Reload(&ctx, req, &resp);
      if (s.ok() && resp.results_size() > 0 && resp.results(0).outcome() == "loaded") {
        ++reloads;
      } else {
        ++failures;
      }
    }
  }
  const Options& o_;
  std::unique_ptr<v1::AdminService::Stub> admin_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

struct Tally {
  std::vector<double> lateness;
  int64_t frames = 0, gaps = 0;
  int broken = 0;
};

// Cancels every stream, waits for it, and closes the sessions.
Tally Finish(Fleet* f) {
  for (auto& r : f->readers) r->Cancel();
  Tally t;
  for (auto& r : f->readers) {
    r->Wait();
    t.frames += r->frames_;
    t.gaps += r->gaps_;
    t.lateness.insert(t.lateness.end(), r->lateness_.begin(), r->lateness_.end());
    if (!r->status_.ok() && r->status_.error_code() != grpc::StatusCode::CANCELLED) ++t.broken;
  }
  for (size_t i = 0; i < f->ids.size(); ++i) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::CloseSessionRequest req;
    req.set_session_id(f->ids[i]);
    v1::CloseSessionResponse resp;
    (void)f->stub(i)->CloseSession(&ctx, req, &resp);
  }
  return t;
}

// --crowd: C crowds of N characters, one stream each, for the same window.
int RunCrowds(const Options& o) {
  Fleet fleet;
  Connect(o, &fleet);
  const auto start = Clock::now();
  std::atomic<Clock::rep> from_ticks{std::numeric_limits<Clock::rep>::max()};
  std::atomic<Clock::rep> until_ticks{std::numeric_limits<Clock::rep>::max()};
  std::vector<std::unique_ptr<CrowdReader>> readers;
  std::vector<std::string> ids;
  int failures = 0;
  std::string first_error;
  for (int i = 0; i < o.crowds; ++i) {
    std::this_thread::sleep_until(start + std::chrono::microseconds(static_cast<int64_t>(
                                              o.ramp * 1e6 * i / std::max(1, o.crowds))));
    v1::CreateCrowdRequest req;
    req.mutable_defaults()->set_fps(o.fps);
    req.mutable_defaults()->set_seed(static_cast<uint64_t>(i) + 1);
    req.mutable_defaults()->set_mode(o.mode == "tokens" ? v1::MODE_TOKENS : v1::MODE_AUTO_RANDOM);
    req.set_count(static_cast<uint32_t>(o.characters));
    req.set_encoding(o.quantize ? v1::CROWD_ENCODING_UINT16 : v1::CROWD_ENCODING_FLOAT);
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    v1::CreateCrowdResponse resp;
    grpc::Status s = fleet.stub(i)->CreateCrowd(&ctx, req, &resp);
    if (!s.ok()) {
      if (first_error.empty()) first_error = s.error_message();
      ++failures;
      continue;
    }
    ids.push_back(resp.crowd_id());
    readers.push_back(std::make_unique<CrowdReader>(fleet.stub(i), resp.crowd_id(), &from_ticks,
                                                    &until_ticks, o.fps, Clock::now()));
  }
  const auto measure_from =
      std::max(start + std::chrono::milliseconds(static_cast<int64_t>(o.ramp * 1000) + 500),
               Clock::now() + std::chrono::milliseconds(500));
  const auto end = measure_from + std::chrono::milliseconds(static_cast<int64_t>(o.seconds * 1000));
  until_ticks.store(end.time_since_epoch().count());
  from_ticks.store(measure_from.time_since_epoch().count());
  std::this_thread::sleep_until(measure_from);
  const double cpu0 = CpuSeconds(o.server_pid);
  std::this_thread::sleep_until(end);
  const double cpu1 = CpuSeconds(o.server_pid);
  for (auto& r : readers) r->Cancel();
  int64_t frames = 0, gaps = 0;
  int broken = 0;
  std::vector<std::pair<double, uint32_t>> late;
  for (auto& r : readers) {
    r->Wait();
    frames += r->frames_;
    gaps += r->gaps_;
    late.insert(late.end(), r->lateness_.begin(), r->lateness_.end());
    if (!r->status_.ok() && r->status_.error_code() != grpc::StatusCode::CANCELLED) ++broken;
  }
  for (size_t i = 0; i < ids.size(); ++i) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::CloseCrowdRequest req;
    req.set_crowd_id(ids[i]);
    v1::CloseCrowdResponse resp;
    (void)fleet.stub(i)->CloseCrowd(&ctx, req, &resp);
  }
  const double expected = static_cast<double>(readers.size()) * o.characters * o.fps * o.seconds;
  const double p50 = WeightedPercentile(late, 0.5) * 1e3;
  const double p99 = WeightedPercentile(late, 0.99) * 1e3;
  const double mx = late.empty() ? 0 : late.back().first * 1e3;  // sorted by WeightedPercentile
  const double cpu = cpu0 >= 0 && cpu1 >= 0 ? cpu1 - cpu0 : -1;
  std::printf(
      "crowds=%zu characters=%d sessions=%zu fps=%.0f seconds=%.1f mode=%s quantize=%d "
      "frames=%lld expected=%.0f (%.1f%%) gaps=%lld broken=%d create_failures=%d lateness_ms "
      "p50=%.2f p99=%.2f max=%.2f server_cpu_s=%.2f server_cpu_us_per_frame=%.2f\n",
      readers.size(), o.characters, readers.size() * static_cast<size_t>(o.characters), o.fps,
      o.seconds, o.mode.c_str(), o.quantize ? 1 : 0, static_cast<long long>(frames), expected,
      100.0 * frames / std::max(1.0, expected), static_cast<long long>(gaps), broken, failures, p50,
      p99, mx, cpu, cpu >= 0 && frames > 0 ? cpu / frames * 1e6 : -1.0);
  if (!first_error.empty())
    std::fprintf(stderr, "first CreateCrowd error: %s\n", first_error.c_str());
  return 0;
}

int Run(const Options& o) {
  if (o.crowd) return RunCrowds(o);
  Fleet fleet;
  Connect(o, &fleet);
  const auto start = Clock::now();
  // The window opens 0.5 s after the ramp — or after the last session was
  // created, if creating them took longer (an overloaded server): frames
  // counted before every session exists would not be comparable.
  auto measure_from = start + std::chrono::milliseconds(static_cast<int64_t>(o.ramp * 1000) + 500);
  std::atomic<Clock::rep> from_ticks{std::numeric_limits<Clock::rep>::max()};
  std::atomic<Clock::rep> until_ticks{std::numeric_limits<Clock::rep>::max()};
  CreateSessions(o, start, &from_ticks, &until_ticks, &fleet);
  const double ramp_overrun_s = std::max(
      0.0,
      std::chrono::duration<double>(Clock::now() + std::chrono::milliseconds(500) - measure_from)
          .count());
  measure_from = std::max(measure_from, Clock::now() + std::chrono::milliseconds(500));
  const auto end = measure_from + std::chrono::milliseconds(static_cast<int64_t>(o.seconds * 1000));
  until_ticks.store(end.time_since_epoch().count());
  from_ticks.store(measure_from.time_since_epoch().count());
  std::this_thread::sleep_until(measure_from);
  const double cpu0 = CpuSeconds(o.server_pid);
  Reloader reloader(o, grpc::CreateChannel(o.admin_server, grpc::InsecureChannelCredentials()));
  std::this_thread::sleep_until(end);
  const double cpu1 = CpuSeconds(o.server_pid);
  reloader.Stop();
  Tally t = Finish(&fleet);
  const double expected = static_cast<double>(fleet.readers.size()) * o.fps * o.seconds;
  const double p50 = Percentile(t.lateness, 0.5) * 1e3, p99 = Percentile(t.lateness, 0.99) * 1e3;
  const double mx =
      t.lateness.empty() ? 0 : *std::max_element(t.lateness.begin(), t.lateness.end()) * 1e3;
  const double cpu = cpu0 >= 0 && cpu1 >= 0 ? cpu1 - cpu0 : -1;
  std::printf(
      "sessions=%zu fps=%.0f frames_per_message=%d seconds=%.1f mode=%s frames=%lld expected=%.0f "
      "(%.1f%%) gaps=%lld "
      "broken=%d create_failures=%d lateness_ms p50=%.2f p99=%.2f max=%.2f server_cpu_s=%.2f "
      "server_cpu_us_per_frame=%.2f reloads=%d reload_failures=%d ramp_overrun_s=%.2f\n",
      fleet.readers.size(), o.fps, o.frames_per_message, o.seconds, o.mode.c_str(),
      static_cast<long long>(t.frames), expected, 100.0 * t.frames / std::max(1.0, expected),
      static_cast<long long>(t.gaps), t.broken, fleet.create_failures, p50, p99, mx, cpu,
      cpu >= 0 && t.frames > 0 ? cpu / t.frames * 1e6 : -1.0, reloader.reloads, reloader.failures,
      ramp_overrun_s);
  if (!fleet.first_error.empty())
    std::fprintf(stderr, "first CreateSession error: %s\n", fleet.first_error.c_str());
  return 0;
}

absl::StatusOr<Options> OptionsFromFlags() {
  Options o;
  o.server = absl::GetFlag(FLAGS_server);
  o.sessions = absl::GetFlag(FLAGS_sessions);
  o.fps = absl::GetFlag(FLAGS_fps);
  o.seconds = absl::GetFlag(FLAGS_seconds);
  o.ramp = absl::GetFlag(FLAGS_ramp);
  o.mode = absl::GetFlag(FLAGS_mode);
  o.server_pid = absl::GetFlag(FLAGS_server_pid);
  o.reload_root = absl::GetFlag(FLAGS_reload_root);
  o.reload_model = absl::GetFlag(FLAGS_reload_model);
  o.reload_every = absl::GetFlag(FLAGS_reload_every);
  o.admin_server = absl::GetFlag(FLAGS_admin_server);
  o.channels = absl::GetFlag(FLAGS_channels);
  o.frames_per_message = absl::GetFlag(FLAGS_frames_per_message);
  o.crowd = absl::GetFlag(FLAGS_crowd);
  o.crowds = absl::GetFlag(FLAGS_crowds);
  o.characters = absl::GetFlag(FLAGS_characters);
  o.quantize = absl::GetFlag(FLAGS_quantize);
  if (o.crowds < 1 || o.characters < 1)
    return absl::InvalidArgumentError("need --crowds >= 1 and --characters >= 1");
  if (absl::Status s = CheckChoice("mode", o.mode, {"random", "tokens"}); !s.ok()) return s;
  if (o.sessions < 1 || !(o.fps > 0) || !(o.seconds > 0) || o.seconds > 600 || o.channels < 1 ||
      !(o.ramp >= 0) || o.frames_per_message < 1 || o.frames_per_message > 8 ||
      !(o.reload_every > 0)) {
    return absl::InvalidArgumentError(
        "need --sessions >= 1, --fps > 0, 0 < --seconds <= 600, --channels >= 1, --ramp >= 0, "
        "--frames_per_message 1..8, --reload_every > 0");
  }
  if (!o.reload_root.empty() && o.reload_model.empty()) {
    return absl::InvalidArgumentError("--reload_root needs --reload_model");
  }
  if (o.server.rfind("127.", 0) != 0 && o.server.rfind("localhost", 0) != 0 &&
      o.server.rfind("[::1]", 0) != 0) {
    return absl::InvalidArgumentError("loopback targets only (127.0.0.0/8, localhost, [::1])");
  }
  return o;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl = undriven::ParseCommandLineOrExit(
      argc, argv, "undriven-load: a load generator for the motion service (loopback only).");
  absl::StatusOr<undriven::Options> o = undriven::OptionsFromFlags();
  if (!o.ok()) return undriven::ExitCode("undriven-load", o.status());
  if (!cl.positional.empty()) {
    return undriven::ExitCode(
        "undriven-load", absl::InvalidArgumentError("unexpected argument " + cl.positional[0]));
  }
  return undriven::Run(*o);
}
