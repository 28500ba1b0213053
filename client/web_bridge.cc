#include "client/web_bridge.h"

#include <civetweb.h>
#include <sys/stat.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "client/vmc.h"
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

// Unity's frame (left-handed, the VMC bridge's) to glTF's (right-handed):
// X mirrored. A rotation about axis a by angle t becomes one about
// (a.x, -a.y, -a.z) by t.
void AppendGltfQuaternion(const std::array<float, 4>& q, std::string* out) {
  AppendNumber(q[0], out);
  out->push_back(',');
  AppendNumber(-q[1], out);
  out->push_back(',');
  AppendNumber(-q[2], out);
  out->push_back(',');
  AppendNumber(q[3], out);
}
void AppendGltfPosition(const std::array<float, 3>& p, std::string* out) {
  AppendNumber(-p[0], out);
  out->push_back(',');
  AppendNumber(p[1], out);
  out->push_back(',');
  AppendNumber(p[2], out);
}

std::string FileName(const std::string& path) {
  const size_t slash = path.rfind('/');
  return slash == std::string::npos ? path : path.substr(slash + 1);
}

// The page's modes: the CLI's names but "tokens" (a page's session always
// takes pushed tokens, with its mode as the fallback).
std::optional<v1::Mode> PageMode(absl::string_view name) {
  std::optional<v1::Mode> m = ModeFromName(name);
  if (m == v1::MODE_TOKENS) return std::nullopt;
  return m;
}

std::string QueryVar(const char* query, const char* name) {
  if (query == nullptr) return "";
  char buf[256];
  const int n = mg_get_var(query, std::strlen(query), name, buf, sizeof(buf));
  return n < 0 ? "" : std::string(buf, n);
}

}  // namespace

bool WebOriginAllowed(const char* origin, const char* host,
                      const std::vector<std::string>& allowed) {
  if (origin == nullptr) return true;  // not a browser
  const std::string o(origin);
  for (const std::string& a : allowed) {
    if (a == "*" || a == o) return true;
  }
  if (host == nullptr || *host == '\0') return false;
  return o == absl::StrCat("http://", host) || o == absl::StrCat("https://", host);
}

bool WebPathServable(const std::string& document_root, const std::string& uri) {
  if (uri.empty() || uri[0] != '/' || uri.find('\0') != std::string::npos) return false;
  std::string path = uri;
  if (path.back() == '/') path += "index.html";
  std::string at = document_root;
  for (absl::string_view part : absl::StrSplit(path, '/', absl::SkipEmpty())) {
    if (part.empty() || part[0] == '.' || part.find('\\') != absl::string_view::npos) return false;
    at += "/";
    at.append(part.data(), part.size());
    struct stat st;
    if (lstat(at.c_str(), &st) != 0 || S_ISLNK(st.st_mode)) return false;
  }
  const size_t slash = path.rfind('/');
  const std::string name = path.substr(slash + 1);
  if (name == "LICENSE") return true;
  const size_t dot = name.rfind('.');
  if (dot == std::string::npos) return false;
  static const char* kKinds[] = {"html", "js",   "mjs", "css",  "json", "map",  "png",
                                 "jpg",  "jpeg", "svg", "ico",  "webp", "wasm", "vrm",
                                 "glb",  "gltf", "bin", "ktx2", "txt",  "woff", "woff2"};
  const std::string ext = absl::AsciiStrToLower(name.substr(dot + 1));
  for (const char* k : kKinds) {
    if (ext == k) return true;
  }
  return false;
}

struct WebBridge::Page {
  mg_connection* conn = nullptr;
  std::string peer;  // address:port of the browser
  std::string model;
  v1::Mode mode = v1::MODE_UNSPECIFIED;
  std::string action, style;  // the session's labels (?action=, ?style=)
  uint64_t seed = 0;
  std::atomic<bool> closing{false};
  std::atomic<int> switch_to{-1};  // a v1::Mode to start a new session in
  std::mutex mu;
  std::string session_id;  // guarded by mu
  std::thread worker;

  // The session the page drives; "" (and the page told so) before there is one.
  std::string SessionId() {
    std::string id;
    {
      std::lock_guard<std::mutex> l(mu);
      id = session_id;
    }
    if (id.empty()) SendError("no session yet");
    return id;
  }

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
  // Asks the browser to close (a page that cannot be served).
  void SendClose() {
    mg_lock_connection(conn);
    mg_websocket_write(conn, MG_WEBSOCKET_OPCODE_CONNECTION_CLOSE, "\x03\xe8", 2);  // 1000
    mg_unlock_connection(conn);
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
  std::unique_ptr<WebBridge> b(new WebBridge(client, options));
  if (!options.vmc_map_text.empty()) {
    absl::StatusOr<VmcBodyMapping> map =
        VmcBodyMapping::Parse(options.vmc_map_text, options.vmc_map_source);
    if (!map.ok()) return map.status();
    b->vmc_map_ = *std::move(map);
  }
  for (const std::string& path : options.avatars) {
    struct stat st;
    if (stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) {
      return absl::NotFoundError(absl::StrCat("avatar '", path, "' is not a readable file"));
    }
    const std::string name = FileName(path);
    if (name.empty() || name[0] == '.' || name.size() > 200) {
      return absl::InvalidArgumentError(absl::StrCat("avatar '", path, "': a bad file name"));
    }
    for (const auto& [other, other_path] : b->avatars_) {
      if (other == name) {
        return absl::InvalidArgumentError(absl::StrCat("avatars '", other_path, "' and '", path,
                                                       "' have the same name: rename one"));
      }
    }
    b->avatars_.emplace_back(name, path);
  }
  mg_init_library(0);
  const std::string ports = absl::StrCat(options.host, ":", options.port);
  // A worker per open page, and eight more that serve the page itself.
  const std::string threads = absl::StrCat(options.max_pages + 8);
  const std::string request_timeout = absl::StrCat(options.request_timeout_ms);
  const char* opts[] = {"listening_ports", ports.c_str(), "document_root",
                        options.document_root.c_str(), "num_threads", threads.c_str(),
                        "enable_directory_listing", "no",
                        // No CGI, no server-side scripts (OnRequest refuses them too).
                        "cgi_pattern", "", "hide_files_patterns", "**/.*", "request_timeout_ms",
                        request_timeout.c_str(),
                        // A page only listens: its socket has no read timeout.
                        "websocket_timeout_ms", "86400000", nullptr};
  mg_callbacks callbacks{};
  b->ctx_ = mg_start(&callbacks, b.get(), opts);
  if (b->ctx_ == nullptr) {
    return absl::UnavailableError(absl::StrCat("cannot listen on ", ports, " (in use?)"));
  }
  mg_set_websocket_handler(b->ctx_, "/ws", &WebBridge::OnConnect, &WebBridge::OnReady,
                           &WebBridge::OnData, &WebBridge::OnClose, b.get());
  // Every other path: the page's own files, checked before civetweb serves them.
  mg_set_request_handler(b->ctx_, "/", &WebBridge::OnRequest, b.get());
  mg_server_port sp[4];
  const int n = mg_get_server_ports(b->ctx_, 4, sp);
  b->port_ = n > 0 ? sp[0].port : options.port;
  return b;
}

WebBridge::~WebBridge() {
  // mg_stop closes every connection; OnClose ends each page's session.
  if (ctx_ != nullptr) mg_stop(ctx_);
}

int WebBridge::OnConnect(const mg_connection* conn, void* self_ptr) {
  WebBridge* self = static_cast<WebBridge*>(self_ptr);
  const char* origin = mg_get_header(conn, "Origin");
  if (!WebOriginAllowed(origin, mg_get_header(conn, "Host"), self->options_.allowed_origins)) {
    std::fprintf(stderr,
                 "web: refused a WebSocket from origin '%.80s': not this page's (--allow_origin "
                 "lets it in)\n",
                 origin);
    return 1;  // no handshake
  }
  if (self->pages_.load() >= self->options_.max_pages) {
    std::fprintf(stderr, "web: refused a WebSocket: %d pages are open (the most)\n",
                 self->options_.max_pages);
    return 1;
  }
  return 0;
}

int WebBridge::OnRequest(mg_connection* conn, void* self_ptr) {
  WebBridge* self = static_cast<WebBridge*>(self_ptr);
  const mg_request_info* ri = mg_get_request_info(conn);
  const std::string uri = ri->local_uri != nullptr ? ri->local_uri : "";
  if (uri == "/ws") return 0;  // the WebSocket handler's
  if (absl::StartsWith(uri, "/avatars/")) return OnAvatar(conn, self_ptr);
  if (WebPathServable(self->options_.document_root, uri)) return 0;  // civetweb serves the file
  mg_send_http_error(conn, 404, "Not Found");
  return 404;
}

int WebBridge::OnAvatar(mg_connection* conn, void* self_ptr) {
  WebBridge* self = static_cast<WebBridge*>(self_ptr);
  const mg_request_info* ri = mg_get_request_info(conn);
  const std::string uri = ri->local_uri != nullptr ? ri->local_uri : "";
  const std::string name = uri.substr(std::strlen("/avatars/"));
  for (const auto& [n, path] : self->avatars_) {
    if (n == name) {
      mg_send_mime_file(conn, path.c_str(), "model/gltf-binary");
      return 200;
    }
  }
  mg_send_http_error(conn, 404, "No avatar '%s'", name.substr(0, 80).c_str());
  return 404;
}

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
  page->action = QueryVar(query, "action");
  page->style = QueryVar(query, "style");
  std::optional<v1::Mode> mode = PageMode(mode_name);
  if (!mode.has_value()) {
    page->SendError(absl::StrCat("unknown mode '", mode_name.substr(0, 40),
                                 "': random, autoregressive, clips or default"));
    page->SendClose();
    return;
  }
  page->mode = *mode;
  if (!seed.empty() && !absl::SimpleAtoi(seed, &page->seed)) {
    page->SendError(absl::StrCat("bad seed '", seed.substr(0, 40), "': a non-negative integer"));
    page->SendClose();
    return;
  }
  if (self->pages_.fetch_add(1) >= self->options_.max_pages) {
    self->pages_.fetch_sub(1);
    page->SendError(absl::StrCat("this bridge shows at most ", self->options_.max_pages,
                                 " pages at once; close one"));
    page->SendClose();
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
  if (len > self->options_.max_message_bytes) {
    page->SendError(absl::StrCat("a message of ", len, " bytes: commands are at most ",
                                 self->options_.max_message_bytes, " bytes; closing"));
    return 0;  // close this socket
  }
  const std::string text(data, len);
  std::vector<std::string> w = absl::StrSplit(text, ' ', absl::SkipEmpty());
  if (w.size() == 3 && w[0] == "push") {
    int token = 0, frames = 0;
    if (!absl::SimpleAtoi(w[1], &token) || !absl::SimpleAtoi(w[2], &frames)) {
      page->SendError(absl::StrCat("bad push '", text.substr(0, 80), "': push TOKEN FRAMES"));
      return 1;
    }
    const std::string id = page->SessionId();
    if (id.empty()) return 1;  // SessionId said so
    absl::StatusOr<int64_t> q = self->client_->PushTokens(id, {{token, frames}}, true);
    if (q.ok()) {
      page->Send(absl::StrCat("{\"type\":\"pushed\",\"queued\":", *q, "}"));
    } else {
      page->SendError(q.status().message());
    }
  } else if (w.size() == 4 && w[0] == "play") {
    // play ACTION STYLE SECONDS ("-": any; 0 seconds: once through a take)
    double seconds = 0;
    if (!absl::SimpleAtod(w[3], &seconds) || !(seconds >= 0)) {
      page->SendError(absl::StrCat("bad play '", text.substr(0, 80),
                                   "': play ACTION|- STYLE|- SECONDS (0: once)"));
      return 1;
    }
    const std::string id = page->SessionId();
    if (id.empty()) return 1;  // SessionId said so
    absl::StatusOr<int64_t> n =
        self->client_->PushAction(id, w[1] == "-" ? "" : w[1], w[2] == "-" ? "" : w[2], seconds);
    if (n.ok()) {
      page->Send(absl::StrCat("{\"type\":\"playing\",\"frames\":", *n, "}"));
    } else {
      page->SendError(n.status().message());
    }
  } else if (!w.empty() && w[0] == "channels") {
    // channels HOLD T0 DT NAME,NAME,... V V ... (samples at T0, T0 + DT, ...,
    // sample-major), or "channels release".
    v1::PushChannelsRequest req;
    const std::string id = page->SessionId();
    if (id.empty()) return 1;  // SessionId said so
    req.set_session_id(id);
    double hold = 0, t0 = 0, dt = 0;
    if (w.size() == 2 && w[1] == "release") {
      req.set_release(true);
    } else if (w.size() >= 6 && absl::SimpleAtod(w[1], &hold) && absl::SimpleAtod(w[2], &t0) &&
               absl::SimpleAtod(w[3], &dt) && dt > 0) {
      req.set_hold_seconds(hold);
      for (absl::string_view n : absl::StrSplit(w[4], ',', absl::SkipEmpty()))
        req.add_channels(std::string(n));
      for (size_t i = 5; i < w.size(); ++i) {
        float v = 0;
        if (!absl::SimpleAtof(w[i], &v)) {
          page->SendError(absl::StrCat("bad channels value '", w[i].substr(0, 20), "'"));
          return 1;
        }
        req.add_values(v);
      }
      const int C = std::max(1, req.channels_size());
      for (int k = 0; k < req.values_size() / C; ++k) req.add_time_codes(t0 + k * dt);
    } else {
      page->SendError(
          absl::StrCat("bad channels '", text.substr(0, 80),
                       "': channels HOLD T0 DT NAME,... VALUES... or channels release"));
      return 1;
    }
    absl::StatusOr<int> n = self->client_->PushChannels(req);
    if (n.ok()) {
      page->Send(absl::StrCat("{\"type\":\"driving\",\"pending\":", *n, "}"));
    } else {
      page->SendError(n.status().message());
    }
  } else if (w.size() == 2 && w[0] == "mode") {
    std::optional<v1::Mode> mode = PageMode(w[1]);
    if (!mode.has_value()) {
      page->SendError(absl::StrCat("unknown mode '", w[1].substr(0, 40),
                                   "': random, autoregressive, clips or default"));
    } else {
      page->switch_to = *mode;
    }
  } else {
    page->SendError(absl::StrCat("unknown command '", text.substr(0, 80),
                                 "': push TOKEN FRAMES, play ACTION STYLE SECONDS, channels ... "
                                 "or mode NAME"));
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
  std::optional<VmcBodyMapper> humanoid;  // body: the VMC bridge's retargeting
  std::optional<VmcFaceMapper> face;      // face: the VMC bridge's VRM 0.x presets
  double humanoid_fps = 30;
  std::vector<float> presets;
  while (!page->closing) {
    // A new session starts its trajectory at the origin again.
    if (humanoid.has_value() && kin.has_value() && vmc_map_.has_value()) {
      absl::StatusOr<VmcBodyMapper> m = VmcBodyMapper::Create(kin->rig(), *vmc_map_, humanoid_fps);
      if (m.ok()) humanoid.emplace(*std::move(m));
    }
    v1::CreateSessionRequest req;
    req.set_model(page->model);
    req.set_mode(v1::MODE_TOKENS);
    req.set_fallback_mode(mode);
    req.set_seed(page->seed);
    req.set_action(page->action);
    req.set_style(page->style);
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
    // The labels the page's menus offer.
    if (absl::StatusOr<v1::ModelInfo> li = client_->GetModelInfo(page->model); li.ok()) {
      for (int which = 0; which < 2; ++which) {
        const auto& ls = which == 0 ? li->actions() : li->styles();
        json += which == 0 ? ",\"actions\":[" : "],\"styles\":[";
        for (int i = 0; i < ls.size(); ++i)
          absl::StrAppend(&json, i ? "," : "", JsonString(ls[i].name()));
      }
      json += "]";
    }
    absl::StrAppend(&json, ",\"action\":", JsonString(page->action),
                    ",\"style\":", JsonString(page->style));
    json += ",\"avatars\":[";
    for (size_t i = 0; i < avatars_.size(); ++i)
      absl::StrAppend(&json, i ? "," : "", JsonString(avatars_[i].first));
    absl::StrAppend(&json, "],\"avatar\":", JsonString(avatars_.empty() ? "" : avatars_[0].first));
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
      if (vmc_map_.has_value()) {
        absl::StatusOr<VmcBodyMapper> m = VmcBodyMapper::Create(*rig, *vmc_map_, h.fps());
        if (!m.ok()) {
          // The page still shows the skeleton; the avatar says why it stands still.
          page->SendError(absl::StrCat(options_.vmc_map_source, ": ", m.status().message()));
        } else {
          humanoid.emplace(*std::move(m));
        }
      }
      kin.emplace(*std::move(rig));
    }
    if (h.kind() != "body" && !face.has_value()) {
      absl::StatusOr<VmcFaceMapper> m = VmcFaceMapper::Create(
          std::vector<std::string>(h.feature_names().begin(), h.feature_names().end()),
          VmcBlendNames::kVrm0);
      if (m.ok()) face.emplace(*std::move(m));
    }
    if (face.has_value()) {
      json += ",\"presets\":[";
      for (size_t p = 0; p < VmcVrm0Mapping().size(); ++p)
        absl::StrAppend(&json, p ? "," : "", JsonString(VmcVrm0Mapping()[p].name));
      json += "]";
    }
    if (humanoid.has_value()) {
      json += ",\"humanoid\":[";
      for (int b = 0; b < humanoid->bones(); ++b)
        absl::StrAppend(&json, b ? "," : "", JsonString(humanoid->bone_name(b)));
      json += "],\"humanoid_parents\":[";
      for (int b = 0; b < humanoid->bones(); ++b)
        absl::StrAppend(&json, b ? "," : "", humanoid->bone_parent(b));
      json += "],\"rest\":[";
      for (int b = 0; b < humanoid->bones(); ++b) {
        if (b) json += ",";
        AppendGltfPosition(humanoid->bone_rest(b), &json);
      }
      json += "]";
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
    humanoid_fps = h.fps();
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
      m += "]";
      if (humanoid.has_value()) {
        std::string root = ",\"root\":[", hips = ",\"hips\":[";
        m += ",\"bones\":[";
        for (int i = 0; i < n; ++i) {
          const VmcBodyMapper::Pose pose =
              humanoid->Step(ch.values().data() + static_cast<size_t>(i) * dim);
          m += i ? ",[" : "[";
          for (size_t b = 0; b < pose.bones.size(); ++b) {
            if (b) m.push_back(',');
            AppendGltfQuaternion(pose.bones[b].rotation, &m);
          }
          m += "]";
          root += i ? ",[" : "[";
          AppendGltfPosition(pose.root_position, &root);
          root.push_back(',');
          AppendGltfQuaternion(pose.root_rotation, &root);
          root += "]";
          hips += i ? ",[" : "[";
          AppendGltfPosition(pose.bones[0].position, &hips);
          hips += "]";
        }
        absl::StrAppend(&m, "]", root, "]", hips, "]");
      } else if (face.has_value()) {
        m += ",\"presets\":[";
        std::string head = ",\"head\":[";
        for (int i = 0; i < n; ++i) {
          const float* x = ch.values().data() + static_cast<size_t>(i) * dim;
          face->Vrm0Presets(x, &presets);
          m += i ? ",[" : "[";
          for (size_t p = 0; p < presets.size(); ++p) {
            if (p) m.push_back(',');
            AppendNumber(presets[p], &m);
          }
          m += "]";
          head += i ? ",[" : "[";
          AppendGltfQuaternion(face->HeadRotation(x), &head);
          head += "]";
        }
        absl::StrAppend(&m, "]", head, "]");
      }
      m += "}";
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
