// `undriven stream`, `follow`, `drive` and `push`.
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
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
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/mutex.h"
#include "client/cli/cli.h"
#include "client/client.h"
#include "client/resume.h"
#include "client/terminal_view.h"

namespace undriven {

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

namespace {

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

}  // namespace

absl::Status Stream(MotionClient& client, StreamOptions o, const FollowPlan* follow,
                    const v1::ModelInfo* known) {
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

}  // namespace undriven
