// undriven-bare-server: the transport floor for the load benchmarks.
//
// Speaks the same MotionService (CreateSession, Subscribe, CloseSession) with
// the same messages, the same callback API, pacing thread and one-write-in-
// flight discipline as undriven-server, but has no engine: each frame is a
// fixed vector of `--dim` floats. What undriven-server costs above this is the
// engine's cost. Honours CreateSessionRequest.frames_per_message as the
// server does (frames made n - 1 ahead, written n at a time).
//
//   undriven-bare-server --port=50052 --dim=61 --fps=30
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "engine/util/command_line.h"
#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"

ABSL_FLAG(int, port, 50052, "port on 127.0.0.1 (0 picks a free one)");
ABSL_FLAG(int, dim, 61, "floats per frame");
ABSL_FLAG(double, fps, 30, "default frame rate (a request's fps wins)");
ABSL_FLAG(int, pace_us, 500, "period of the pacing thread, microseconds");

namespace undriven {
namespace {

using undriven::v1::FrameStreamMessage;
using Clock = std::chrono::steady_clock;

class BareStream;

struct BareSession {
  std::string id;
  double fps;
  Clock::time_point start;
  uint64_t next = 0;    // next frame to make
  uint64_t queued = 0;  // frames made but not yet written
  uint64_t group = 1;   // frames_per_message: made group - 1 ahead, written group at a time
  BareStream* stream = nullptr;
};

class BareService;

class BareStream : public grpc::ServerWriteReactor<FrameStreamMessage> {
 public:
  BareStream(BareService* svc, std::shared_ptr<BareSession> s, int dim);
  void Ready();  // REQUIRES: service mutex held
  void OnWriteDone(bool ok) override;
  void OnCancel() override;
  void OnDone() override;

 private:
  void WriteNextLocked();
  BareService* svc_;
  std::shared_ptr<BareSession> s_;
  int dim_;
  FrameStreamMessage msg_;
  bool in_flight_ = false, finished_ = false;
};

class BareService final : public undriven::v1::MotionService::CallbackService {
 public:
  BareService(int dim, double fps, int pace_us) : dim_(dim), fps_(fps), pace_us_(pace_us) {
    pacer_ = std::thread([this] { Pace(); });
  }
  ~BareService() override {
    stop_ = true;
    pacer_.join();
  }
  grpc::ServerUnaryReactor* CreateSession(grpc::CallbackServerContext* ctx,
                                          const v1::CreateSessionRequest* req,
                                          v1::CreateSessionResponse* resp) override {
    auto s = std::make_shared<BareSession>();
    s->fps = req->fps() > 0 ? req->fps() : fps_;
    s->start = Clock::now();
    s->group = std::max<uint64_t>(1, std::min<uint64_t>(req->frames_per_message(), 8));
    {
      std::lock_guard<std::mutex> l(mu);
      s->id = absl::StrCat("bare", next_id_++);
      sessions_[s->id] = s;
    }
    resp->set_session_id(s->id);
    auto* h = resp->mutable_header();
    h->set_session_id(s->id);
    h->set_dim(dim_);
    h->set_fps(s->fps);
    for (int i = 0; i < dim_; ++i) h->add_feature_names(absl::StrCat("f", i));
    auto* r = ctx->DefaultReactor();
    r->Finish(grpc::Status::OK);
    return r;
  }
  grpc::ServerWriteReactor<FrameStreamMessage>* Subscribe(
      grpc::CallbackServerContext*, const v1::SubscribeRequest* req) override {
    std::shared_ptr<BareSession> s;
    {
      std::lock_guard<std::mutex> l(mu);
      auto it = sessions_.find(req->session_id());
      if (it != sessions_.end()) s = it->second;
    }
    return new BareStream(this, s, dim_);
  }
  grpc::ServerUnaryReactor* CloseSession(grpc::CallbackServerContext* ctx,
                                         const v1::CloseSessionRequest* req,
                                         v1::CloseSessionResponse*) override {
    {
      std::lock_guard<std::mutex> l(mu);
      sessions_.erase(req->session_id());
    }
    auto* r = ctx->DefaultReactor();
    r->Finish(grpc::Status::OK);
    return r;
  }
  void Detach(BareSession* s) {
    std::lock_guard<std::mutex> l(mu);
    s->stream = nullptr;
    sessions_.erase(s->id);
  }
  const float* values() const { return values_.data(); }

  std::mutex mu;

 private:
  // One pacing thread, like the engine's: every due frame of every session.
  void Pace() {
    values_.assign(dim_, 0.5f);
    while (!stop_) {
      auto now = Clock::now();
      {
        std::lock_guard<std::mutex> l(mu);
        for (auto& [id, s] : sessions_) {
          const double elapsed = std::chrono::duration<double>(now - s->start).count();
          const double lead = static_cast<double>(s->group - 1) / s->fps;
          while (static_cast<double>(s->next) / s->fps <= elapsed + lead && s->queued < 64) {
            ++s->next;
            ++s->queued;
          }
          if (s->stream) s->stream->Ready();
        }
      }
      std::this_thread::sleep_for(std::chrono::microseconds(pace_us_));
    }
  }

  int dim_;
  double fps_;
  int pace_us_;
  std::map<std::string, std::shared_ptr<BareSession>> sessions_;
  uint64_t next_id_ = 1;
  std::vector<float> values_;
  std::atomic<bool> stop_{false};
  std::thread pacer_;
};

BareStream::BareStream(BareService* svc, std::shared_ptr<BareSession> s, int dim)
    : svc_(svc), s_(std::move(s)), dim_(dim) {
  if (!s_) {
    Finish(grpc::Status(grpc::StatusCode::NOT_FOUND, "no session"));
    finished_ = true;
    return;
  }
  std::lock_guard<std::mutex> l(svc_->mu);
  msg_.mutable_header()->set_session_id(s_->id);
  in_flight_ = true;
  StartWrite(&msg_);
  s_->stream = this;
}

void BareStream::Ready() {
  if (!in_flight_) WriteNextLocked();
}

void BareStream::WriteNextLocked() {
  if (finished_ || in_flight_ || s_->queued < s_->group) return;
  msg_.Clear();
  auto* ch = msg_.mutable_chunk();
  const uint64_t n = std::min<uint64_t>(s_->queued, 32);
  const uint64_t first = s_->next - s_->queued;
  ch->set_first_sequence(first);
  ch->set_model_version(1);
  for (uint64_t i = 0; i < n; ++i) {
    ch->add_time_codes(static_cast<double>(first + i) / s_->fps);
    ch->add_tokens(0);
    for (int k = 0; k < dim_; ++k) ch->add_values(svc_->values()[k]);
  }
  s_->queued -= n;
  in_flight_ = true;
  StartWrite(&msg_);
}

void BareStream::OnWriteDone(bool ok) {
  std::lock_guard<std::mutex> l(svc_->mu);
  in_flight_ = false;
  if (!ok) {
    if (!finished_) {
      finished_ = true;
      Finish(grpc::Status::CANCELLED);
    }
    return;
  }
  WriteNextLocked();
}

void BareStream::OnCancel() {
  std::lock_guard<std::mutex> l(svc_->mu);
  if (!finished_) {
    finished_ = true;
    Finish(grpc::Status::CANCELLED);
  }
}

void BareStream::OnDone() {
  if (s_) svc_->Detach(s_.get());
  delete this;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl = undriven::ParseCommandLineOrExit(
      argc, argv,
      "undriven-bare-server: the transport floor (MotionService without an engine) on 127.0.0.1.");
  const int port = absl::GetFlag(FLAGS_port), dim = absl::GetFlag(FLAGS_dim),
            pace_us = absl::GetFlag(FLAGS_pace_us);
  const double fps = absl::GetFlag(FLAGS_fps);
  if (!cl.positional.empty() || port < 0 || port > 65535 || dim < 1 || pace_us < 1 || !(fps > 0)) {
    return undriven::ExitCode(
        "undriven-bare-server",
        absl::InvalidArgumentError("need --port 0..65535, --dim >= 1, --fps > 0, --pace_us >= 1 "
                                   "and no arguments"));
  }
  sigset_t sigs;
  sigemptyset(&sigs);
  sigaddset(&sigs, SIGTERM);
  sigaddset(&sigs, SIGINT);
  pthread_sigmask(SIG_BLOCK, &sigs, nullptr);
  undriven::BareService svc(dim, fps, pace_us);
  grpc::ServerBuilder b;
  int bound = 0;
  b.AddListeningPort(absl::StrCat("127.0.0.1:", port), grpc::InsecureServerCredentials(), &bound);
  b.RegisterService(&svc);
  auto server = b.BuildAndStart();
  if (!server) return 1;
  std::printf("listening on port %d\n", bound);
  std::fflush(stdout);
  int sig;
  sigwait(&sigs, &sig);
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  return 0;
}
