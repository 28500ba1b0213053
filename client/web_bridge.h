// `undriven web`: a WebSocket bridge between browsers and the motion service,
// and the static page (client/web/) that shows a live session.
//
//   WebBridgeOptions o;  o.port = 8080;  o.document_root = "build/web";
//   auto bridge = WebBridge::Start(&client, o);   // serves until destroyed
//
// Every WebSocket on /ws is one session on the server, created from the
// query string: /ws?model=face&mode=random|autoregressive|default&seed=N.
// The session is MODE_TOKENS with that auto mode as its fallback, so the
// character idles on its own and a pushed token takes over for its frames.
//
// Bridge -> page, text messages, one JSON object each:
//   {"type":"header", "session", "model", "version", "kind", "fps",
//    "codebook", "mode", "seed" (a decimal string: the session's seed, the
//    server's pick when the page gave none), "names": [feature names],
//    "avatars": [file names under /avatars/], "avatar": the one to load
//    first ("" : the built-in character),
//    body only: "joints": [names], "parents": [index or -1],
//      "humanoid": [VRM humanoid bone names, Unity's spelling: Hips, Spine,
//      ...], "humanoid_parents": [index or -1], "rest": [x, y, z per bone:
//      its T-pose offset from its parent, metres; Hips: its height];
//    face only: "presets": [VRM 0.x preset names, VmcVrm0Mapping() order]}
//   {"type":"frames", "seq": first sequence, "tokens": [per frame],
//    face: "values": [[dim values] per frame],
//          "presets": [[a value per preset] per frame],
//          "head": [[qx, qy, qz, qw] per frame]  (HeadYaw/Pitch/Roll),
//    body: "positions": [[x, y, z per joint] per frame]   (heading frame,
//          root at (0, height, 0), Y up, rig units),
//          "bones": [[qx, qy, qz, qw per humanoid bone] per frame]  (local
//          rotations of a normalized humanoid: identity is the T-pose),
//          "root": [[px, py, pz, qx, qy, qz, qw] per frame]  (the
//          trajectory, metres), "hips": [[x, y, z] per frame]}
//   Rotations and positions are glTF's (right-handed, Y up, the character
//   facing +Z): the VMC body bridge's retargeting (client/vmc_body.h,
//   --vmc_map) and face mapping (client/vmc.h), with Unity's X mirrored.
//   {"type":"pushed", "queued": frames}       (answer to "push")
//   {"type":"playing", "frames": frames}      (answer to "play")
//   {"type":"driving", "pending": samples}    (answer to "channels")
//   {"type":"error", "message"}               (a command or the server refused)
//   {"type":"status", "code", "message"}      (the session ended)
// Page -> bridge, text commands:
//   "push TOKEN FRAMES"   play TOKEN for FRAMES frames now (replaces queued ones)
//   "play ACTION|- STYLE|- SECONDS"   an action / style by name (0 s: once)
//   "channels HOLD T0 DT NAME,NAME,... V V ..."   drive those channels with
//        samples at stream times T0, T0 + DT, ... (sample-major values;
//        PushChannelsRequest), or "channels release"
//   "mode random|autoregressive|default"   a new session in that mode
// A page that goes away closes its session; a bad command is answered with
// an error and changes nothing.
#ifndef UNDRIVEN_CLIENT_WEB_BRIDGE_H_
#define UNDRIVEN_CLIENT_WEB_BRIDGE_H_

#include <atomic>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/client.h"
#include "client/vmc_body.h"

struct mg_context;
struct mg_connection;

namespace undriven {

struct WebBridgeOptions {
  std::string host = "127.0.0.1";
  int port = 8080;
  // The built page: index.html and its scripts (client/web/build.sh).
  std::string document_root;
  // Pages (WebSockets) at once; more are refused with an error message.
  int max_pages = 32;
  // WebSockets are accepted from pages this bridge served (the browser's
  // Origin is http(s)://<the Host it asked>) and from clients that send no
  // Origin (not browsers: an Origin check cannot constrain them anyway);
  // from other origins only when listed here exactly
  // ("https://studio.example:8443"; "*" for any). A cross-site page, or a
  // sandboxed one (Origin "null"), is refused before the handshake.
  std::vector<std::string> allowed_origins;
  // The body retargeting (client/vmc_body.h's mapping file, its text and
  // where it came from); empty: bodies stream joint positions only.
  std::string vmc_map_text, vmc_map_source;
  // VRM avatars the page may load (GET /avatars/<file name>); the first is
  // loaded at start. Files, not folders; their names must differ.
  std::vector<std::string> avatars;
  // A page's command is a few bytes; a longer message closes its socket.
  size_t max_message_bytes = 4096;
  // An HTTP request (not a WebSocket) must arrive within this, so that idle
  // sockets do not hold the workers that serve the page.
  int request_timeout_ms = 5000;
};

// Whether a WebSocket with `origin` (nullptr: none sent) asking for `host`
// (its Host header) is let in (see WebBridgeOptions::allowed_origins).
bool WebOriginAllowed(const char* origin, const char* host,
                      const std::vector<std::string>& allowed);

// Whether the bridge serves `uri` from the page's folder: no path part
// starting with '.', nothing that leaves the folder or passes a symlink, and
// only the page's kinds of file (html, js, css, images, models, LICENSE) —
// no CGI or server scripts, whatever their name.
bool WebPathServable(const std::string& document_root, const std::string& uri);

class WebBridge {
 public:
  // Listens on host:port; the client must outlive the bridge.
  static absl::StatusOr<std::unique_ptr<WebBridge>> Start(MotionClient* client,
                                                          const WebBridgeOptions& options);
  ~WebBridge();  // Closes every page's session, then stops listening.

  WebBridge(const WebBridge&) = delete;
  WebBridge& operator=(const WebBridge&) = delete;

  int port() const { return port_; }
  int pages() const { return pages_.load(); }
  int64_t frames_sent() const { return frames_sent_.load(); }

 private:
  struct Page;
  WebBridge(MotionClient* client, WebBridgeOptions options)
      : client_(client), options_(std::move(options)) {}

  static int OnConnect(const struct mg_connection* conn, void* self);
  static int OnRequest(struct mg_connection* conn, void* self);
  static int OnAvatar(struct mg_connection* conn, void* self);
  static void OnReady(struct mg_connection* conn, void* self);
  static int OnData(struct mg_connection* conn, int bits, char* data, size_t len, void* self);
  static void OnClose(const struct mg_connection* conn, void* self);

  void RunPage(Page* page);

  MotionClient* client_;
  WebBridgeOptions options_;
  std::optional<VmcBodyMapping> vmc_map_;
  std::vector<std::pair<std::string, std::string>> avatars_;  // file name, path
  mg_context* ctx_ = nullptr;
  int port_ = 0;
  std::atomic<int> pages_{0};
  std::atomic<int64_t> frames_sent_{0};
};

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_WEB_BRIDGE_H_
