// `undriven info`, `labels`, `tokens`, `encode`, `reload` and `health`.

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/cli/cli.h"
#include "client/client.h"
#include "proto/grpc/health/v1/health.grpc.pb.h"

namespace undriven {

absl::Status Info(MotionClient& client, const std::string& model) {
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(model);
  if (!info.ok()) return FromServer(info.status());
  std::printf(
      "model %s version %lld: %s, %d features at %.0f fps, %d tokens, window %d, token prior: %s\n",
      info->name().c_str(), static_cast<long long>(info->version()), info->kind().c_str(),
      info->dim(), info->fps(), info->codebook_size(), info->window(),
      info->has_token_prior() ? "yes" : "no");
  std::printf(
      "default tokens: %s (%s); autoregressive top-k %d, temperature %g, token lengths: %s; "
      "sources: %s\n",
      info->default_token_source().c_str(),
      info->default_token_source_measured() ? "the best on held-out takes, measured by "
                                              "undriven-train mode"
                                            : "built in: this version records no choice",
      info->default_top_k(), info->default_temperature(),
      info->default_ar_segments() == "clip" ? "the policy's clip" : "the data's",
      absl::StrJoin(info->token_sources(), ", ").c_str());
  if (info->actions_size() + info->styles_size() > 0) {
    std::printf("labels: %d actions, %d %s (undriven labels lists them)\n", info->actions_size(),
                info->styles_size(), info->kind() == "face" ? "emotions" : "styles");
  }
  std::printf("step: %s, %s, %lld multiply-adds per frame\n",
              info->window_rank() == 0 && info->hidden_rank() == 0
                  ? "exact"
                  : absl::StrCat("low rank (window rank ", info->window_rank(), ", hidden rank ",
                                 info->hidden_rank(), ")")
                        .c_str(),
              info->step_precision().empty() ? "fp32" : info->step_precision().c_str(),
              static_cast<long long>(info->step_macs_per_frame()));
  return absl::OkStatus();
}

// `undriven labels`: what a client may ask for by name.
absl::Status Labels(MotionClient& client, const std::string& model) {
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(model);
  if (!info.ok()) return FromServer(info.status());
  if (info->actions_size() + info->styles_size() == 0) {
    std::printf("model %s version %lld has no labels (undriven-train labels adds them)\n",
                info->name().c_str(), static_cast<long long>(info->version()));
    return absl::OkStatus();
  }
  auto print = [](const char* what, const google::protobuf::RepeatedPtrField<v1::Label>& ls) {
    std::printf("%s (%d):\n", what, ls.size());
    for (const v1::Label& l : ls)
      std::printf("  %-24s %5.1f %% of the training frames\n", l.name().c_str(), 100 * l.share());
  };
  std::printf("model %s version %lld\n", info->name().c_str(),
              static_cast<long long>(info->version()));
  if (info->actions_size() > 0) print("actions (--action)", info->actions());
  if (info->styles_size() > 0)
    print(info->kind() == "face" ? "emotions (--style)" : "styles (--style)", info->styles());
  return absl::OkStatus();
}

// `undriven tokens`: the token catalogue, one line per token.
absl::Status Tokens(MotionClient& client, const std::string& model) {
  absl::StatusOr<v1::TokenCatalogue> c = client.GetTokenCatalogue(model);
  if (!c.ok()) return FromServer(c.status());
  std::printf("model %s version %lld: %d tokens\n", c->model().c_str(),
              static_cast<long long>(c->version()), c->tokens_size());
  for (const v1::TokenEntry& t : c->tokens())
    std::printf("token %3d  %s\n", t.token(), t.summary().c_str());
  return absl::OkStatus();
}

// `undriven encode --file=F`: the tokens of a Live Link Face CSV (faces) or
// a BVH on the model's rig (bodies), as segments ready for `push`.
absl::Status Encode(MotionClient& client, const std::string& model, const std::string& file) {
  if (file.empty()) return absl::InvalidArgumentError("encode needs --file (a .csv or .bvh take)");
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo(model);
  if (!info.ok()) return FromServer(info.status());
  absl::StatusOr<MotionClip> clip = ReadTake(*info, file);
  if (!clip.ok()) return clip.status();
  const FeatureSpec spec = SpecFromInfo(*info, info->fps());
  const Eigen::MatrixXf& x = clip->frames;
  std::vector<float> values(x.data(), x.data() + x.size());
  absl::StatusOr<std::vector<int>> tokens = client.EncodeFrames(model, values);
  if (!tokens.ok()) return FromServer(tokens.status());
  // Runs of equal tokens as token:frames segments.
  std::string segs;
  for (size_t i = 0; i < tokens->size();) {
    size_t j = i;
    while (j < tokens->size() && (*tokens)[j] == (*tokens)[i]) ++j;
    absl::StrAppend(&segs, segs.empty() ? "" : ",", (*tokens)[i], ":", j - i);
    i = j;
  }
  std::fprintf(stderr, "%s: %zu frames at %.0f fps\n", file.c_str(), tokens->size(), spec.fps);
  std::printf("%s\n", segs.c_str());
  return absl::OkStatus();
}

absl::Status Reload(MotionClient& client, const std::string& model) {
  std::string why;
  const std::string admin = AdminAddress(&why);
  std::fprintf(stderr, "reload: asking %s (%s)\n", admin.c_str(), why.c_str());
  absl::StatusOr<v1::ReloadResponse> r = client.Reload(model, absl::GetFlag(FLAGS_force));
  if (!r.ok() && r.status().code() == absl::StatusCode::kUnavailable) {
    return absl::UnavailableError(
        absl::StrCat("no admin service at ", admin, " (", r.status().message(),
                     "); the server's log names its admin address ('admin on ...'): pass it as "
                     "--admin_server=HOST:PORT"));
  }
  if (!r.ok()) return FromServer(r.status());
  for (const auto& x : r->results()) {
    std::printf("%s: version %lld (%s)\n", x.model().c_str(), static_cast<long long>(x.version()),
                x.outcome().c_str());
  }
  return absl::OkStatus();
}

// `undriven health`: grpc.health.v1 Check (service "" = the whole server),
// for container health checks: OK only when SERVING.
absl::Status Health() {
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> creds = ChannelCredentials(
      {absl::GetFlag(FLAGS_tls_ca), absl::GetFlag(FLAGS_tls_cert), absl::GetFlag(FLAGS_tls_key)});
  if (!creds.ok()) return absl::InvalidArgumentError(creds.status().message());
  auto stub =
      grpc::health::v1::Health::NewStub(grpc::CreateChannel(absl::GetFlag(FLAGS_server), *creds));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(3));
  grpc::health::v1::HealthCheckRequest req;
  req.set_service(absl::GetFlag(FLAGS_model));
  grpc::health::v1::HealthCheckResponse resp;
  if (grpc::Status s = stub->Check(&ctx, req, &resp); !s.ok()) return FromServer(FromGrpc(s));
  const std::string name = grpc::health::v1::HealthCheckResponse::ServingStatus_Name(resp.status());
  std::printf("%s\n", name.c_str());
  if (resp.status() != grpc::health::v1::HealthCheckResponse::SERVING)
    return absl::UnavailableError(absl::StrCat(absl::GetFlag(FLAGS_server), " is ", name));
  return absl::OkStatus();
}

}  // namespace undriven
