// A C++ client for the Undriven motion service.
//
//   MotionClient c(grpc::CreateChannel("localhost:50051", grpc::InsecureChannelCredentials()),
//                  {.api_key = "..."});
//   (TLS: grpc::CreateChannel(address, *ChannelCredentials({.ca_file = "ca.pem"})))
//   auto s = c.CreateSession(req);
//   c.Subscribe(s->session_id(), on_header, [&](const FrameChunk& ch) { ...; return keep_going; });
//
// Unary calls carry a deadline. Thread-safe: one MotionClient may be used
// from several threads at once (its gRPC stubs are, and it keeps no other
// mutable state).
#ifndef UNDRIVEN_CLIENT_CLIENT_H_
#define UNDRIVEN_CLIENT_CLIENT_H_

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"

namespace undriven {

absl::Status FromGrpc(const grpc::Status& s);

// PEM files for a TLS channel: the CA that signed the server's certificate
// (empty: the system's roots), and for mTLS the client's certificate and key.
struct TlsFiles {
  std::string ca_file, cert_file, key_file;
};
// Insecure credentials when every file is empty; TLS otherwise. Errors name
// the file.
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> ChannelCredentials(const TlsFiles& tls);

struct ClientOptions {
  absl::Duration deadline = absl::Seconds(10);  // of unary calls
  // Sent on every call as "authorization: Bearer <api_key>" (empty: none).
  std::string api_key{};
  // Reload goes here (the server's admin port); null = the main channel.
  std::shared_ptr<grpc::Channel> admin_channel{};
  // Sent on every call as "x-undriven-session-key" (empty: none): what a
  // proxy hashes on to keep a session's calls on one replica (client/resume.h).
  std::string routing_key{};
};

class MotionClient {
 public:
  explicit MotionClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options = {});
  // The same channels, with every call carrying `routing_key`.
  MotionClient WithRoutingKey(const std::string& routing_key) const;
  // The same, with unary calls under `deadline`.
  MotionClient WithDeadline(absl::Duration deadline) const;

  absl::StatusOr<v1::CreateSessionResponse> CreateSession(const v1::CreateSessionRequest& req);
  absl::StatusOr<int64_t> PushTokens(const std::string& session,
                                     const std::vector<std::pair<int, int>>& segments,
                                     bool replace);
  // Plays an action / style by name now, for `seconds` (0: once through a
  // take), then the session's idle again; returns the frames it plays.
  // Drives `req.channels` of the session `req.session_id` names
  // (PushChannelsRequest); returns the samples waiting.
  absl::StatusOr<int> PushChannels(const undriven::v1::PushChannelsRequest& req);
  absl::StatusOr<int64_t> PushAction(const std::string& session, const std::string& action,
                                     const std::string& style, double seconds);
  absl::StatusOr<uint64_t> CloseSession(const std::string& session);
  absl::StatusOr<v1::ModelInfo> GetModelInfo(const std::string& model);
  // Every token's decoded frame, frequency and summary (`top`: blendshapes per token).
  absl::StatusOr<v1::TokenCatalogue> GetTokenCatalogue(const std::string& model, int top = 3);
  // The token of each frame (frames x dim raw values, frame-major).
  absl::StatusOr<std::vector<int>> EncodeFrames(const std::string& model,
                                                const std::vector<float>& values);
  // `force`: serve the newest version even if the quality gate rejects it.
  absl::StatusOr<v1::ReloadResponse> Reload(const std::string& model, bool force = false);

  using HeaderFn = std::function<void(const v1::StreamHeader&)>;
  // Return false to stop reading (the stream is cancelled).
  using ChunkFn = std::function<bool(const v1::FrameChunk&)>;
  // Reads a session's stream to its end. Returns the session's final status
  // (from StreamStatus), CANCELLED if `on_chunk` stopped it, or the RPC error.
  absl::Status Subscribe(const std::string& session, const HeaderFn& on_header,
                         const ChunkFn& on_chunk);

  // A Drive stream: create, then push tokens while reading frames.
  //
  // Threads: one thread may Read while another Pushes and then CloseWrites
  // (gRPC allows one read and one write in flight); Push and CloseWrites
  // must not run concurrently with each other, and Read only on one thread
  // at a time. Finish must not run while another thread is in Read: end a
  // two-thread drive with CloseWrites, let the reader see Read return false
  // (the server ends the session and the stream when our side closes), join
  // it, then Finish. Cancel may be called from any thread at any time.
  class Drive {
   public:
    // Sends more tokens (append or replace). False if the stream is broken.
    bool Push(const std::vector<std::pair<int, int>>& segments, bool replace);
    // Drives channels of the stream's session (its session_id is ignored).
    bool PushChannels(const v1::PushChannelsRequest& channels);
    // Next message; false at the end of the stream.
    bool Read(v1::FrameStreamMessage* msg);
    // Half-closes our side: the server closes the session, sends what is
    // left and the StreamStatus, and ends the stream. Idempotent.
    void CloseWrites();
    // CloseWrites, reads whatever is left (discarding it), and returns the
    // RPC status. Not concurrently with Read (see above).
    absl::Status Finish();
    void Cancel() { ctx_.TryCancel(); }

   private:
    friend class MotionClient;
    grpc::ClientContext ctx_;
    std::unique_ptr<grpc::ClientReaderWriter<v1::DriveRequest, v1::FrameStreamMessage>> stream_;
    bool writes_done_ = false;
  };
  std::unique_ptr<Drive> StartDrive(const v1::CreateSessionRequest& create);

  // Crowds (many characters, one stream; see the proto).
  absl::StatusOr<v1::CreateCrowdResponse> CreateCrowd(const v1::CreateCrowdRequest& req);
  // Per push, the character's queued frames after it.
  absl::StatusOr<std::vector<int64_t>> PushCrowdTokens(const v1::PushCrowdTokensRequest& req);
  absl::StatusOr<uint64_t> CloseCrowd(const std::string& crowd);
  using CrowdHeaderFn = std::function<void(const v1::CrowdHeader&)>;
  using CrowdFramesFn = std::function<bool(const v1::CrowdFrames&)>;  // false: stop
  // Reads a crowd's stream to its end, as Subscribe: characters
  // [first_character, first_character + characters) (characters 0: to the last),
  // or, when `character_indices` is not empty (the range then 0, 0), exactly
  // those (strictly ascending).
  absl::Status SubscribeCrowd(const std::string& crowd, const CrowdHeaderFn& on_header,
                              const CrowdFramesFn& on_frames, uint32_t first_character = 0,
                              uint32_t characters = 0,
                              const std::vector<uint32_t>& character_indices = {});

 private:
  // The deadline (unary calls) and the API key.
  void Prepare(grpc::ClientContext* ctx, bool unary = true) const;

  std::shared_ptr<v1::MotionService::Stub> motion_;
  std::shared_ptr<v1::AdminService::Stub> admin_;
  ClientOptions options_;
};

// The values of `frames` as floats (characters x dim, character-major),
// decoded per the header's encoding (CROWD_ENCODING_UINT16: offset + scale
// * q). InvalidArgument naming the field when the message does not fit the
// header (wrong counts or sizes, characters past the crowd, named characters
// out of order). Frame i is character first_character + i, or
// character_indices[i] when the message names them.
absl::Status DecodeCrowdFrames(const v1::CrowdHeader& header, const v1::CrowdFrames& frames,
                               std::vector<float>* values);

// Parses "token:frames,token:frames" (whitespace or commas between pairs).
absl::StatusOr<std::vector<std::pair<int, int>>> ParseSegments(const std::string& text);

// A session mode by the name the CLI and the web page use: "default" (or
// "": the model's default source), "random", "ar" / "autoregressive",
// "clips", "tokens"; nullopt for any other name. ModeName is its inverse
// ("default", "random", "autoregressive", "clips", "tokens").
std::optional<v1::Mode> ModeFromName(absl::string_view name);
const char* ModeName(v1::Mode mode);

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_CLIENT_H_
