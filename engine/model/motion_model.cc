#include "engine/model/motion_model.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "engine/data/head_pose.h"

namespace undriven {

const char* TokenSourceKindName(TokenSourceKind kind) {
  switch (kind) {
    case TokenSourceKind::kUniform:
      return "uniform";
    case TokenSourceKind::kDataFrequency:
      return "data_frequency";
    case TokenSourceKind::kAutoregressive:
      return "autoregressive";
    case TokenSourceKind::kClips:
      return "clips";
  }
  return "?";
}

SourceChoice ChooseDefaultSource(const std::vector<SourceScore>& scores) {
  // Clips first (the training takes' own token sequences: a tie keeps the
  // body doing one real action at a time, RESULTS §11), then simplest
  // first: uniform, data-frequency, autoregressive (the enum's order).
  auto rank = [](TokenSourceKind k) {
    return k == TokenSourceKind::kClips ? -1 : static_cast<int>(k);
  };
  std::vector<const SourceScore*> order;
  for (const SourceScore& s : scores) order.push_back(&s);
  std::stable_sort(order.begin(), order.end(), [&](const SourceScore* a, const SourceScore* b) {
    return rank(a->kind) < rank(b->kind);
  });
  const SourceScore* best = order.front();
  std::vector<std::string> why;
  for (size_t i = 1; i < order.size(); ++i) {
    const SourceScore* s = order[i];
    const double gain = best->mean() - s->mean();
    const double noise = std::max(best->spread(), s->spread());
    if (gain > noise) {
      why.push_back(absl::StrFormat("%s %.2f below %s (seeds' difference %.2f)",
                                    TokenSourceKindName(s->kind), gain,
                                    TokenSourceKindName(best->kind), noise));
      best = s;
    } else if (gain > 0) {
      why.push_back(absl::StrFormat(
          "%s is lower by %.2f than %s, within the seeds' difference %.2f",
          TokenSourceKindName(s->kind), gain, TokenSourceKindName(best->kind), noise));
    }
  }
  if (why.empty()) return {best->kind, "lowest FD-5 + FD-10"};
  return {best->kind,
          absl::StrCat(absl::StrJoin(why, "; "), ": ", TokenSourceKindName(best->kind), " chosen")};
}

const char* SegmentLengthsName(SegmentLengths s) {
  switch (s) {
    case SegmentLengths::kModel:
      return "model";
    case SegmentLengths::kData:
      return "data";
    case SegmentLengths::kClip:
      return "clip";
  }
  return "?";
}

absl::StatusOr<TokenSourceKind> ParseTokenSourceKind(const std::string& name) {
  for (TokenSourceKind k : {TokenSourceKind::kUniform, TokenSourceKind::kDataFrequency,
                            TokenSourceKind::kAutoregressive, TokenSourceKind::kClips}) {
    if (name == TokenSourceKindName(k)) return k;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown token source '", name,
                   "': must be uniform, data_frequency, autoregressive or clips"));
}

bool CheckpointHasPolicy(const Checkpoint& ckpt) { return ckpt.config.count("policy.dim") != 0; }
bool CheckpointHasTokenPrior(const Checkpoint& ckpt) {
  return ckpt.config.count("prior.codebook_size") != 0;
}

bool MotionModel::Supports(TokenSourceKind kind) const {
  switch (kind) {
    case TokenSourceKind::kUniform:
      return true;
    case TokenSourceKind::kDataFrequency:
      return prior_ && !prior_->unigram().empty();
    case TokenSourceKind::kAutoregressive:
      return prior_ != nullptr;
    case TokenSourceKind::kClips:
      return labels_ != nullptr;
  }
  return false;
}

std::vector<TokenSourceKind> MotionModel::SupportedTokenSources() const {
  std::vector<TokenSourceKind> out;
  for (TokenSourceKind k : {TokenSourceKind::kUniform, TokenSourceKind::kDataFrequency,
                            TokenSourceKind::kAutoregressive, TokenSourceKind::kClips}) {
    if (Supports(k)) out.push_back(k);
  }
  return out;
}

absl::StatusOr<std::unique_ptr<TokenSource>> MotionModel::MakeTokenSource(
    const TokenSourceOptions& o) const {
  if (o.kind == TokenSourceKind::kClips) {
    if (!labels_) {
      return absl::FailedPreconditionError(
          "clips tokens (and actions and styles) need the training takes' token sequences, and "
          "this model has none; add them with 'undriven-train labels'");
    }
    absl::StatusOr<std::vector<int>> pool = labels_->Select(o.action, o.style);
    if (!pool.ok()) return pool.status();
    ClipTokenOptions c = o.clips;
    c.seed = o.seed;
    return std::unique_ptr<TokenSource>(new ClipTokens(labels_, *std::move(pool), c));
  }
  if (!o.action.empty() || !o.style.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "an action or style is played from the takes that show it: it needs clips tokens, not ",
        TokenSourceKindName(o.kind)));
  }
  if (!Supports(o.kind)) {
    return absl::FailedPreconditionError(
        absl::StrCat(TokenSourceKindName(o.kind), " tokens need a token prior",
                     o.kind == TokenSourceKind::kDataFrequency ? " with token frequencies" : "",
                     ", and this model has none; train one with 'undriven-train prior'"));
  }
  if (o.clip_frames < 1) return absl::InvalidArgumentError("clip_frames must be >= 1");
  if (o.top_k < 1) return absl::InvalidArgumentError("top_k must be >= 1");
  if (!(o.temperature > 0 && o.temperature <= kMaxTemperature))
    return absl::InvalidArgumentError(
        absl::StrCat("temperature must be in (0, ", kMaxTemperature, "], got ", o.temperature));
  const int K = codebook_size();
  switch (o.kind) {
    case TokenSourceKind::kUniform:
      return std::unique_ptr<TokenSource>(new RandomTokens(K, o.clip_frames, o.seed));
    case TokenSourceKind::kDataFrequency:
      return std::unique_ptr<TokenSource>(
          new RandomTokens(K, o.clip_frames, o.seed, prior_->unigram()));
    case TokenSourceKind::kClips:
      break;  // above
    case TokenSourceKind::kAutoregressive:
      if (o.first_token < 0 || o.first_token >= K) {
        return absl::InvalidArgumentError(
            absl::StrCat("first token ", o.first_token, " is outside [0, ", K, ")"));
      }
      const SegmentLengths seg =
          o.segments == SegmentLengths::kModel ? default_segments_ : o.segments;
      return std::unique_ptr<TokenSource>(
          new AutoregressiveTokens(prior_, o.top_k, o.temperature, o.first_token, o.seed,
                                   seg == SegmentLengths::kClip ? o.clip_frames : 0));
  }
  return absl::InternalError("unknown token source kind");
}

std::vector<std::pair<int, int>> MotionModel::TokenBridge(int from, int to, int steps,
                                                          int frames) const {
  std::vector<std::pair<int, int>> out;
  const int K = static_cast<int>(token_frames_.cols());
  if (from == to || from < 0 || to < 0 || from >= K || to >= K || steps < 1 || frames < 1)
    return out;
  const Eigen::VectorXf a = token_frames_.col(from), b = token_frames_.col(to);
  for (int s = 1; s <= steps; ++s) {
    const float t = static_cast<float>(s) / static_cast<float>(steps + 1);
    const Eigen::VectorXf p = a + t * (b - a);
    Eigen::Index best = 0;
    (token_frames_.colwise() - p).colwise().squaredNorm().minCoeff(&best);
    const int token = static_cast<int>(best);
    if (token == from || token == to) continue;
    if (!out.empty() && out.back().first == token) {
      out.back().second += frames;
    } else {
      out.emplace_back(token, frames);
    }
  }
  return out;
}

double MotionModel::TokenDistance(int a, int b) const {
  const int K = static_cast<int>(token_frames_.cols());
  if (a < 0 || b < 0 || a >= K || b >= K) return 0;
  return (token_frames_.col(a) - token_frames_.col(b)).squaredNorm();
}

OutputStage MotionModel::MakeOutputStage(uint64_t seed) const {
  return OutputStage(output_stats_, kinematics_, spec_.fps, seed, token_root_velocity_);
}

namespace {

// Without fitted stats: the range the policy clamps to (its training data's,
// normalised) and the constant channels exactly.
OutputStats RangeOnlyStats(const NormStats& norm, const LowLevelPolicy* policy) {
  OutputStats s;
  const int d = norm.dim();
  s.lo = Eigen::VectorXf::Constant(d, -std::numeric_limits<float>::max());
  s.hi = Eigen::VectorXf::Constant(d, std::numeric_limits<float>::max());
  if (policy != nullptr) {
    s.lo = policy->lo().cwiseProduct(norm.std) + norm.mean;
    s.hi = policy->hi().cwiseProduct(norm.std) + norm.mean;
  }
  for (int i = 0; i < d; ++i)
    if (norm.constant[i]) s.lo[i] = s.hi[i] = norm.mean[i];
  return s;
}

// A recorded count, `key`, into *out when the checkpoint has it: an integer
// in [1, hi], or InvalidArgument naming the key and what it holds.
absl::Status ReadRecordedCount(const Checkpoint& ckpt, const char* key, int hi, int* out) {
  const auto it = ckpt.config.find(key);
  if (it == ckpt.config.end()) return absl::OkStatus();
  absl::StatusOr<int64_t> v = ckpt.GetInt(key);
  if (!v.ok() || *v < 1 || *v > hi) {
    return absl::InvalidArgumentError(
        absl::StrCat(key, " must be 1..", hi, ", got '", it->second, "'"));
  }
  *out = static_cast<int>(*v);
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::shared_ptr<const MotionModel>> LoadHeadModel(
    const MotionModel& face, absl::string_view bytes, const MotionModelOptions& options) {
  auto bad = [](absl::string_view why) {
    return absl::InvalidArgumentError(
        absl::StrCat("the embedded head model (", kHeadModelKey, ") ", why));
  };
  if (face.spec().kind != MotionKind::kFace) return bad("is only for face models");
  for (const char* c : kHeadChannels) {
    if (std::find(face.spec().names.begin(), face.spec().names.end(), c) == face.spec().names.end())
      return bad(absl::StrCat("needs a ", c, " channel in the face model"));
  }
  absl::StatusOr<Checkpoint> ckpt = DecodeCheckpoint(bytes, "head model");
  if (!ckpt.ok()) return bad(absl::StrCat("is unreadable: ", ckpt.status().message()));
  if (ckpt->config.count(kHeadModelKey)) return bad("has a head model of its own");
  if (ckpt->spec.names !=
      std::vector<std::string>(std::begin(kHeadChannels), std::end(kHeadChannels))) {
    return bad(absl::StrCat("must have the features HeadYaw, HeadPitch, HeadRoll; it has ",
                            absl::StrJoin(ckpt->spec.names, ", ")));
  }
  if (ckpt->spec.fps != face.spec().fps) {
    return bad(
        absl::StrCat("runs at ", ckpt->spec.fps, " fps, the face model at ", face.spec().fps));
  }
  MotionModelOptions o = options;
  o.require_policy = true;
  absl::StatusOr<std::shared_ptr<const MotionModel>> head = LoadMotionModel(*ckpt, o);
  if (!head.ok()) return bad(head.status().message());
  return head;
}

bool MotionModel::CompatibleWith(const MotionModel& other) const {
  return spec_.names == other.spec_.names && spec_.fps == other.spec_.fps &&
         codebook_size() == other.codebook_size() && window() == other.window();
}

absl::StatusOr<std::shared_ptr<const MotionModel>> LoadMotionModel(
    const Checkpoint& ckpt, const MotionModelOptions& options) {
  const bool has_policy = CheckpointHasPolicy(ckpt);
  if (options.require_policy && !has_policy) {
    return absl::FailedPreconditionError(
        absl::StrCat("the checkpoint has no low-level policy (model type '", ckpt.model_type,
                     "'); train one with 'undriven-train policy'"));
  }
  std::shared_ptr<MotionModel> m(new MotionModel());
  m->spec_ = ckpt.spec;
  m->norm_ = ckpt.norm;
  if (has_policy) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> p =
        LowLevelPolicy::FromCheckpoint(ckpt, options.kernel, options.weights, options.low_rank);
    if (!p.ok()) return p.status();
    m->policy_ = *std::move(p);
    m->vqvae_ = m->policy_->vqvae_ptr();
  } else {
    absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
    if (!vq.ok()) return vq.status();
    m->vqvae_ = std::make_shared<const VqVae>(*std::move(vq));
  }
  if (CheckpointHasTokenPrior(ckpt)) {
    absl::StatusOr<std::shared_ptr<const TokenPrior>> prior = TokenPrior::FromCheckpoint(ckpt);
    if (!prior.ok()) return prior.status();
    if ((*prior)->codebook_size() != m->codebook_size()) {
      return absl::InvalidArgumentError(
          absl::StrCat("the token prior has ", (*prior)->codebook_size(), " tokens and the VQ-VAE ",
                       m->codebook_size()));
    }
    m->prior_ = *std::move(prior);
  }
  {
    std::vector<int> all(m->codebook_size());
    for (int k = 0; k < m->codebook_size(); ++k) all[k] = k;
    m->token_frames_ = m->vqvae_->DecodeTokens(all);
  }
  absl::StatusOr<std::shared_ptr<const LabelLibrary>> labels =
      LabelLibrary::FromCheckpoint(ckpt, m->codebook_size());
  if (!labels.ok()) return labels.status();
  m->labels_ = *std::move(labels);
  absl::StatusOr<std::optional<OutputStats>> out = LoadOutputStats(ckpt);
  if (!out.ok()) return out.status();
  m->fitted_output_ = out->has_value();
  m->output_stats_ = std::make_shared<const OutputStats>(
      out->has_value() ? **std::move(out) : RangeOnlyStats(m->norm_, m->policy_.get()));
  if (auto it = ckpt.config.find(kDefaultSourceKey); it != ckpt.config.end()) {
    absl::StatusOr<TokenSourceKind> k = ParseTokenSourceKind(it->second);
    if (!k.ok())
      return absl::InvalidArgumentError(
          absl::StrCat(kDefaultSourceKey, ": ", k.status().message()));
    if (!m->Supports(*k)) {
      return absl::InvalidArgumentError(absl::StrCat(
          kDefaultSourceKey, " is ", it->second, " but the checkpoint cannot make those tokens (",
          *k == TokenSourceKind::kClips ? "no take sequences"
          : m->prior_                   ? "no token frequencies"
                                        : "no prior",
          ")"));
    }
    m->default_source_ = *k;
    m->default_source_recorded_ = true;
  }
  if (absl::Status s =
          ReadRecordedCount(ckpt, kDefaultTopKKey, m->codebook_size(), &m->default_top_k_);
      !s.ok()) {
    return s;
  }
  if (ckpt.config.count(kDefaultTemperatureKey)) {
    absl::StatusOr<double> t = ckpt.GetDouble(kDefaultTemperatureKey);
    if (!t.ok() || !(*t > 0 && *t <= kMaxTemperature)) {
      return absl::InvalidArgumentError(absl::StrCat(kDefaultTemperatureKey, " must be in (0, ",
                                                     kMaxTemperature, "], got '",
                                                     ckpt.config.at(kDefaultTemperatureKey), "'"));
    }
    m->default_temperature_ = *t;
  }
  if (auto it = ckpt.config.find(kDefaultSegmentsKey); it != ckpt.config.end()) {
    if (it->second == "data") {
      m->default_segments_ = SegmentLengths::kData;
    } else if (it->second == "clip") {
      m->default_segments_ = SegmentLengths::kClip;
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat(kDefaultSegmentsKey, " must be 'data' or 'clip', got '", it->second, "'"));
    }
  }
  if (auto it = ckpt.config.find(kHeadModelKey); it != ckpt.config.end()) {
    absl::StatusOr<std::shared_ptr<const MotionModel>> head =
        LoadHeadModel(*m, it->second, options);
    if (!head.ok()) return head.status();
    m->head_ = *std::move(head);
    m->head_source_ = m->head_->default_source();
    m->head_top_k_ = m->head_->default_top_k();
    if (auto s = ckpt.config.find(kHeadSourceKey); s != ckpt.config.end()) {
      absl::StatusOr<TokenSourceKind> k = ParseTokenSourceKind(s->second);
      if (!k.ok())
        return absl::InvalidArgumentError(absl::StrCat(kHeadSourceKey, ": ", k.status().message()));
      if (!m->head_->Supports(*k)) {
        return absl::InvalidArgumentError(absl::StrCat(kHeadSourceKey, " is ", s->second,
                                                       " but the head model cannot make those "
                                                       "tokens (no token prior or frequencies)"));
      }
      m->head_source_ = *k;
    }
    if (absl::Status s =
            ReadRecordedCount(ckpt, kHeadTopKKey, m->head_->codebook_size(), &m->head_top_k_);
        !s.ok()) {
      return s;
    }
    for (int i = 0; i < 3; ++i) {
      m->head_channels_[static_cast<size_t>(i)] = static_cast<int>(
          std::find(m->spec_.names.begin(), m->spec_.names.end(), kHeadChannels[i]) -
          m->spec_.names.begin());
    }
  }
  if (m->spec_.kind == MotionKind::kBody) {
    absl::StatusOr<BodyRig> rig = BodyRigFromSpec(m->spec_);
    if (!rig.ok()) return rig.status();
    auto kin = std::make_shared<const BodyKinematics>(*std::move(rig));
    if (kin->FootNames() == m->output_stats_->feet) m->kinematics_ = std::move(kin);
    // Each token's planar root velocity, as the token space decodes it: the
    // output stage's root motion for the token asked for (output_stage.h).
    std::vector<int> all(static_cast<size_t>(m->codebook_size()));
    for (size_t k = 0; k < all.size(); ++k) all[k] = static_cast<int>(k);
    Eigen::MatrixXf decoded = m->vqvae_->DecodeTokens(all);
    m->norm_.Denormalize(&decoded);
    m->token_root_velocity_ = std::make_shared<const Eigen::Matrix2Xf>(decoded.middleRows(1, 2));
  }
  return std::shared_ptr<const MotionModel>(std::move(m));
}

absl::StatusOr<std::shared_ptr<const MotionModel>> LoadMotionModel(
    const std::string& path, const MotionModelOptions& options) {
  absl::StatusOr<Checkpoint> ckpt = ReadCheckpointFile(path);
  if (!ckpt.ok()) return ckpt.status();
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(*ckpt, options);
  if (!m.ok())
    return absl::Status(m.status().code(), absl::StrCat(path, ": ", m.status().message()));
  return m;
}

}  // namespace undriven
