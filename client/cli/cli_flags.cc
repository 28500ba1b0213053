// The `undriven` CLI's flags, defined once (declared in client/cli/cli.h).
#include <cstdint>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "client/cli/cli.h"

ABSL_FLAG(std::string, server, "localhost:50051", "the server's host:port");
ABSL_FLAG(std::string, admin_server, "",
          "reload: the server's admin address (default: --server's host at its port + 2, where "
          "undriven-server puts it unless told otherwise; or its main port, with an admin "
          "--api_key)");
ABSL_FLAG(std::string, api_key, "",
          "API key secret, sent as 'authorization: Bearer <key>' (default: $UNDRIVEN_API_KEY)");
ABSL_FLAG(std::string, tls_ca, "",
          "TLS: PEM CA of the server's certificate (TLS on when any --tls_ flag is set)");
ABSL_FLAG(std::string, tls_cert, "", "mTLS: PEM client certificate");
ABSL_FLAG(std::string, tls_key, "", "mTLS: PEM key of --tls_cert");
ABSL_FLAG(std::string, model, "", "model name (empty: the server's default model)");
ABSL_FLAG(std::string, mode, "default",
          "stream: default (the model's best source, measured by the trainer; `undriven info` "
          "shows it), random, ar (the token prior), clips (the training takes' own tokens, "
          "one take at a time) or tokens (--tokens, then the default)");
ABSL_FLAG(double, seconds, 5,
          "stream: seconds of motion to receive; push --action: how long it plays (not given: "
          "once through one take)");
ABSL_FLAG(std::string, action, "",
          "stream, vmc, livelink, web, crowd, push: play this action (the model's labels: "
          "`undriven labels`), e.g. bow, walk, wave-right-hand");
ABSL_FLAG(std::string, style, "",
          "stream, vmc, livelink, web, crowd, push: in this style (a face: emotion), e.g. tired, "
          "happy, sad");
ABSL_FLAG(double, fps, 0, "stream: frame rate (0: the model's)");
ABSL_FLAG(uint64_t, seed, 0,
          "stream, drive, crowd, bridges: the session's seed (same seed, same motion; 0: the "
          "server picks a new one each time and the CLI prints it)");
ABSL_FLAG(bool, unpaced, false, "stream: as fast as the client reads, not in real time");
ABSL_FLAG(std::string, draw, "default",
          "stream, random tokens: default (the model's), uniform or data_frequency (by how often "
          "the training data uses each token)");
ABSL_FLAG(bool, uniform, false, "stream: the same as --draw=uniform");
ABSL_FLAG(int, top_k, 0,
          "stream, crowd, bridges, AR tokens: sample among the k likeliest (0: the model's)");
ABSL_FLAG(double, temperature, 0,
          "stream, crowd, bridges, AR tokens: the prior's temperature, up to 100 (0: the "
          "model's; above 1 samples more evenly)");
ABSL_FLAG(int, frames_per_message, 1,
          "stream: frames per message, made up to n-1 periods ahead (1..8)");
ABSL_FLAG(std::string, tokens, "",
          "stream, push: token segments 'token:frames,...', e.g. 3:20,7:40");
ABSL_FLAG(std::string, format, "terminal", "stream: terminal, csv, bvh (body) or livelink (face)");
ABSL_FLAG(std::string, out, "", "stream: output file (needed for every --format but terminal)");
ABSL_FLAG(std::string, session, "", "push: the session id");
ABSL_FLAG(std::string, file, "",
          "push: read the token segments from this file instead of --tokens; encode, follow: the "
          "take (a face's Live Link CSV, a body's BVH)");
ABSL_FLAG(bool, replace, false, "push: replace the queued tokens instead of appending");
ABSL_FLAG(std::string, channels, "",
          "follow: the take's channels that drive the session, comma-separated globs of the "
          "model's feature names, e.g. 'JawOpen,Mouth*' (a face's mouth) or 'root_*' (a body's "
          "path)");
ABSL_FLAG(std::string, write_take, "",
          "follow: also write the take as it is followed (the model's channels at its frame "
          "rate, in --format) to this file, to compare with what streams");
ABSL_FLAG(double, hold, 0,
          "follow: seconds a driven channel keeps its last value without a newer one before "
          "generation takes it back (0: the server's 0.5)");
ABSL_FLAG(std::string, to, "",
          "livelink, vmc: where the app listens, host:port (default: livelink 127.0.0.1:11111, "
          "Unreal's Live Link Face port; vmc 127.0.0.1:39539, the VMC receiver port)");
ABSL_FLAG(std::string, blend_names, "arkit",
          "vmc: blendshape names, arkit (perfect-sync PascalCase, as Live Link Face writes them) "
          "or vrm0 (VRM 0.x presets Blink, A, I, U, E, O, Joy, ...; client/vmc.h has the table)");
ABSL_FLAG(bool, no_bundle, false,
          "vmc: send each frame as single OSC messages instead of one bundle (some receivers "
          "reject bundles)");
ABSL_FLAG(bool, no_resume, false,
          "stream: end with the error when the server goes away, instead of resuming the "
          "session on another replica");
ABSL_FLAG(std::string, vmc_map, UNDRIVEN_VMC_MAP,
          "vmc, body models: the humanoid mapping of the rig (client/vmc_body.h)");
ABSL_FLAG(std::string, listen, "",
          "vmc: also act as a VMC Assistant: PORT or HOST:PORT where a tracker sends VMC "
          "blendshapes; the avatar follows it and idles in --mode when it stops");
ABSL_FLAG(double, hold_seconds, 0.25,
          "vmc --listen: how long each tracker frame's token (or, with --follow_channels, its "
          "values) holds before idling takes over");
ABSL_FLAG(std::string, follow_channels, "",
          "vmc --listen: drive only these channels from the tracker (comma-separated globs of the "
          "model's feature names, e.g. 'JawOpen,Mouth*'); the rest stays generated around them "
          "(default: every frame's token)");
ABSL_FLAG(std::string, subject, "Undriven", "livelink: the Live Link subject name");
ABSL_FLAG(std::string, device_id, "",
          "livelink: the device id in each packet (default: a UUID, as the app sends, stable for "
          "this machine and --subject; receivers such as PyLiveLinkFace need that shape)");
ABSL_FLAG(int, port, 8080, "web: the HTTP / WebSocket port");
ABSL_FLAG(std::vector<std::string>, allow_origin, {},
          "web: other origins whose pages may open sessions, exactly as the browser sends them "
          "(https://studio.example:8443; * for any). Default: only pages this bridge served, "
          "and clients that send no Origin");
ABSL_FLAG(std::string, web_host, "127.0.0.1", "web: the address to listen on (0.0.0.0: all)");
ABSL_FLAG(std::string, web_root, UNDRIVEN_WEB_ROOT,
          "web: the built page (client/web/build.sh writes it to build/web)");
ABSL_FLAG(std::string, avatar, "",
          "web: a VRM avatar (0.x or 1.0) the page loads at start instead of the built-in "
          "character");
ABSL_FLAG(std::string, avatar_dir, "",
          "web: a folder of VRM avatars (*.vrm) the page offers in its avatar menu");
ABSL_FLAG(int, count, 100, "crowd: characters in the crowd");
ABSL_FLAG(int, first_character, 0,
          "crowd: stream characters from this index on (the others go on moving unseen)");
ABSL_FLAG(int, characters, 0, "crowd: stream this many characters (0: to the last)");
ABSL_FLAG(std::string, watch, "",
          "crowd: stream only these characters, wherever they are (e.g. 3,17,200-299; the "
          "others go on moving unseen); instead of --first_character / --characters");
ABSL_FLAG(bool, quantize, false,
          "crowd: 16-bit fixed-point values (half the bytes; error at most half a step of each "
          "channel's range / 65535)");
ABSL_FLAG(bool, force, false,
          "reload: serve the newest version even if it scores worse than the serving one");
