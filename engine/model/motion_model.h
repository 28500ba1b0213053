// A motion model: everything one checkpoint holds for making motion, loaded
// once and shared read-only by every user (llama.cpp's model / context split:
// this is the model; PolicyState and a TokenSource are a session's context).
//
//   feature spec + normalisation   what a frame is, and its raw units
//   VQ-VAE                         the token space (always present)
//   low-level policy               frames from tokens (optional: a VQ-VAE-only
//                                  checkpoint has none)
//   token prior                    the autoregressive high-level policy and the
//                                  data's token frequencies (optional)
//
// LoadMotionModel is the one loader: the server, undriven-eval and the
// benchmarks go through it, and MakeTokenSource is the one place that decides
// which high-level policy a user gets. Immutable and thread-safe once loaded.
#ifndef UNDRIVEN_ENGINE_MODEL_MOTION_MODEL_H_
#define UNDRIVEN_ENGINE_MODEL_MOTION_MODEL_H_

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/data/body_kinematics.h"
#include "engine/data/dataset.h"
#include "engine/model/output_stage.h"
#include "engine/nn/packed_mlp.h"
#include "engine/policy/policy.h"
#include "engine/tokens/label_library.h"
#include "engine/tokens/token_prior.h"
#include "engine/tokens/token_source.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {

// The high-level policies (paper sec. 4.3) a model can feed a session with.
enum class TokenSourceKind {
  kUniform,         // a uniformly random token every clip_frames (the paper's random policy)
  kDataFrequency,   // random, drawn by how often the training data uses each token
  kAutoregressive,  // the token prior, top-k sampled, durations from the data
  kClips,           // the training takes' token sequences replayed (label_library.h);
                    // the one source that takes an action and a style
};
const char* TokenSourceKindName(TokenSourceKind kind);
// "uniform", "data_frequency", "autoregressive" or "clips"; InvalidArgument otherwise.
absl::StatusOr<TokenSourceKind> ParseTokenSourceKind(const std::string& name);

// The checkpoint key where `undriven-train mode` records the token source that
// scored best on held-out takes (what sessions get unless they ask otherwise).
inline constexpr char kDefaultSourceKey[] = "serve.default_source";
// Where it records the autoregressive source's best top-k.
inline constexpr char kDefaultTopKKey[] = "serve.top_k";
// And its best sampling temperature (logits divided by it; 1 = the prior's own).
inline constexpr char kDefaultTemperatureKey[] = "serve.temperature";
// The most a temperature may be: far above it the prior is uniform sampling.
inline constexpr double kMaxTemperature = 100;
// And how long its tokens last: "data" (each segment's length drawn from the
// training data's segment durations) or "clip" (clip_frames, as random
// tokens and the policy's training do). Absent: "data".
inline constexpr char kDefaultSegmentsKey[] = "serve.ar_segments";

// How long each autoregressive token lasts.
enum class SegmentLengths {
  kModel,  // the model's recorded choice (kDefaultSegmentsKey)
  kData,   // drawn from the training data's segment durations
  kClip,   // clip_frames
};
const char* SegmentLengthsName(SegmentLengths s);  // "model", "data", "clip"

// One token source's held-out score (FD-5 + FD-10 as streamed, lower is
// better) from two rollout seeds.
struct SourceScore {
  TokenSourceKind kind;
  double seed1 = 0, seed2 = 0;
  double mean() const { return (seed1 + seed2) / 2; }
  double spread() const { return seed1 > seed2 ? seed1 - seed2 : seed2 - seed1; }
};
struct SourceChoice {
  TokenSourceKind kind;
  std::string why;  // one line for the trainer's log
};
// The default token source `undriven-train mode` records. Sources are taken
// clips tokens first where the model has them (the takes' own sequences: the
// body does one real action at a time), then simplest first — uniform tokens
// (the paper's random high-level policy),
// data-frequency, autoregressive (a prior plus a searched temperature and
// token length) — and a later one replaces the choice so far only when its
// mean is lower by more than the larger seed-to-seed spread of the two: a
// difference the measurement cannot tell from noise keeps the simpler source.
// `scores` must not be empty.
SourceChoice ChooseDefaultSource(const std::vector<SourceScore>& scores);

struct TokenSourceOptions {
  TokenSourceKind kind = TokenSourceKind::kUniform;
  int clip_frames = 20;    // random kinds: frames per token
  int top_k = 5;           // autoregressive: sample among the k likeliest
  double temperature = 1;  // autoregressive: their logits divided by this (> 0)
  int first_token = 0;     // autoregressive: the history it starts from
  SegmentLengths segments = SegmentLengths::kModel;  // autoregressive: token lengths
  uint64_t seed = 0;
  // Clips: the takes of this action and style (empty = any; a face's
  // emotion is its style), and how they play (its seed is `seed`).
  // An unknown label is InvalidArgument listing the model's.
  std::string action = {}, style = {};
  ClipTokenOptions clips = IdleClipOptions();
};

struct MotionModelOptions {
  // The policy's step: inference kernel and weight precision.
  PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto;
  PackedMlp::Precision weights = PackedMlp::Precision::kFp32;
  // The policy's low-rank serving form (policy.h; zeros: exact). A rank the
  // policy cannot use is InvalidArgument naming its range.
  LowLevelPolicy::LowRank low_rank = {};
  // FailedPrecondition when the checkpoint has no low-level policy (serving).
  bool require_policy = false;
};

class MotionModel {
 public:
  const FeatureSpec& spec() const { return spec_; }
  const NormStats& norm() const { return norm_; }
  int dim() const { return spec_.dim(); }
  const VqVae& vqvae() const { return *vqvae_; }
  int codebook_size() const { return vqvae_->codebook_size(); }
  // Null when the checkpoint holds no low-level policy.
  const std::shared_ptr<const LowLevelPolicy>& policy() const { return policy_; }
  bool has_policy() const { return policy_ != nullptr; }
  // Null when the checkpoint holds no token prior.
  const std::shared_ptr<const TokenPrior>& prior() const { return prior_; }
  bool has_prior() const { return prior_ != nullptr; }
  // The training takes' token sequences and labels (label_library.h); null
  // when the checkpoint has none (`undriven-train labels` adds them).
  const std::shared_ptr<const LabelLibrary>& labels() const { return labels_; }
  // Past frames the policy looks at (0 without a policy).
  int window() const { return policy_ ? policy_->config().window : 0; }

  // What makes streamed frames valid (output_stage.h): the checkpoint's
  // output stats, or, without them, the policy's range (the VQ-VAE's
  // normalisation's constant channels without a policy).
  const std::shared_ptr<const OutputStats>& output_stats() const { return output_stats_; }
  // Whether the checkpoint carried fitted output stats (feet, blinks).
  bool has_fitted_output() const { return fitted_output_; }
  // Bodies: forward kinematics of the rig (null for faces).
  const std::shared_ptr<const BodyKinematics>& kinematics() const { return kinematics_; }
  // A stream's output stage.
  OutputStage MakeOutputStage(uint64_t seed) const;

  // Whether this model can make `kind` (the prior's kinds need a prior that
  // carries what they use).
  bool Supports(TokenSourceKind kind) const;
  // The kinds Supports() accepts, in enum order.
  std::vector<TokenSourceKind> SupportedTokenSources() const;
  // What sessions get by default: the checkpoint's recorded choice
  // (kDefaultSourceKey) where the model supports it, else uniform (the
  // paper's random policy). `default_source_recorded` says which.
  TokenSourceKind default_source() const { return default_source_; }
  bool default_source_recorded() const { return default_source_recorded_; }
  // Autoregressive sampling's top-k when a session does not say: the
  // recorded one (kDefaultTopKKey), else 5.
  int default_top_k() const { return default_top_k_; }
  // Its temperature likewise (kDefaultTemperatureKey, else 1).
  double default_temperature() const { return default_temperature_; }
  // Its token lengths likewise (kDefaultSegmentsKey, else kData); never kModel.
  SegmentLengths default_segments() const { return default_segments_; }
  // A new high-level policy; FailedPrecondition (naming the model's missing
  // part) when unsupported, InvalidArgument for bad options.
  absl::StatusOr<std::unique_ptr<TokenSource>> MakeTokenSource(
      const TokenSourceOptions& options) const;

  // A way into token `to` from token `from`: `steps` tokens whose decoded
  // frames are the nearest to evenly spaced points on the straight line
  // between theirs (repeats merged), `frames` frames each. What a pushed
  // action plays first, so that the policy walks into the action's first
  // pose instead of jumping at it. Empty when from == to or a token is out of
  // range.
  std::vector<std::pair<int, int>> TokenBridge(int from, int to, int steps, int frames) const;
  // The squared distance between two tokens' decoded frames (normalised
  // units); 0 for a token out of range.
  double TokenDistance(int a, int b) const;

  // Running sessions may move from `other` to this model only if these match:
  // features, frame rate, codebook size and window.
  bool CompatibleWith(const MotionModel& other) const;

  // Faces: the model that makes the head channels (HeadYaw/Pitch/Roll), or
  // null. A face model trained on takes without head motion can carry a
  // head-pose model of its own (kHeadModelKey; `undriven-train head`): its
  // streams then take those channels from it (head_motion.h), the rest from
  // this model's policy.
  const std::shared_ptr<const MotionModel>& head() const { return head_; }
  // Where head()'s channels (in its order) are in this model's frames.
  const std::array<int, 3>& head_channels() const { return head_channels_; }
  // The head's tokens: kHeadSourceKey / kHeadTopKKey where recorded, else
  // the head model's own default source and top-k.
  TokenSourceKind head_source() const { return head_source_; }
  int head_top_k() const { return head_top_k_; }

 private:
  friend absl::StatusOr<std::shared_ptr<const MotionModel>> LoadMotionModel(
      const Checkpoint&, const MotionModelOptions&);
  MotionModel() = default;

  FeatureSpec spec_;
  NormStats norm_;
  std::shared_ptr<const VqVae> vqvae_;
  Eigen::MatrixXf token_frames_;  // d x K: each token's decoded frame, normalised
  std::shared_ptr<const LowLevelPolicy> policy_;
  std::shared_ptr<const TokenPrior> prior_;
  std::shared_ptr<const LabelLibrary> labels_;
  std::shared_ptr<const OutputStats> output_stats_;
  std::shared_ptr<const BodyKinematics> kinematics_;
  std::shared_ptr<const Eigen::Matrix2Xf> token_root_velocity_;  // bodies: 2 x K, raw units
  bool fitted_output_ = false;
  TokenSourceKind default_source_ = TokenSourceKind::kUniform;
  bool default_source_recorded_ = false;
  int default_top_k_ = 5;
  double default_temperature_ = 1;
  SegmentLengths default_segments_ = SegmentLengths::kData;
  std::shared_ptr<const MotionModel> head_;
  std::array<int, 3> head_channels_ = {-1, -1, -1};
  TokenSourceKind head_source_ = TokenSourceKind::kUniform;
  int head_top_k_ = 5;
};

// The config key holding an embedded head-pose model (a whole encoded
// checkpoint; see MotionModel::head()).
inline constexpr char kHeadModelKey[] = "head_model.checkpoint";
// The head model's token source and autoregressive top-k for the streams'
// heads (optional; `undriven-train head --head_tokens --head_top_k`).
inline constexpr char kHeadSourceKey[] = "head_model.source";
inline constexpr char kHeadTopKKey[] = "head_model.top_k";

// What a checkpoint holds, without loading it.
bool CheckpointHasPolicy(const Checkpoint& ckpt);
bool CheckpointHasTokenPrior(const Checkpoint& ckpt);

// Builds the model from a checkpoint. InvalidArgument for inconsistent parts
// (a prior over another codebook, a policy over other features).
absl::StatusOr<std::shared_ptr<const MotionModel>> LoadMotionModel(
    const Checkpoint& ckpt, const MotionModelOptions& options = {});
// The head-pose model embedded in a face checkpoint (`bytes`: an encoded
// checkpoint, kHeadModelKey's value): a policy over HeadYaw/Pitch/Roll at the
// face's frame rate. InvalidArgument naming kHeadModelKey otherwise.
absl::StatusOr<std::shared_ptr<const MotionModel>> LoadHeadModel(
    const MotionModel& face, absl::string_view bytes, const MotionModelOptions& options = {});
// Reads `path` (a model.ckpt) and builds the model; errors name the file.
absl::StatusOr<std::shared_ptr<const MotionModel>> LoadMotionModel(
    const std::string& path, const MotionModelOptions& options = {});

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_MOTION_MODEL_H_
