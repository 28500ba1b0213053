// undriven: command-line client for the motion service.
//
//   undriven info    [--server=localhost:50051] [--model=NAME]
//   undriven stream  [--mode=random|ar|tokens] [--seconds=5] [--fps=0] [--seed=1] [--unpaced] [--uniform]
//                    [--frames_per_message=1] [--tokens="3:20,7:40"] [--format=terminal|csv|bvh|livelink] [--out=FILE]
//   undriven push    --session=ID (--tokens="3:20,7:40" | --file=F) [--replace]
//   undriven drive   [--seconds=10]   (reads "token frames" lines from stdin)
//   undriven reload  [--model=NAME]
//
// `stream` creates a session, prints or records its frames for --seconds of
// motion and closes it; --format=bvh / livelink write a file Blender or
// Unreal opens (through the engine's exporters).
#include <cstdio>
#include <iostream>
#include <map>
#include <string>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/client.h"
#include "engine/data/body_features.h"
#include "engine/data/face_features.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

struct Args {
  std::string cmd;
  std::map<std::string, std::string> kv;
  std::string Get(const std::string& k, const std::string& def) const {
    auto it = kv.find(k);
    return it == kv.end() ? def : it->second;
  }
  double Num(const std::string& k, double def) const {
    double v;
    return absl::SimpleAtod(Get(k, ""), &v) ? v : def;
  }
};

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "undriven: %s: %s\n", absl::StatusCodeToString(s.code()).c_str(), std::string(s.message()).c_str());
  return 1;
}

FeatureSpec SpecFromInfo(const v1::ModelInfo& info, double fps) {
  FeatureSpec spec;
  spec.kind = info.kind() == "body" ? MotionKind::kBody : MotionKind::kFace;
  spec.fps = fps;
  spec.names.assign(info.feature_names().begin(), info.feature_names().end());
  spec.bvh_hierarchy = info.bvh_hierarchy();
  spec.motion_root = info.motion_root();
  return spec;
}

absl::Status WriteOutput(const std::string& format, const std::string& path, const FeatureSpec& spec,
                         const Eigen::MatrixXf& frames) {
  std::string text;
  if (format == "csv") {
    for (size_t i = 0; i < spec.names.size(); ++i) absl::StrAppend(&text, i ? "," : "", spec.names[i]);
    text += "\n";
    for (int t = 0; t < frames.cols(); ++t) {
      for (int c = 0; c < frames.rows(); ++c) absl::StrAppendFormat(&text, c ? ",%.6g" : "%.6g", frames(c, t));
      text += "\n";
    }
  } else if (format == "livelink") {
    if (spec.kind != MotionKind::kFace) return absl::InvalidArgumentError("--format=livelink needs a face model");
    text = FaceFramesToCsv(spec, frames);
  } else if (format == "bvh") {
    if (spec.kind != MotionKind::kBody) return absl::InvalidArgumentError("--format=bvh needs a body model");
    absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
    if (!rig.ok()) return rig.status();
    text = WriteBvh(BodyFramesToBvh(*rig, frames.cast<double>(), spec.fps));
  } else {
    return absl::InvalidArgumentError(absl::StrCat("unknown --format '", format, "'"));
  }
  return WriteFileAtomic(path, text);
}

void PrintChunk(const v1::FrameChunk& ch, const std::vector<std::string>& names, int dim) {
  const int n = ch.time_codes_size();
  for (int i = 0; i < n; ++i) {
    const float* v = ch.values().data() + static_cast<size_t>(i) * dim;
    // The three largest channels: what the character is doing most.
    int top[3] = {0, 0, 0};
    for (int c = 0; c < dim; ++c) {
      for (int k = 0; k < 3; ++k) {
        if (v[c] > v[top[k]] || top[k] == c) {
          for (int j = 2; j > k; --j) top[j] = top[j - 1];
          top[k] = c;
          break;
        }
      }
    }
    std::printf("#%-6llu t=%7.3fs token %3d v%lld |", static_cast<unsigned long long>(ch.first_sequence() + i),
                ch.time_codes(i), ch.tokens(i), static_cast<long long>(ch.model_version()));
    for (int k = 0; k < 3 && k < dim; ++k) std::printf(" %s=%.3f", names[top[k]].c_str(), v[top[k]]);
    std::printf("\n");
  }
  std::fflush(stdout);
}

int Stream(MotionClient& client, const Args& a) {
  v1::CreateSessionRequest req;
  req.set_model(a.Get("model", ""));
  const std::string mode = a.Get("mode", "random");
  req.set_mode(mode == "ar" ? v1::MODE_AUTO_AUTOREGRESSIVE : mode == "tokens" ? v1::MODE_TOKENS : v1::MODE_AUTO_RANDOM);
  req.set_fps(a.Num("fps", 0));
  req.set_seed(static_cast<uint64_t>(a.Num("seed", 1)));
  req.set_unpaced(a.kv.count("unpaced") > 0);
  req.set_frames_per_message(static_cast<uint32_t>(a.Num("frames_per_message", 1)));
  req.set_data_frequency_tokens(a.kv.count("uniform") == 0);  // the better default for idle motion
  absl::StatusOr<v1::CreateSessionResponse> s = client.CreateSession(req);
  if (!s.ok()) return Fail(s.status());
  const v1::StreamHeader& h = s->header();
  if (a.kv.count("tokens")) {
    absl::StatusOr<std::vector<std::pair<int, int>>> segs = ParseSegments(a.Get("tokens", ""));
    if (!segs.ok()) return Fail(segs.status());
    absl::StatusOr<int64_t> q = client.PushTokens(s->session_id(), *segs, false);
    if (!q.ok()) return Fail(q.status());
  }
  const int64_t want = static_cast<int64_t>(a.Num("seconds", 5) * h.fps());
  const std::string format = a.Get("format", "terminal");
  std::vector<std::string> names(h.feature_names().begin(), h.feature_names().end());
  std::fprintf(stderr, "session %s: model %s v%lld, %d features at %.0f fps, %s; %lld frames\n",
               s->session_id().c_str(), h.model_name().c_str(), static_cast<long long>(h.model_version()), h.dim(),
               h.fps(), mode.c_str(), static_cast<long long>(want));
  Eigen::MatrixXf frames(h.dim(), want);
  int64_t got = 0;
  absl::Status st = client.Subscribe(s->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
    if (format == "terminal") PrintChunk(ch, names, h.dim());
    for (int i = 0; i < ch.time_codes_size() && got < want; ++i, ++got) {
      frames.col(got) = Eigen::Map<const Eigen::VectorXf>(ch.values().data() + static_cast<size_t>(i) * h.dim(), h.dim());
    }
    return got < want;
  });
  (void)client.CloseSession(s->session_id());
  if (!st.ok() && st.code() != absl::StatusCode::kCancelled) return Fail(st);
  if (format != "terminal") {
    absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(h.model_name());
    if (!info.ok()) return Fail(info.status());
    const std::string out = a.Get("out", "");
    if (out.empty()) return Fail(absl::InvalidArgumentError("--out is required with --format"));
    if (absl::Status w = WriteOutput(format, out, SpecFromInfo(*info, h.fps()), frames.leftCols(got)); !w.ok()) {
      return Fail(w);
    }
    std::fprintf(stderr, "wrote %lld frames to %s\n", static_cast<long long>(got), out.c_str());
  }
  return 0;
}

int Drive(MotionClient& client, const Args& a) {
  v1::CreateSessionRequest req;
  req.set_model(a.Get("model", ""));
  req.set_mode(v1::MODE_TOKENS);
  req.set_seed(static_cast<uint64_t>(a.Num("seed", 1)));
  std::unique_ptr<MotionClient::Drive> d = client.StartDrive(req);
  std::thread reader([&] {
    v1::FrameStreamMessage m;
    std::vector<std::string> names;
    int dim = 0;
    while (d->Read(&m)) {
      if (m.has_header()) {
        names.assign(m.header().feature_names().begin(), m.header().feature_names().end());
        dim = m.header().dim();
        std::fprintf(stderr, "driving session %s; type 'token frames' lines, EOF to stop\n", m.header().session_id().c_str());
      } else if (m.has_chunk() && dim > 0) {
        PrintChunk(m.chunk(), names, dim);
      } else if (m.has_status()) {
        std::fprintf(stderr, "session ended: %s\n", m.status().message().c_str());
      }
    }
  });
  std::string line;
  while (std::getline(std::cin, line)) {
    int t, f;
    if (std::sscanf(line.c_str(), "%d %d", &t, &f) == 2) {
      d->Push({{t, f}}, false);
    } else if (!line.empty()) {
      std::fprintf(stderr, "want 'token frames'\n");
    }
  }
  absl::Status s = d->Finish();
  reader.join();
  return s.ok() || s.code() == absl::StatusCode::kCancelled ? 0 : Fail(s);
}

int Main(int argc, char** argv) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    std::string s = argv[i];
    if (s.rfind("--", 0) == 0) {
      size_t eq = s.find('=');
      a.kv[s.substr(2, eq == std::string::npos ? std::string::npos : eq - 2)] =
          eq == std::string::npos ? "" : s.substr(eq + 1);
    } else if (a.cmd.empty()) {
      a.cmd = s;
    }
  }
  auto channel = grpc::CreateChannel(a.Get("server", "localhost:50051"), grpc::InsecureChannelCredentials());
  MotionClient client(channel);
  if (a.cmd == "info") {
    absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(a.Get("model", ""));
    if (!info.ok()) return Fail(info.status());
    std::printf("model %s version %lld: %s, %d features at %.0f fps, %d tokens, window %d, token prior: %s\n",
                info->name().c_str(), static_cast<long long>(info->version()), info->kind().c_str(), info->dim(),
                info->fps(), info->codebook_size(), info->window(), info->has_token_prior() ? "yes" : "no");
    return 0;
  }
  if (a.cmd == "stream") return Stream(client, a);
  if (a.cmd == "drive") return Drive(client, a);
  if (a.cmd == "push") {
    std::string text = a.Get("tokens", "");
    if (a.kv.count("file")) {
      absl::StatusOr<std::string> f = ReadFile(a.Get("file", ""));
      if (!f.ok()) return Fail(f.status());
      text = *f;
    }
    absl::StatusOr<std::vector<std::pair<int, int>>> segs = ParseSegments(text);
    if (!segs.ok()) return Fail(segs.status());
    absl::StatusOr<int64_t> q = client.PushTokens(a.Get("session", ""), *segs, a.kv.count("replace") > 0);
    if (!q.ok()) return Fail(q.status());
    std::printf("queued frames: %lld\n", static_cast<long long>(*q));
    return 0;
  }
  if (a.cmd == "reload") {
    absl::StatusOr<v1::ReloadResponse> r = client.Reload(a.Get("model", ""));
    if (!r.ok()) return Fail(r.status());
    for (const auto& x : r->results()) {
      std::printf("%s: version %lld (%s)\n", x.model().c_str(), static_cast<long long>(x.version()), x.outcome().c_str());
    }
    return 0;
  }
  std::fputs("usage: undriven info|stream|push|drive|reload [--server=host:port] [flags]; see client/cli_main.cc\n", stderr);
  return 2;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) { return undriven::Main(argc, argv); }
