// `undriven livelink`, `vmc` and `web`: sessions as avatar apps receive them.
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "client/cli/cli.h"
#include "client/client.h"
#include "client/livelink_udp.h"
#include "client/osc.h"
#include "client/vmc.h"
#include "client/vmc_body.h"
#include "client/web_bridge.h"
#include "engine/data/body_features.h"
#include "engine/util/command_line.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

// Makes the datagrams of one frame (raw values in header order).
using DatagramFn = std::function<absl::Status(const float* values, uint64_t sequence,
                                              double seconds, std::vector<std::string>* out)>;

// Called once the session exists (its id and header), before frames flow.
using SessionFn = std::function<void(const std::string& session, const v1::StreamHeader&)>;

// The bridges' loop: a real-time session whose frames become UDP datagrams
// for an app, as they arrive. `seconds` <= 0: until interrupted. `check`
// runs on the header before the first frame (e.g. "is this a face?").
absl::Status StreamToUdp(MotionClient& client, const StreamOptions& o_in, double seconds,
                         const std::string& bridge, const std::string& to,
                         const std::function<absl::Status(const v1::StreamHeader&)>& check,
                         const DatagramFn& make, const SessionFn& started = nullptr) {
  absl::StatusOr<UdpSender> udp = UdpSender::Open(to);
  if (!udp.ok()) return absl::InvalidArgumentError(absl::StrCat("--to: ", udp.status().message()));
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(o_in.model);
  if (!info.ok()) return FromServer(info.status());
  StreamOptions o = o_in;
  if (absl::Status c = CheckAgainstModel(*info, &o); !c.ok()) return c;
  v1::CreateSessionRequest req;
  SetTokenSource(o, &req);
  // Bridges that take tokens while they stream (vmc --listen) need a token
  // session; the chosen mode is what it idles in.
  if (started && o.mode != v1::MODE_TOKENS) {
    req.set_mode(v1::MODE_TOKENS);
    req.set_fallback_mode(o.mode);
  }
  absl::StatusOr<v1::CreateSessionResponse> s = client.CreateSession(req);
  if (!s.ok()) return FromServer(s.status());
  const v1::StreamHeader& h = s->header();
  if (absl::Status c = check(h); !c.ok()) {
    (void)client.CloseSession(s->session_id());
    return absl::InvalidArgumentError(absl::StrCat("model ", h.model_name(), ": ", c.message()));
  }
  const double fps = h.fps();
  const int64_t want = seconds > 0 ? static_cast<int64_t>(seconds * fps + 0.5) : -1;
  std::fprintf(stderr, "%s: session %s (model %s v%lld, %.0f fps, %s, %s) -> %s%s\n",
               bridge.c_str(), s->session_id().c_str(), h.model_name().c_str(),
               static_cast<long long>(h.model_version()), fps, TokensName(h),
               SeedNote(h.seed(), o.seed != 0).c_str(), to.c_str(),
               want < 0 ? "; Ctrl-C to stop" : "");
  if (started) started(s->session_id(), h);
  int64_t sent = 0;
  absl::Status error;
  std::vector<std::string> datagrams;
  absl::Status st = client.Subscribe(s->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
    if (Interrupted()) return false;
    for (int i = 0; i < ch.time_codes_size() && (want < 0 || sent < want); ++i) {
      datagrams.clear();
      error = make(ch.values().data() + static_cast<size_t>(i) * h.dim(), ch.first_sequence() + i,
                   ch.time_codes(i), &datagrams);
      for (const std::string& d : datagrams) {
        if (!error.ok()) break;
        error = udp->Send(d);
      }
      if (!error.ok()) return false;
      if (++sent % static_cast<int64_t>(std::max(1.0, fps * 10)) == 0)
        std::fprintf(stderr, "%s: %lld frames sent\n", bridge.c_str(),
                     static_cast<long long>(sent));
    }
    return want < 0 || sent < want;
  });
  (void)client.CloseSession(s->session_id());
  if (!error.ok()) return error;
  if (Interrupted()) {
    SayInterrupted(bridge.c_str(), sent, "frames sent");
    return absl::OkStatus();
  }
  if (!st.ok() && st.code() != absl::StatusCode::kCancelled) return FromServer(st);
  std::fprintf(stderr, "%s: %lld frames sent\n", bridge.c_str(), static_cast<long long>(sent));
  return absl::OkStatus();
}

std::string ToOr(const char* fallback) {
  const std::string to = absl::GetFlag(FLAGS_to);
  return to.empty() ? fallback : to;
}

void FollowTracker(MotionClient& client, const v1::StreamHeader& h, const std::string& session,
                   UdpReceiver* rx, double hold, const std::atomic<bool>* stop) {
  absl::StatusOr<VmcTrackerInput> in = VmcTrackerInput::Create(
      std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()));
  if (!in.ok()) {
    std::fprintf(stderr, "vmc: cannot follow a tracker: %s\n", in.status().ToString().c_str());
    return;
  }
  const int hold_frames = std::max(1, static_cast<int>(hold * h.fps() + 0.5));
  std::vector<int> channels;
  if (const std::string globs = absl::GetFlag(FLAGS_follow_channels); !globs.empty()) {
    absl::StatusOr<std::vector<int>> m =
        MatchChannels("follow_channels", globs,
                      std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()),
                      h.model_name());
    if (!m.ok()) {
      std::fprintf(stderr, "vmc: %s\n", m.status().ToString().c_str());
      return;
    }
    channels = *std::move(m);
  }
  std::string datagram;
  int64_t bad = 0, followed = 0;
  absl::Time last = absl::InfinitePast();
  absl::Time pushed_at = absl::InfinitePast();
  int pushed_token = -1;
  int64_t pushes = 0;
  bool following = false;
  while (!stop->load()) {
    if (!rx->Receive(100, &datagram)) {
      if (following && absl::Now() - last > absl::Seconds(hold)) {
        following = false;
        std::fprintf(stderr, "vmc: tracker quiet; idling (%lld frames followed, %lld pushes)\n",
                     static_cast<long long>(followed), static_cast<long long>(pushes));
        pushed_token = -1;  // the next tracker frame pushes at once
      }
      continue;
    }
    absl::StatusOr<std::vector<OscReceived>> msgs = DecodeOscPacket(datagram);
    if (!msgs.ok()) {
      if (bad++ < 5)
        std::fprintf(stderr, "vmc: ignored a datagram: %s\n", msgs.status().ToString().c_str());
      continue;
    }
    bool complete = false;
    for (const OscReceived& m : *msgs) complete = in->Add(m) || complete;
    if (!complete) continue;
    if (!channels.empty()) {
      // --follow_channels: only those are the tracker's, as "now" samples;
      // the rest of the face stays generated around them.
      v1::PushChannelsRequest req;
      req.set_session_id(session);
      req.set_hold_seconds(hold);
      for (int c : channels) {
        req.add_channels(h.feature_names(c));
        req.add_values(in->frame()[static_cast<size_t>(c)]);
      }
      if (absl::StatusOr<int> p = client.PushChannels(req); !p.ok()) {
        std::fprintf(stderr, "vmc: driving the tracker's channels: %s\n",
                     FromServer(p.status()).ToString().c_str());
        continue;
      }
      if (!following) {
        std::fprintf(stderr, "vmc: following the tracker's %zu channels\n", channels.size());
        following = true;
      }
      ++followed;
      last = absl::Now();
      continue;
    }
    absl::StatusOr<std::vector<int>> tokens = client.EncodeFrames(h.model_name(), in->frame());
    if (!tokens.ok() || tokens->empty()) {
      std::fprintf(stderr, "vmc: encoding the tracker's frame: %s\n",
                   tokens.ok() ? "no token" : tokens.status().ToString().c_str());
      continue;
    }
    // A push only when the token changes, or when the held one is half
    // played out (a tracker holding still keeps it going): one RPC per
    // tracker frame (the encode), not two.
    const absl::Time now = absl::Now();
    if (tokens->front() != pushed_token || now - pushed_at > absl::Seconds(hold / 2)) {
      absl::StatusOr<int64_t> q =
          client.PushTokens(session, {{tokens->front(), hold_frames}}, true);
      if (!q.ok()) {
        std::fprintf(stderr, "vmc: pushing the tracker's token: %s\n",
                     q.status().ToString().c_str());
        continue;
      }
      pushed_token = tokens->front();
      pushed_at = now;
      ++pushes;
    }
    if (!following) {
      std::fprintf(stderr, "vmc: following the tracker (token %d)\n", tokens->front());
      following = true;
    }
    if (++followed % 100 == 0) {
      std::fprintf(stderr, "vmc: %lld tracker frames followed (token %d)\n",
                   static_cast<long long>(followed), tokens->front());
    }
    last = absl::Now();
  }
}

}  // namespace

// `undriven livelink`: one Live Link Face datagram per frame.
absl::Status LiveLink(MotionClient& client, const StreamOptions& o, double seconds) {
  LiveLinkFaceFrame f;
  f.subject = absl::GetFlag(FLAGS_subject);
  f.device_id = absl::GetFlag(FLAGS_device_id);
  if (f.device_id.empty()) {
    f.device_id = DefaultLiveLinkDeviceId(f.subject);
  } else if (!IsUuidShaped(f.device_id)) {
    std::fprintf(stderr,
                 "livelink: note: --device_id '%s' is not a 36-character UUID as the app sends; "
                 "Unreal takes it, receivers such as PyLiveLinkFace do not\n",
                 f.device_id.c_str());
  }
  if (absl::StatusOr<std::string> probe = EncodeLiveLinkFacePacket(f); !probe.ok())
    return probe.status();
  std::array<int, kLiveLinkFaceValues> map{};
  auto check = [&](const v1::StreamHeader& h) {
    absl::StatusOr<std::array<int, kLiveLinkFaceValues>> m = LiveLinkFaceMapping(
        std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()));
    if (!m.ok()) return m.status();
    map = *m;
    // Integer rates as n/1, others in thousandths.
    const double fps = h.fps();
    const bool whole = fps == static_cast<int32_t>(fps);
    f.fps_numerator = whole ? static_cast<int32_t>(fps) : static_cast<int32_t>(fps * 1000 + 0.5);
    f.fps_denominator = whole ? 1 : 1000;
    return absl::OkStatus();
  };
  auto make = [&](const float* v, uint64_t seq, double, std::vector<std::string>* out) {
    for (int k = 0; k < kLiveLinkFaceValues; ++k) f.values[k] = map[k] < 0 ? 0 : v[map[k]];
    f.frame = static_cast<int32_t>(seq & 0x7fffffff);
    absl::StatusOr<std::string> packet = EncodeLiveLinkFacePacket(f);
    if (!packet.ok()) return packet.status();
    out->push_back(*std::move(packet));
    return absl::OkStatus();
  };
  return StreamToUdp(client, o, seconds, absl::StrCat("livelink (subject '", f.subject, "')"),
                     ToOr("127.0.0.1:11111"), check, make);
}

// `undriven vmc`: a VMC Performer; one OSC bundle per frame (or single
// messages with --no_bundle).
absl::Status Vmc(MotionClient& client, const StreamOptions& o, double seconds) {
  const std::string names = absl::GetFlag(FLAGS_blend_names);
  if (absl::Status s = CheckChoice("blend_names", names, {"arkit", "vrm0"}); !s.ok()) return s;
  const bool bundle = !absl::GetFlag(FLAGS_no_bundle);
  std::optional<VmcFaceMapper> mapper;
  std::optional<VmcBodyMapper> body;
  auto check = [&](const v1::StreamHeader& h) -> absl::Status {
    if (h.kind() == "body") {
      // Bodies: humanoid bones through the rig's mapping file.
      const std::string path = absl::GetFlag(FLAGS_vmc_map);
      absl::StatusOr<std::string> text = ReadFile(path);
      if (!text.ok()) return text.status();
      absl::StatusOr<VmcBodyMapping> map = VmcBodyMapping::Parse(*text, path);
      if (!map.ok()) return map.status();
      absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(h.model_name());
      if (!info.ok()) return FromServer(info.status());
      absl::StatusOr<BodyRig> rig = BodyRigFromSpec(SpecFromInfo(*info, h.fps()));
      if (!rig.ok()) return rig.status();
      absl::StatusOr<VmcBodyMapper> m = VmcBodyMapper::Create(*rig, *map, h.fps());
      if (!m.ok())
        return absl::InvalidArgumentError(absl::StrCat(path, ": ", m.status().message()));
      body = *std::move(m);
      return absl::OkStatus();
    }
    absl::StatusOr<VmcFaceMapper> m = VmcFaceMapper::Create(
        std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()),
        names == "vrm0" ? VmcBlendNames::kVrm0 : VmcBlendNames::kArkit);
    if (!m.ok()) return m.status();
    mapper = *std::move(m);
    return absl::OkStatus();
  };
  auto make = [&](const float* v, uint64_t, double t, std::vector<std::string>* out) {
    std::vector<std::string> messages;
    for (const OscMessage& m : body ? body->Frame(v, t) : mapper->Frame(v, t))
      messages.push_back(m.Encode());
    if (bundle) {
      out->push_back(EncodeOscBundle(messages, kOscImmediately));
    } else {
      *out = std::move(messages);
    }
    return absl::OkStatus();
  };
  const std::string listen = absl::GetFlag(FLAGS_listen);
  if (listen.empty()) {
    return StreamToUdp(client, o, seconds, "vmc", ToOr("127.0.0.1:39539"), check, make);
  }
  // Assistant: a tracker's VMC frames on --listen become the session's
  // tokens; when it goes quiet the session idles in --mode on its own.
  const std::string at = listen.find(':') == std::string::npos ? "127.0.0.1:" + listen : listen;
  absl::StatusOr<UdpReceiver> rx = UdpReceiver::Open(at);
  if (!rx.ok())
    return absl::InvalidArgumentError(absl::StrCat("--listen: ", rx.status().message()));
  std::atomic<bool> stop{false};
  std::thread follower;
  auto started = [&](const std::string& session, const v1::StreamHeader& h) {
    follower = std::thread([&, session, h] {
      FollowTracker(client, h, session, &*rx, absl::GetFlag(FLAGS_hold_seconds), &stop);
    });
  };
  std::fprintf(stderr, "vmc: listening for a tracker's VMC on %s (port %d)\n", at.c_str(),
               rx->port());
  absl::Status st =
      StreamToUdp(client, o, seconds, "vmc", ToOr("127.0.0.1:39539"), check, make, started);
  stop = true;
  if (follower.joinable()) follower.join();
  return st;
}

// `undriven web`: serves the page and bridges its WebSockets to sessions
// until SIGINT / SIGTERM (or --seconds, when given).
absl::Status Web(MotionClient& client, double seconds) {
  // Block the stop signals before civetweb starts its threads, so that only
  // sigtimedwait below sees them.
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGINT);
  sigaddset(&stop, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop, nullptr);
  WebBridgeOptions o;
  o.host = absl::GetFlag(FLAGS_web_host);
  o.port = absl::GetFlag(FLAGS_port);
  o.document_root = absl::GetFlag(FLAGS_web_root);
  o.allowed_origins = absl::GetFlag(FLAGS_allow_origin);
  // Bodies drive the page's character through the VMC bridge's retargeting.
  if (const std::string map = absl::GetFlag(FLAGS_vmc_map); !map.empty()) {
    absl::StatusOr<std::string> text = ReadFile(map);
    if (!text.ok()) return text.status();
    o.vmc_map_text = *std::move(text);
    o.vmc_map_source = map;
  }
  if (const std::string a = absl::GetFlag(FLAGS_avatar); !a.empty()) o.avatars.push_back(a);
  if (const std::string dir = absl::GetFlag(FLAGS_avatar_dir); !dir.empty()) {
    std::error_code ec;
    std::vector<std::string> found;
    for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
      const std::string ext = absl::AsciiStrToLower(e.path().extension().string());
      if (e.is_regular_file() && (ext == ".vrm" || ext == ".glb")) found.push_back(e.path());
    }
    if (ec) {
      return absl::NotFoundError(
          absl::StrCat("--avatar_dir '", dir, "' cannot be read: ", ec.message()));
    }
    if (found.empty()) {
      return absl::NotFoundError(absl::StrCat("--avatar_dir '", dir, "' has no .vrm file"));
    }
    std::sort(found.begin(), found.end());
    o.avatars.insert(o.avatars.end(), found.begin(), found.end());
  }
  absl::StatusOr<std::unique_ptr<WebBridge>> bridge = WebBridge::Start(&client, o);
  if (!bridge.ok()) return bridge.status();
  // The page opens a body and a face session on one character unless told
  // otherwise (?model=face, ?model=body).
  const std::string model = absl::GetFlag(FLAGS_model);
  std::fprintf(stderr, "web: http://%s:%d/%s (server %s)%s\n", o.host.c_str(), (*bridge)->port(),
               model.empty() ? "" : absl::StrCat("?model=", model).c_str(),
               absl::GetFlag(FLAGS_server).c_str(), seconds > 0 ? "" : "; Ctrl-C to stop");
  const absl::Time end = absl::Now() + absl::Seconds(seconds > 0 ? seconds : 1e9);
  for (;;) {
    const absl::Duration left = end - absl::Now();
    if (left <= absl::ZeroDuration()) break;
    const absl::Duration wait = std::min(left, absl::Seconds(10));
    timespec ts = absl::ToTimespec(wait);
    const int sig = sigtimedwait(&stop, nullptr, &ts);
    if (sig == SIGINT || sig == SIGTERM) break;
    std::fprintf(stderr, "web: %d pages open, %lld frames sent\n", (*bridge)->pages(),
                 static_cast<long long>((*bridge)->frames_sent()));
  }
  std::fprintf(stderr, "web: stopping; %lld frames sent\n",
               static_cast<long long>((*bridge)->frames_sent()));
  return absl::OkStatus();
}

}  // namespace undriven
