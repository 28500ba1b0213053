#include "client/client.h"

#include <algorithm>
#include <chrono>
#include <fstream>
#include <sstream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace undriven {

absl::Status FromGrpc(const grpc::Status& s) {
  if (s.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message());
}

absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> ChannelCredentials(const TlsFiles& tls) {
  if (tls.ca_file.empty() && tls.cert_file.empty() && tls.key_file.empty()) {
    return grpc::InsecureChannelCredentials();
  }
  if (tls.cert_file.empty() != tls.key_file.empty()) {
    return absl::InvalidArgumentError("a client certificate needs both --tls_cert and --tls_key");
  }
  grpc::SslCredentialsOptions ssl;
  for (auto [path, field] : {std::pair{&tls.ca_file, &ssl.pem_root_certs},
                             std::pair{&tls.cert_file, &ssl.pem_cert_chain},
                             std::pair{&tls.key_file, &ssl.pem_private_key}}) {
    if (path->empty()) continue;
    std::ifstream in(*path, std::ios::binary);
    std::ostringstream text;
    text << in.rdbuf();
    if (!in) return absl::NotFoundError(absl::StrCat("cannot read ", *path));
    *field = text.str();
  }
  return grpc::SslCredentials(ssl);
}

MotionClient::MotionClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options)
    : motion_(v1::MotionService::NewStub(channel)),
      admin_(v1::AdminService::NewStub(options.admin_channel ? options.admin_channel : channel)),
      options_(std::move(options)) {}

MotionClient MotionClient::WithRoutingKey(const std::string& routing_key) const {
  MotionClient c = *this;
  c.options_.routing_key = routing_key;
  return c;
}

MotionClient MotionClient::WithDeadline(absl::Duration deadline) const {
  MotionClient c = *this;
  c.options_.deadline = deadline;
  return c;
}

void MotionClient::Prepare(grpc::ClientContext* ctx, bool unary) const {
  if (unary) {
    ctx->set_deadline(std::chrono::system_clock::now() +
                      std::chrono::microseconds(absl::ToInt64Microseconds(options_.deadline)));
  }
  if (!options_.api_key.empty()) ctx->AddMetadata("authorization", "Bearer " + options_.api_key);
  if (!options_.routing_key.empty())
    ctx->AddMetadata("x-undriven-session-key", options_.routing_key);
}

absl::StatusOr<v1::CreateSessionResponse> MotionClient::CreateSession(
    const v1::CreateSessionRequest& req) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::CreateSessionResponse resp;
  grpc::Status s = motion_->CreateSession(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp;
}

absl::StatusOr<int64_t> MotionClient::PushTokens(const std::string& session,
                                                 const std::vector<std::pair<int, int>>& segments,
                                                 bool replace) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::PushTokensRequest req;
  req.set_session_id(session);
  req.set_replace(replace);
  for (const auto& [t, f] : segments) {
    auto* seg = req.add_segments();
    seg->set_token(t);
    seg->set_frames(f);
  }
  v1::PushTokensResponse resp;
  grpc::Status s = motion_->PushTokens(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp.queued_frames();
}

absl::StatusOr<int64_t> MotionClient::PushAction(const std::string& session,
                                                 const std::string& action,
                                                 const std::string& style, double seconds) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::PushActionRequest req;
  req.set_session_id(session);
  req.set_action(action);
  req.set_style(style);
  req.set_seconds(seconds);
  v1::PushActionResponse resp;
  grpc::Status s = motion_->PushAction(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp.frames();
}

absl::StatusOr<int> MotionClient::PushChannels(const v1::PushChannelsRequest& req) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::PushChannelsResponse resp;
  grpc::Status s = motion_->PushChannels(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp.pending_samples();
}

absl::StatusOr<uint64_t> MotionClient::CloseSession(const std::string& session) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::CloseSessionRequest req;
  req.set_session_id(session);
  v1::CloseSessionResponse resp;
  grpc::Status s = motion_->CloseSession(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp.frames_generated();
}

absl::StatusOr<v1::TokenCatalogue> MotionClient::GetTokenCatalogue(const std::string& model,
                                                                   int top) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::GetTokenCatalogueRequest req;
  req.set_model(model);
  req.set_top(top);
  v1::TokenCatalogue resp;
  grpc::Status s = motion_->GetTokenCatalogue(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp;
}

absl::StatusOr<std::vector<int>> MotionClient::EncodeFrames(const std::string& model,
                                                            const std::vector<float>& values) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::EncodeFramesRequest req;
  req.set_model(model);
  req.mutable_values()->Add(values.begin(), values.end());
  v1::EncodeFramesResponse resp;
  grpc::Status s = motion_->EncodeFrames(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return std::vector<int>(resp.tokens().begin(), resp.tokens().end());
}

absl::StatusOr<v1::ModelInfo> MotionClient::GetModelInfo(const std::string& model) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::GetModelInfoRequest req;
  req.set_model(model);
  v1::ModelInfo resp;
  grpc::Status s = motion_->GetModelInfo(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp;
}

absl::StatusOr<v1::ReloadResponse> MotionClient::Reload(const std::string& model, bool force) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::ReloadRequest req;
  req.set_model(model);
  req.set_force(force);
  v1::ReloadResponse resp;
  grpc::Status s = admin_->Reload(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp;
}

namespace {

// Reads a frame stream (sessions' or crowds') to its end: the header to
// `on_header`, each body message to `on_body` (false: stop, the call is
// cancelled), the StreamStatus as the result. `body` picks the message's
// frames (null when it holds none).
template <typename Msg, typename HeaderFn, typename BodyOf, typename BodyFn>
absl::Status ReadFrameStream(grpc::ClientContext* ctx, grpc::ClientReader<Msg>* reader,
                             const HeaderFn& on_header, const BodyOf& body, const BodyFn& on_body) {
  Msg msg;
  absl::Status final = absl::UnknownError("stream ended without a status message");
  bool stopped = false;
  while (reader->Read(&msg)) {
    if (msg.has_header()) {
      if (on_header) on_header(msg.header());
    } else if (const auto* b = body(msg)) {
      if (!on_body(*b)) {
        stopped = true;
        ctx->TryCancel();
        break;
      }
    } else if (msg.has_status()) {
      final =
          absl::Status(static_cast<absl::StatusCode>(msg.status().code()), msg.status().message());
    }
  }
  grpc::Status s = reader->Finish();
  if (stopped) return absl::CancelledError("stopped by the client");
  if (!s.ok()) return FromGrpc(s);
  return final;
}

}  // namespace

absl::Status MotionClient::Subscribe(const std::string& session, const HeaderFn& on_header,
                                     const ChunkFn& on_chunk) {
  grpc::ClientContext ctx;
  Prepare(&ctx, /*unary=*/false);  // no deadline: streams are long-lived
  v1::SubscribeRequest req;
  req.set_session_id(session);
  std::unique_ptr<grpc::ClientReader<v1::FrameStreamMessage>> reader =
      motion_->Subscribe(&ctx, req);
  return ReadFrameStream(
      &ctx, reader.get(), on_header,
      [](const v1::FrameStreamMessage& m) { return m.has_chunk() ? &m.chunk() : nullptr; },
      on_chunk);
}

absl::StatusOr<v1::CreateCrowdResponse> MotionClient::CreateCrowd(
    const v1::CreateCrowdRequest& req) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::CreateCrowdResponse resp;
  grpc::Status s = motion_->CreateCrowd(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp;
}

absl::StatusOr<std::vector<int64_t>> MotionClient::PushCrowdTokens(
    const v1::PushCrowdTokensRequest& req) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::PushCrowdTokensResponse resp;
  grpc::Status s = motion_->PushCrowdTokens(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return std::vector<int64_t>(resp.queued_frames().begin(), resp.queued_frames().end());
}

absl::StatusOr<uint64_t> MotionClient::CloseCrowd(const std::string& crowd) {
  grpc::ClientContext ctx;
  Prepare(&ctx);
  v1::CloseCrowdRequest req;
  req.set_crowd_id(crowd);
  v1::CloseCrowdResponse resp;
  grpc::Status s = motion_->CloseCrowd(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s);
  return resp.frames_generated();
}

absl::Status MotionClient::SubscribeCrowd(const std::string& crowd, const CrowdHeaderFn& on_header,
                                          const CrowdFramesFn& on_frames, uint32_t first_character,
                                          uint32_t characters,
                                          const std::vector<uint32_t>& character_indices) {
  grpc::ClientContext ctx;
  Prepare(&ctx, /*unary=*/false);
  v1::SubscribeCrowdRequest req;
  req.set_crowd_id(crowd);
  req.set_first_character(first_character);
  req.set_characters(characters);
  req.mutable_character_indices()->Add(character_indices.begin(), character_indices.end());
  std::unique_ptr<grpc::ClientReader<v1::CrowdStreamMessage>> reader =
      motion_->SubscribeCrowd(&ctx, req);
  return ReadFrameStream(
      &ctx, reader.get(), on_header,
      [](const v1::CrowdStreamMessage& m) { return m.has_frames() ? &m.frames() : nullptr; },
      on_frames);
}

absl::Status DecodeCrowdFrames(const v1::CrowdHeader& header, const v1::CrowdFrames& frames,
                               std::vector<float>* values) {
  const size_t dim = static_cast<size_t>(std::max(0, header.stream().dim()));
  const size_t n = frames.characters();
  if (static_cast<uint64_t>(frames.first_character()) + n > header.count()) {
    return absl::InvalidArgumentError(
        absl::StrCat("CrowdFrames: characters [", frames.first_character(), ", ",
                     static_cast<uint64_t>(frames.first_character()) + n, ") pass the crowd of ",
                     header.count()));
  }
  if (frames.character_indices_size() > 0) {
    if (static_cast<size_t>(frames.character_indices_size()) != n) {
      return absl::InvalidArgumentError(
          absl::StrCat("CrowdFrames: ", frames.character_indices_size(), " character_indices for ",
                       n, " characters"));
    }
    for (int k = 0; k < frames.character_indices_size(); ++k) {
      const uint32_t i = frames.character_indices(k);
      if (i >= header.count() || (k > 0 && i <= frames.character_indices(k - 1))) {
        return absl::InvalidArgumentError(
            absl::StrCat("CrowdFrames.character_indices[", k, "] = ", i,
                         ": not ascending inside the crowd of ", header.count()));
      }
    }
  }
  if (static_cast<size_t>(frames.tokens_size()) != n ||
      static_cast<size_t>(frames.model_versions_size()) != n) {
    return absl::InvalidArgumentError(absl::StrCat("CrowdFrames: ", frames.tokens_size(),
                                                   " tokens and ", frames.model_versions_size(),
                                                   " model_versions for ", n, " characters"));
  }
  values->resize(n * dim);
  if (header.encoding() == v1::CROWD_ENCODING_UINT16) {
    if (static_cast<size_t>(header.quant_offset_size()) != dim ||
        static_cast<size_t>(header.quant_scale_size()) != dim) {
      return absl::InvalidArgumentError("CrowdHeader: quant_offset / quant_scale need dim entries");
    }
    if (frames.quantized().size() != 2 * n * dim) {
      return absl::InvalidArgumentError(absl::StrCat(
          "CrowdFrames.quantized: ", frames.quantized().size(), " bytes, not ", 2 * n * dim));
    }
    const unsigned char* p = reinterpret_cast<const unsigned char*>(frames.quantized().data());
    for (size_t i = 0; i < n * dim; ++i) {
      const uint16_t q = static_cast<uint16_t>(p[2 * i] | (p[2 * i + 1] << 8));
      const size_t c = i % dim;
      (*values)[i] = header.quant_offset(static_cast<int>(c)) +
                     header.quant_scale(static_cast<int>(c)) * static_cast<float>(q);
    }
    return absl::OkStatus();
  }
  if (static_cast<size_t>(frames.values_size()) != n * dim) {
    return absl::InvalidArgumentError(
        absl::StrCat("CrowdFrames.values: ", frames.values_size(), " values, not ", n * dim));
  }
  std::copy(frames.values().begin(), frames.values().end(), values->begin());
  return absl::OkStatus();
}

std::unique_ptr<MotionClient::Drive> MotionClient::StartDrive(
    const v1::CreateSessionRequest& create) {
  auto d = std::unique_ptr<Drive>(new Drive());
  Prepare(&d->ctx_, /*unary=*/false);
  d->stream_ = motion_->Drive(&d->ctx_);
  v1::DriveRequest first;
  *first.mutable_create() = create;
  d->stream_->Write(first);
  return d;
}

bool MotionClient::Drive::Push(const std::vector<std::pair<int, int>>& segments, bool replace) {
  v1::DriveRequest r;
  r.mutable_push()->set_replace(replace);
  for (const auto& [t, f] : segments) {
    auto* seg = r.mutable_push()->add_segments();
    seg->set_token(t);
    seg->set_frames(f);
  }
  return stream_->Write(r);
}

bool MotionClient::Drive::PushChannels(const v1::PushChannelsRequest& channels) {
  v1::DriveRequest r;
  *r.mutable_channels() = channels;
  return stream_->Write(r);
}

bool MotionClient::Drive::Read(v1::FrameStreamMessage* msg) { return stream_->Read(msg); }

void MotionClient::Drive::CloseWrites() {
  if (writes_done_) return;
  stream_->WritesDone();
  writes_done_ = true;
}

absl::Status MotionClient::Drive::Finish() {
  CloseWrites();
  v1::FrameStreamMessage m;
  while (stream_->Read(&m)) {
  }
  return FromGrpc(stream_->Finish());
}

absl::StatusOr<std::vector<std::pair<int, int>>> ParseSegments(const std::string& text) {
  std::vector<std::pair<int, int>> out;
  for (absl::string_view part :
       absl::StrSplit(text, absl::ByAnyChar(", \n\t"), absl::SkipEmpty())) {
    std::vector<absl::string_view> tf = absl::StrSplit(part, ':');
    int t, f;
    if (tf.size() != 2 || !absl::SimpleAtoi(tf[0], &t) || !absl::SimpleAtoi(tf[1], &f)) {
      return absl::InvalidArgumentError(
          absl::StrCat("bad segment '", part, "' (want token:frames)"));
    }
    out.emplace_back(t, f);
  }
  if (out.empty()) return absl::InvalidArgumentError("no token segments given");
  return out;
}

std::optional<v1::Mode> ModeFromName(absl::string_view name) {
  if (name == "default" || name.empty()) return v1::MODE_UNSPECIFIED;
  if (name == "random") return v1::MODE_AUTO_RANDOM;
  if (name == "ar" || name == "autoregressive") return v1::MODE_AUTO_AUTOREGRESSIVE;
  if (name == "clips") return v1::MODE_AUTO_CLIPS;
  if (name == "tokens") return v1::MODE_TOKENS;
  return std::nullopt;
}

const char* ModeName(v1::Mode mode) {
  switch (mode) {
    case v1::MODE_AUTO_RANDOM:
      return "random";
    case v1::MODE_AUTO_AUTOREGRESSIVE:
      return "autoregressive";
    case v1::MODE_AUTO_CLIPS:
      return "clips";
    case v1::MODE_TOKENS:
      return "tokens";
    default:
      return "default";
  }
}

}  // namespace undriven
