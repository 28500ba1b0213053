#include "client/web_bridge.h"

#include <civetweb.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "engine/data/body_features.h"
#include "engine/data/body_kinematics.h"

namespace undriven {
namespace {

std::string JsonString(absl::string_view s) {
  std::string out = "\"";
  for (unsigned char c : s) {
    if (c == '"' || c == '\\') {
      out.push_back('\\');
      out.push_back(static_cast<char>(c));
    } else if (c < 0x20) {
      absl::StrAppendFormat(&out, "\\u%04x", c);
    } else {
      out.push_back(static_cast<char>(c));
    }
  }
  out.push_back('"');
  return out;
}

// JSON has no NaN or infinity; the service never sends them, but a page must
// not be handed unparseable text if it ever did.
void AppendNumber(double v, std::string* out) {
  if (!std::isfinite(v)) v = 0;
  absl::StrAppendFormat(out, "%.5g", v);
}

std::optional<v1::Mode> ModeFromName(absl::string_view name) {
  if (name == "random") return v1::MODE_AUTO_RANDOM;
  if (name == "autoregressive" || name == "ar") return v1::MODE_AUTO_AUTOREGRESSIVE;
  if (name == "default" || name.empty()) return v1::MODE_UNSPECIFIED;
  return std::nullopt;
}

const char* ModeName(v1::Mode m) {
  return m == v1::MODE_AUTO_RANDOM           ? "random"
         : m == v1::MODE_AUTO_AUTOREGRESSIVE ? "autoregressive"
                                             : "default";
}

std::string QueryVar(const char* query, const char* name) {
  if (query == nullptr) return "";
  char buf[256];
  const int n = mg_get_var(query, std::strlen(query), name, buf, sizeof(buf));
  return n < 0 ? "" : std::string(buf, n);
}

}  // namespace

struct WebBridge::Page {
  mg_connection* conn = nullptr;
  std::string peer;  // address:port of the browser
  std::string model;
  v1::Mode mode = v1::MODE_UNSPECIFIED;
  uint64_t seed = 0;
  std::atomic<bool> closing{false};
  std::atomic<int> switch_to{-1};  // a v1::Mode to start a new session in
  std::mutex mu;
  std::string session_id;  // guarded by mu
  std::thread worker;

  // One message to the page; false once the page is gone.
  bool Send(const std::string& json) {
    mg_lock_connection(conn);
    const int n = mg_websocket_write(conn, MG_WEBSOCKET_OPCODE_TEXT, json.data(), json.size());
    mg_unlock_connection(conn);
    return n > 0;
  }
  void SendError(absl::string_view message) {
    Send(absl::StrCat("{\"type\":\"error\",\"message\":", JsonString(message), "}"));
  }
};

absl::StatusOr<std::unique_ptr<WebBridge>> WebBridge::Start(MotionClient* client,
                                                            const WebBridgeOptions& options) {
  const std::string index = options.document_root + "/index.html";
  if (std::FILE* f = std::fopen(index.c_str(), "r"); f != nullptr) {
    std::fclose(f);
  } else {
    return absl::FailedPreconditionError(
        absl::StrCat("web root '", options.document_root,
                     "' has no index.html (client/web/build.sh builds the page)"));
  }
  if (options.port < 0 || options.port > 65535)
    return absl::InvalidArgumentError(absl::StrCat("bad port ", options.port));
  mg_init_library(0);
  std::unique_ptr<WebBridge> b(new WebBridge(client, options));
  const std::string ports = absl::StrCat(options.host, ":", options.port);
  const std::string threads = absl::StrCat(options.max_pages + 4);
  const char* opts[] = {"listening_ports",
                        ports.c_str(),
                        "document_root",
                        options.document_root.c_str(),
                        "num_threads",
                        threads.c_str(),
                        "enable_directory_listing",
                        "no",
                        nullptr};
  mg_callbacks callbacks{};
  b->ctx_ = mg_start(&callbacks, b.get(), opts);
  if (b->ctx_ == nullptr) {
    return absl::UnavailableError(absl::StrCat("cannot listen on ", ports, " (in use?)"));
  }
  mg_set_websocket_handler(b->ctx_, "/ws", &WebBridge::OnConnect, &WebBridge::OnReady,
                           &WebBridge::OnData, &WebBridge::OnClose, b.get());
  mg_server_port sp[4];
  const int n = mg_get_server_ports(b->ctx_, 4, sp);
  b->port_ = n > 0 ? sp[0].port : options.port;
  return b;
}

WebBridge::~WebBridge() {
  // mg_stop closes every connection; OnClose ends each page's session.
  if (ctx_ != nullptr) mg_stop(ctx_);
}

int WebBridge::OnConnect(const mg_connection*, void*) { return 0; }

void WebBridge::OnReady(mg_connection* conn, void* self_ptr) {
  WebBridge* self = static_cast<WebBridge*>(self_ptr);
  auto* page = new Page;
  page->conn = conn;
  mg_set_user_connection_data(conn, page);
  const mg_request_info* ri = mg_get_request_info(conn);
  page->peer = absl::StrCat(ri->remote_addr, ":", ri->remote_port);
  const char* query = ri->query_string;
  page->model = QueryVar(query, "model");
  if (page->model.empty()) page->model = "face";
  const std::string mode_name = QueryVar(query, "mode");
  const std::string seed = QueryVar(query, "seed");
  std::optional<v1::Mode> mode = ModeFromName(mode_name);
  if (!mode.has_value()) {
    page->SendError(
        absl::StrCat("unknown mode '", mode_name, "': random, autoregressive or default"));
    return;
  }
  page->mode = *mode;
  if (!seed.empty() && !absl::SimpleAtoi(seed, &page->seed)) {
    page->SendError(absl::StrCat("bad seed '", seed, "': a non-negative integer"));
    return;
  }
  if (self->pages_.fetch_add(1) >= self->options_.max_pages) {
    self->pages_.fetch_sub(1);
    page->SendError(absl::StrCat("this bridge shows at most ", self->options_.max_pages,
                                 " pages at once; close one"));
    return;
  }
  page->worker = std::thread([self, page] { self->RunPage(page); });
}

int WebBridge::OnData(mg_connection* conn, int bits, char* data, size_t len, void* self_ptr) {
  WebBridge* self = static_cast<WebBridge*>(self_ptr);
  const int opcode = bits & 0xf;
  if (opcode == MG_WEBSOCKET_OPCODE_CONNECTION_CLOSE) return 0;
  if (opcode != MG_WEBSOCKET_OPCODE_TEXT) return 1;
  auto* page = static_cast<Page*>(mg_get_user_connection_data(conn));
  if (page == nullptr || !page->worker.joinable()) return 1;
  const std::string text(data, len);
  std::vector<std::string> w = absl::StrSplit(text, ' ', absl::SkipEmpty());
  if (w.size() == 3 && w[0] == "push") {
    int token = 0, frames = 0;
    if (!absl::SimpleAtoi(w[1], &token) || !absl::SimpleAtoi(w[2], &frames)) {
      page->SendError(absl::StrCat("bad push '", text, "': push TOKEN FRAMES"));
      return 1;
    }
    std::string id;
    {
      std::lock_guard<std::mutex> l(page->mu);
      id = page->session_id;
    }
    if (id.empty()) {
      page->SendError("no session yet");
      return 1;
    }
    absl::StatusOr<int64_t> q = self->client_->PushTokens(id, {{token, frames}}, true);
    if (q.ok()) {
      page->Send(absl::StrCat("{\"type\":\"pushed\",\"queued\":", *q, "}"));
    } else {
      page->SendError(q.status().message());
    }
  } else if (w.size() == 2 && w[0] == "mode") {
    std::optional<v1::Mode> mode = ModeFromName(w[1]);
    if (!mode.has_value()) {
      page->SendError(absl::StrCat("unknown mode '", w[1], "': random, autoregressive or default"));
    } else {
      page->switch_to = *mode;
    }
  } else {
    page->SendError(
        absl::StrCat("unknown command '", text.substr(0, 80), "': push TOKEN FRAMES or mode NAME"));
  }
  return 1;
}

void WebBridge::OnClose(const mg_connection* conn, void* self_ptr) {
  WebBridge* self = static_cast<WebBridge*>(self_ptr);
  auto* page = static_cast<Page*>(mg_get_user_connection_data(conn));
  if (page == nullptr) return;
  page->closing = true;
  if (page->worker.joinable()) {
    page->worker.join();
    self->pages_.fetch_sub(1);
  }
  delete page;
}

void WebBridge::RunPage(Page* page) {
  v1::Mode mode = page->mode;
  std::optional<BodyKinematics> kin;
  std::vector<Eigen::Matrix3d> rot;
  std::vector<Eigen::Vector3d> pos;
  while (!page->closing) {
    v1::CreateSessionRequest req;
    req.set_model(page->model);
    req.set_mode(v1::MODE_TOKENS);
    req.set_fallback_mode(mode);
    req.set_seed(page->seed);
    absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(req);
    if (!s.ok()) {
      page->SendError(absl::StrCat("cannot open a session on model '", page->model,
                                   "': ", s.status().message()));
      return;
    }
    const v1::StreamHeader& h = s->header();
    std::string json =
        absl::StrCat("{\"type\":\"header\",\"session\":", JsonString(s->session_id()),
                     ",\"model\":", JsonString(h.model_name()), ",\"version\":", h.model_version(),
                     ",\"kind\":", JsonString(h.kind()), ",\"fps\":", h.fps(),
                     ",\"codebook\":", h.codebook_size(), ",\"mode\":", JsonString(ModeName(mode)),
                     // A string: a 64-bit seed is past what a JavaScript number holds exactly.
                     ",\"seed\":", JsonString(absl::StrCat(h.seed())), ",\"names\":[");
    for (int i = 0; i < h.feature_names_size(); ++i)
      absl::StrAppend(&json, i ? "," : "", JsonString(h.feature_names(i)));
    json += "]";
    if (h.kind() == "body" && !kin.has_value()) {
      absl::StatusOr<v1::ModelInfo> info = client_->GetModelInfo(page->model);
      if (!info.ok()) {
        page->SendError(absl::StrCat("model info: ", info.status().message()));
        (void)client_->CloseSession(s->session_id());
        return;
      }
      FeatureSpec spec;
      spec.kind = MotionKind::kBody;
      spec.fps = h.fps();
      spec.names.assign(h.feature_names().begin(), h.feature_names().end());
      spec.bvh_hierarchy = info->bvh_hierarchy();
      spec.motion_root = info->motion_root();
      absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
      if (!rig.ok() || rig->dim() != h.dim()) {
        page->SendError(absl::StrCat("model '", page->model, "' has no usable rig: ",
                                     rig.ok() ? "dimension mismatch" : rig.status().message()));
        (void)client_->CloseSession(s->session_id());
        return;
      }
      kin.emplace(*std::move(rig));
    }
    if (kin.has_value()) {
      const BvhSkeleton& sk = kin->rig().skeleton;
      json += ",\"joints\":[";
      for (size_t j = 0; j < sk.joints.size(); ++j)
        absl::StrAppend(&json, j ? "," : "", JsonString(sk.joints[j].name));
      // Bones from the motion root down: joints above it (a static
      // joint_Root at the origin) are not where the character is.
      json += "],\"parents\":[";
      const int root = kin->rig().motion_root;
      for (size_t j = 0; j < sk.joints.size(); ++j) {
        int up = static_cast<int>(j);
        while (up >= 0 && up != root) up = sk.joints[up].parent;
        const bool below = up == root && static_cast<int>(j) != root;
        absl::StrAppend(&json, j ? "," : "", below ? sk.joints[j].parent : -1);
      }
      json += "]";
    }
    json += "}";
    {
      std::lock_guard<std::mutex> l(page->mu);
      page->session_id = s->session_id();
    }
    std::fprintf(stderr, "web: page %s: session %s (model %s v%lld, %s)\n", page->peer.c_str(),
                 s->session_id().c_str(), h.model_name().c_str(),
                 static_cast<long long>(h.model_version()), ModeName(mode));
    if (!page->Send(json)) page->closing = true;
    const int dim = h.dim();
    absl::Status st = client_->Subscribe(s->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
      if (page->closing || page->switch_to.load() >= 0) return false;
      const int n = ch.time_codes_size();
      std::string m =
          absl::StrCat("{\"type\":\"frames\",\"seq\":", ch.first_sequence(), ",\"tokens\":[");
      for (int i = 0; i < ch.tokens_size(); ++i) absl::StrAppend(&m, i ? "," : "", ch.tokens(i));
      m += kin.has_value() ? "],\"positions\":[" : "],\"values\":[";
      for (int i = 0; i < n; ++i) {
        const float* x = ch.values().data() + static_cast<size_t>(i) * dim;
        m += i ? ",[" : "[";
        if (kin.has_value()) {
          kin->Pose(x, &rot, &pos);
          for (size_t j = 0; j < pos.size(); ++j) {
            for (int a = 0; a < 3; ++a) {
              if (j || a) m.push_back(',');
              AppendNumber(pos[j][a], &m);
            }
          }
        } else {
          for (int k = 0; k < dim; ++k) {
            if (k) m.push_back(',');
            AppendNumber(x[k], &m);
          }
        }
        m += "]";
      }
      m += "]}";
      if (!page->Send(m)) {
        page->closing = true;
        return false;
      }
      frames_sent_ += n;
      return true;
    });
    (void)client_->CloseSession(s->session_id());
    {
      std::lock_guard<std::mutex> l(page->mu);
      page->session_id.clear();
    }
    std::fprintf(stderr, "web: page %s: session %s closed%s\n", page->peer.c_str(),
                 s->session_id().c_str(),
                 page->closing                 ? " (page gone)"
                 : page->switch_to.load() >= 0 ? " (new mode)"
                                               : "");
    const int next = page->switch_to.exchange(-1);
    if (page->closing) return;
    if (next >= 0) {
      mode = static_cast<v1::Mode>(next);
      continue;
    }
    page->Send(absl::StrCat("{\"type\":\"status\",\"code\":", static_cast<int>(st.code()),
                            ",\"message\":", JsonString(st.message()), "}"));
    return;
  }
}

}  // namespace undriven
