#include "client/resume.h"

#include <algorithm>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace undriven {
namespace {

std::string RandomKey() {
  std::random_device rd;
  std::string key;
  for (int i = 0; i < 4; ++i) absl::StrAppendFormat(&key, "%08x", rd());
  return key;
}

// Breaks worth resuming: the replica or the path to it went away. Anything
// else (NOT_FOUND, INVALID_ARGUMENT, PERMISSION_DENIED...) is the answer.
// CANCELLED counts: Run returns before asking when this client stopped the
// stream itself, so a CANCELLED here came from a replica shutting down its
// calls (relayed by the proxy as a cancelled stream).
bool IsBreak(const absl::Status& s) {
  return s.code() == absl::StatusCode::kUnavailable || s.code() == absl::StatusCode::kInternal ||
         s.code() == absl::StatusCode::kCancelled ||
         s.code() == absl::StatusCode::kDeadlineExceeded ||
         (s.code() == absl::StatusCode::kUnknown &&
          s.message() == "stream ended without a status message");
}

}  // namespace

ResumableSession::ResumableSession(MotionClient* client, v1::CreateSessionRequest request,
                                   Options options)
    : client_(client),
      request_(std::move(request)),
      options_(std::move(options)),
      key_(RandomKey()) {}

MotionClient ResumableSession::Routed(int attempt) const {
  return client_->WithRoutingKey(attempt == 0 ? key_ : absl::StrCat(key_, ".", attempt));
}

absl::StatusOr<std::unique_ptr<ResumableSession>> ResumableSession::Create(
    MotionClient* client, const v1::CreateSessionRequest& request, Options options) {
  std::unique_ptr<ResumableSession> s(new ResumableSession(client, request, std::move(options)));
  MotionClient routed = s->Routed(0);
  absl::StatusOr<v1::CreateSessionResponse> r = routed.CreateSession(request);
  if (!r.ok()) return r.status();
  s->header_ = r->header();
  // Seed 0 asked the server for one: resumes derive theirs from it.
  if (request.seed() == 0) s->request_.set_seed(r->header().seed());
  s->request_.clear_initial_tokens();
  s->dim_ = r->header().dim();
  s->fps_ = r->header().fps() > 0 ? r->header().fps() : 30;
  s->next_sequence_ = request.first_sequence();
  absl::StatusOr<v1::ModelInfo> info = routed.GetModelInfo(r->header().model_name());
  s->window_ = info.ok() ? info->window() : 0;  // 0: resume without initial frames
  absl::MutexLock l(&s->mu_);
  s->session_ = r->session_id();
  // Tokens asked for at creation are queued like pushed ones.
  for (const v1::TokenSegment& seg : request.initial_tokens())
    s->queued_.emplace_back(seg.token(), seg.frames());
  return s;
}

std::string ResumableSession::session_id() const {
  absl::MutexLock l(&mu_);
  return session_;
}

int ResumableSession::resumes() const {
  absl::MutexLock l(&mu_);
  return resumes_;
}

absl::StatusOr<int64_t> ResumableSession::PushTokens(
    const std::vector<std::pair<int, int>>& segments, bool replace) {
  std::string id;
  int attempt;
  {
    absl::MutexLock l(&mu_);
    id = session_;
    attempt = attempt_;
  }
  absl::StatusOr<int64_t> q = Routed(attempt).PushTokens(id, segments, replace);
  if (!q.ok()) return q;
  absl::MutexLock l(&mu_);
  if (replace) queued_.clear();
  for (const auto& seg : segments) queued_.push_back(seg);
  return q;
}

absl::StatusOr<uint64_t> ResumableSession::Close() {
  std::string id;
  int attempt;
  {
    absl::MutexLock l(&mu_);
    id = session_;
    attempt = attempt_;
  }
  return Routed(attempt).CloseSession(id);
}

absl::Status ResumableSession::Recreate(const absl::Status& cause, ResumeEvent* event) {
  v1::CreateSessionRequest req = request_;
  req.set_first_sequence(next_sequence_);
  req.set_seed(request_.seed() ^ (next_sequence_ * 0x9E3779B97F4A7C15ull));
  req.clear_initial_frames();
  for (const std::vector<float>& f : last_frames_)
    for (float v : f) req.add_initial_frames(v);
  std::vector<std::pair<int, int>> queued;
  int attempt;
  {
    absl::MutexLock l(&mu_);
    event->old_session = session_;
    queued.assign(queued_.begin(), queued_.end());
    attempt = attempt_;
  }
  // Nothing pushed is pending: the session was on its own tokens. Finish the
  // token it was on (a fresh session would start a random one mid-motion),
  // then its own mode takes over again as the fallback.
  if (queued.empty() && last_token_ >= 0) {
    const int clip = request_.clip_frames() > 0 ? request_.clip_frames() : 20;
    queued.emplace_back(last_token_, std::max(1, clip - run_length_));
    if (request_.mode() != v1::MODE_TOKENS) {
      req.set_fallback_mode(request_.mode());
      req.set_mode(v1::MODE_TOKENS);
    }
  }
  // What was still queued plays from the new session's first frame.
  req.clear_initial_tokens();
  for (const auto& [token, frames] : queued) {
    v1::TokenSegment* seg = req.add_initial_tokens();
    seg->set_token(token);
    seg->set_frames(frames);
  }
  event->cause = cause;
  const absl::Time deadline = absl::Now() + options_.give_up;
  absl::Duration backoff = absl::Milliseconds(50);
  absl::Status last = cause;
  while (absl::Now() < deadline) {
    ++attempt;
    ++event->attempts;
    // A replica on its way out may hold a call rather than refuse it: ask
    // briefly, then ask another.
    MotionClient routed = Routed(attempt).WithDeadline(absl::Seconds(1));
    absl::StatusOr<v1::CreateSessionResponse> r = routed.CreateSession(req);
    if (r.ok()) {
      absl::MutexLock l(&mu_);
      session_ = r->session_id();
      attempt_ = attempt;
      ++resumes_;
      event->new_session = r->session_id();
      return absl::OkStatus();
    }
    last = r.status();
    if (!IsBreak(last)) return last;
    absl::SleepFor(backoff);
    backoff = std::min(backoff * 2, absl::Seconds(1));
  }
  return absl::Status(last.code(),
                      absl::StrCat("could not resume the session within ",
                                   absl::FormatDuration(options_.give_up), ": ", last.message()));
}

absl::Status ResumableSession::Run(const MotionClient::ChunkFn& on_chunk) {
  ResumeEvent pending;
  absl::Time last_frame_at = absl::Now();
  for (;;) {
    bool stopped = false;
    std::string id;
    int attempt;
    {
      absl::MutexLock l(&mu_);
      id = session_;
      attempt = attempt_;
    }
    v1::FrameChunk out;
    absl::Status malformed;
    absl::Status st = Routed(attempt).Subscribe(id, nullptr, [&](const v1::FrameChunk& ch) {
      const int n = ch.time_codes_size();
      if (n == 0) return true;
      if (ch.values_size() != static_cast<int64_t>(n) * dim_) {
        malformed = absl::DataLossError(
            absl::StrCat("session ", id, ": a chunk of ", n, " frames carries ", ch.values_size(),
                         " values, not ", static_cast<int64_t>(n) * dim_, " (dim ", dim_, ")"));
        return false;
      }
      // Frames before next_sequence_ were already delivered: drop them.
      const uint64_t first = ch.first_sequence();
      const int skip = first < next_sequence_
                           ? static_cast<int>(std::min<uint64_t>(next_sequence_ - first, n))
                           : 0;
      if (skip == n) return true;
      if (first_after_resume_) {
        first_after_resume_ = false;
        pending.next_sequence = first + skip;
        pending.without_frames = absl::Now() - last_frame_at;
        if (options_.on_resume) options_.on_resume(pending);
        time_offset_ = last_time_ < 0 ? 0 : last_time_ + 1.0 / fps_ - ch.time_codes(skip);
      }
      // The common case (nothing to drop, time codes already continuous)
      // hands the server's chunk on as it is; otherwise a copy, re-timed.
      const bool as_is = skip == 0 && time_offset_ == 0.0 && ch.tokens_size() == n;
      if (!as_is) {
        out.Clear();
        out.set_first_sequence(first + skip);
        out.set_model_version(ch.model_version());
      }
      for (int i = skip; i < n; ++i) {
        const int token = i < ch.tokens_size() ? ch.tokens(i) : -1;
        run_length_ = token == last_token_ ? run_length_ + 1 : 1;
        last_token_ = token;
        const float* v = ch.values().data() + static_cast<size_t>(i) * dim_;
        if (!as_is) {
          out.add_time_codes(ch.time_codes(i) + time_offset_);
          out.add_tokens(token);
          out.mutable_values()->Add(v, v + dim_);
        }
        if (window_ > 0) {
          // The last window of frames; once full, each new frame reuses the
          // oldest one's buffer.
          std::vector<float> frame;
          if (static_cast<int>(last_frames_.size()) >= window_) {
            frame = std::move(last_frames_.front());
            last_frames_.pop_front();
          }
          frame.assign(v, v + dim_);
          last_frames_.push_back(std::move(frame));
        }
      }
      const v1::FrameChunk& delivered = as_is ? ch : out;
      {
        absl::MutexLock l(&mu_);
        for (int i = skip; i < n && !queued_.empty(); ++i) {
          if (--queued_.front().second <= 0) queued_.pop_front();
        }
      }
      next_sequence_ = first + n;
      last_time_ = delivered.time_codes(delivered.time_codes_size() - 1);
      last_frame_at = absl::Now();
      if (!on_chunk(delivered)) {
        stopped = true;
        return false;
      }
      return true;
    });
    if (!malformed.ok()) return malformed;
    if (stopped) return absl::CancelledError("stopped by the client");
    if (!options_.resume || !IsBreak(st)) return st;
    pending = ResumeEvent{};
    if (absl::Status r = Recreate(st, &pending); !r.ok()) return r;
    first_after_resume_ = true;
  }
}

}  // namespace undriven
