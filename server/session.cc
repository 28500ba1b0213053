#include "server/session.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "server/crowd.h"

namespace undriven {

// A pushed action's way in (MotionModel::TokenBridge).
constexpr int kBridgeTokens = 3;
constexpr int kBridgeTokenFrames = 4;

undriven::v1::Mode HeaderMode(const SessionOptions& o) {
  if (o.client_tokens) return undriven::v1::MODE_TOKENS;
  switch (o.source) {
    case TokenSourceChoice::kAutoregressive:
      return undriven::v1::MODE_AUTO_AUTOREGRESSIVE;
    case TokenSourceChoice::kClips:
      return undriven::v1::MODE_AUTO_CLIPS;
    default:
      return undriven::v1::MODE_AUTO_RANDOM;
  }
}

undriven::v1::StreamHeader MakeStreamHeader(const std::string& id_, const ServableModel& model,
                                            double fps_, const SessionOptions& options_) {
  const ServableModel* model_ = &model;
  undriven::v1::StreamHeader h;
  h.set_session_id(id_);
  const MotionModel& m = *model_->model;
  h.set_model_name(model_->name);
  h.set_model_version(model_->version);
  for (const std::string& n : m.spec().names) h.add_feature_names(n);
  h.set_dim(m.dim());
  h.set_fps(fps_);
  h.set_codebook_size(m.codebook_size());
  h.set_kind(MotionKindName(m.spec().kind));
  h.set_mode(HeaderMode(options_));
  h.set_seed(options_.seed);
  h.set_token_draw(options_.source == TokenSourceChoice::kDataFrequency
                       ? undriven::v1::TOKEN_DRAW_DATA_FREQUENCY
                       : undriven::v1::TOKEN_DRAW_UNIFORM);
  return h;
}

Session::Session(std::string id, SessionOptions options, std::shared_ptr<const ServableModel> model,
                 int outbox_capacity, absl::Time now)
    : id_(std::move(id)),
      options_(std::move(options)),
      fps_(options_.fps > 0 ? options_.fps : model->model->spec().fps),
      codebook_size_(model->model->codebook_size()),
      model_(std::move(model)),
      start_(now),
      lead_(options_.unpaced ? 0 : std::max(options_.frames_per_message, 1) - 1),
      send_group_(options_.unpaced
                      ? 1
                      : std::min(std::max(options_.frames_per_message, 1), outbox_capacity)),
      live_("session", "", now),
      outbox_(model_->model->dim(), outbox_capacity, fps_) {
  const MotionModel& m = *model_->model;
  Rng seeder(options_.seed);
  int first_token = static_cast<int>(seeder.Below(m.codebook_size()));
  // Tokens asked for at creation play from the first frame.
  if (options_.client_tokens && !options_.initial_tokens.empty()) {
    scripted_.Push(options_.initial_tokens, false);
    first_token = options_.initial_tokens.front().first;
  }
  MotionStream::Options so;
  so.window = options_.initial_frames;
  if (so.window.cols() > 0) m.norm().Normalize(&so.window);
  so.policy_seed = seeder.Next();
  so.first_token = first_token;
  last_token_ = first_token;
  output_seed_ = seeder.Next();
  so.output_seed = output_seed_;
  so.root_motion = RootMotionOfSource();
  so.head_seed = output_seed_ ^ 0x4ead;
  so.head_initial = options_.initial_frames;
  stream_.emplace(m, so);
  // The source that plays (an auto session's), or between the client's tokens.
  MakeAutoSource(options_.source, first_token);
  {
    absl::MutexLock l(&mu_);
    push_model_ = model_->model;
    if (!options_.initial_channels.channels.empty()) {
      // Checked when the request was: fewer than kMaxPending samples, in order.
      (void)driven_.Push(options_.initial_channels,
                         static_cast<double>(options_.first_sequence) / fps_);
    }
  }
  model_version_ = model_->version;
  if (!options_.crowd_member) header_ = MakeStreamHeader(id_, *model_, fps_, options_);
}

void Session::MakeAutoSource(TokenSourceChoice source, int first_token) {
  const MotionModel& m = *model_->model;
  TokenSourceOptions o;
  o.seed = options_.seed * 0x9E3779B97F4A7C15ull + 7;
  o.clip_frames = options_.clip_frames;
  o.top_k = options_.top_k;
  o.temperature = options_.temperature;
  o.first_token = first_token;
  if (source == TokenSourceChoice::kClips && m.Supports(TokenSourceKind::kClips)) {
    o.kind = TokenSourceKind::kClips;
    o.action = options_.action;
    o.style = options_.style;
    absl::StatusOr<std::unique_ptr<TokenSource>> src = m.MakeTokenSource(o);
    // Checked when the session was created; a later version that lacks the
    // label keeps the source it has (its tokens fit: same codebook).
    if (src.ok()) {
      auto_source_ = *std::move(src);
      return;
    }
    if (auto_source_) return;
  }
  // Autoregressive where the model has a prior (checked at creation; a later
  // version without one falls back to random), data-frequency random where
  // asked for and known, else uniform (also under kHold, which draws none).
  o.kind =
      source == TokenSourceChoice::kAutoregressive && m.Supports(TokenSourceKind::kAutoregressive)
          ? TokenSourceKind::kAutoregressive
      : source == TokenSourceChoice::kDataFrequency && m.Supports(TokenSourceKind::kDataFrequency)
          ? TokenSourceKind::kDataFrequency
          : TokenSourceKind::kUniform;
  absl::StatusOr<std::unique_ptr<TokenSource>> src = m.MakeTokenSource(o);
  // Every option was validated when the session was created.
  auto_source_ =
      src.ok() ? *std::move(src) : std::make_unique<RandomTokens>(m.codebook_size(), 20, o.seed);
}

bool Session::Attach(FrameSink* sink, absl::Time) {
  absl::MutexLock l(&mu_);
  if (closed_) return false;
  if (sink_ != nullptr && sink_ != sink) sink_->OnReplaced(this);
  sink_ = sink;
  sink_->OnSessionReady(this);
  return true;
}

void Session::Detach(FrameSink* sink, absl::Time now) {
  absl::MutexLock l(&mu_);
  if (sink_ == sink) {
    sink_ = nullptr;
    live_.Unsubscribed(now);
  }
}

absl::Status Session::PushTokens(const std::vector<std::pair<int, int>>& segments, bool replace,
                                 int64_t max_queued_frames, int64_t* queued) {
  const int K = codebook_size_;
  int64_t added = 0;
  for (size_t i = 0; i < segments.size(); ++i) {
    const auto& [token, frames] = segments[i];
    if (token < 0 || token >= K) {
      return absl::InvalidArgumentError(
          absl::StrCat("segment ", i, ": token ", token, " is outside [0, ", K, ")"));
    }
    if (frames <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("segment ", i, ": frames must be > 0, got ", frames));
    }
    added += frames;
  }
  if (!options_.client_tokens) {
    return absl::FailedPreconditionError(absl::StrCat(
        "session ", id_, " is in an auto mode (", kSessionModeNames[SessionModeIndex(options_)],
        "); only MODE_TOKENS sessions take pushed tokens"));
  }
  absl::MutexLock l(&mu_);
  if (closed_) return absl::FailedPreconditionError(absl::StrCat("session ", id_, " is closed"));
  const int64_t after = (replace ? 0 : scripted_.queued_frames()) + added;
  if (after > max_queued_frames) {
    return absl::ResourceExhaustedError(absl::StrCat("token queue would hold ", after,
                                                     " frames; the limit is ", max_queued_frames));
  }
  scripted_.Push(segments, replace);
  *queued = scripted_.queued_frames();
  return absl::OkStatus();
}

absl::StatusOr<int64_t> Session::PushAction(const std::string& action, const std::string& style,
                                            int64_t frames) {
  absl::MutexLock l(&mu_);
  if (closed_) return absl::FailedPreconditionError(absl::StrCat("session ", id_, " is closed"));
  const std::shared_ptr<const LabelLibrary>& labels = push_model_->labels();
  if (!labels) {
    return absl::FailedPreconditionError(
        absl::StrCat("model ", header_.model_name(),
                     " has no labels to play; add them with 'undriven-train labels'"));
  }
  absl::StatusOr<std::vector<int>> pool = labels->Select(action, style);
  if (!pool.ok()) return pool.status();
  ClipTokenOptions c;
  c.once = frames <= 0;
  c.seed = options_.seed * 0x2545F4914F6CDD1Dull + ++actions_pushed_;
  action_ = std::make_unique<ClipTokens>(labels, *std::move(pool), c);
  action_left_ = frames > 0 ? frames : -1;
  // In through a few tokens between where the character is and where the
  // take starts: no push's first frame leaves the idle's p99 (RESULTS §11.4).
  const std::vector<std::pair<int, int>> bridge = push_model_->TokenBridge(
      last_token_, action_->current_token(), kBridgeTokens, kBridgeTokenFrames);
  bridge_.assign(bridge.begin(), bridge.end());
  return frames > 0 ? frames : labels->sequences()[action_->current_sequence()].frames;
}

absl::StatusOr<int> Session::PushChannels(const ChannelPush& push) {
  if (crowd_ != nullptr) {
    return absl::FailedPreconditionError(
        absl::StrCat("session ", id_, " is a crowd's character: drive single sessions"));
  }
  absl::MutexLock l(&mu_);
  if (closed_) return absl::FailedPreconditionError(absl::StrCat("session ", id_, " is closed"));
  const double next = static_cast<double>(options_.first_sequence + frames_generated_) / fps_;
  if (absl::Status s = driven_.Push(push, next); !s.ok()) return s;
  return driven_.pending();
}

void Session::Close(const absl::Status& status) {
  absl::MutexLock l(&mu_);
  if (closed_) return;
  closed_ = true;
  close_status_ = status;
  if (sink_) sink_->OnSessionReady(this);
}

bool Session::closed() const {
  absl::MutexLock l(&mu_);
  return closed_;
}

uint64_t Session::frames_generated() const {
  absl::MutexLock l(&mu_);
  return frames_generated_;
}

int Session::TakeFramesLocked(int max, undriven::v1::FrameChunk* chunk) {
  // Paced groups stay whole when a message catches up on several of them
  // (a slow reader): whole multiples of frames_per_message, until the end.
  if (send_group_ > 1 && !closed_) {
    const int whole = std::min(max, outbox_.size()) / send_group_ * send_group_;
    if (whole > 0) max = whole;
  }
  const int taken = outbox_.TakeInto(max, chunk);
  frames_sent_ += taken;
  if (taken > 0) live_.Read();
  return taken;
}

bool Session::DrainedLocked(absl::Status* status) const {
  if (!closed_ || !outbox_.empty()) return false;
  *status = close_status_;
  return true;
}

Session::Readiness Session::CheckReady(absl::Time now) {
  absl::MutexLock l(&mu_);
  if (closed_) return Readiness::kClosed;
  if (outbox_.full()) {
    // Paced or not: a reader that stopped reading holds its slot only for the stall
    // timeout; with no subscriber at all the idle timeout applies instead.
    live_.Full(now, sink_ != nullptr);
    return Readiness::kFull;
  }
  return Readiness::kReady;
}

bool Session::ShouldClose(absl::Time now, absl::Duration idle_timeout, absl::Duration stall_timeout,
                          absl::Status* status) const {
  absl::MutexLock l(&mu_);
  if (closed_) {
    *status = close_status_;
    return true;
  }
  return live_.Expired(now, sink_ != nullptr, idle_timeout, stall_timeout, fps_, status);
}

const ServableModel& Session::PrepareStep(const std::shared_ptr<const ServableModel>& latest) {
  absl::MutexLock l(&mu_);
  const int proposed = ChooseTokenLocked(latest);  // may move to a new version (and follower)
  if (crowd_ == nullptr && (stream_->driving() || driven_.pending() > 0)) {
    const double t =
        static_cast<double>(options_.first_sequence + static_cast<uint64_t>(frame_index_)) / fps_;
    driven_.At(t, &drive_now_);
    stream_->SetDriven(drive_now_);
  }
  stream_->SetToken(proposed);
  return *model_;
}

int Session::ChooseTokenLocked(const std::shared_ptr<const ServableModel>& latest) {
  const bool scripted = options_.client_tokens && !scripted_.empty();
  const bool boundary = scripted ? scripted_.AtBoundary() : auto_source_->AtBoundary();
  if (boundary && latest && latest.get() != model_.get() && !options_.pin_version &&
      latest->version > model_->version && latest->CompatibleWith(*model_)) {
    SwitchModel(latest);
    model_version_ = model_->version;
  }
  if (action_ && !bridge_.empty()) {
    const int t = bridge_.front().first;
    if (--bridge_.front().second <= 0) bridge_.pop_front();
    last_token_ = t;
    return t;
  }
  if (action_) {
    const int t = action_left_ != 0 ? action_->Next() : -1;
    if (t >= 0) {
      if (action_left_ > 0) --action_left_;
      last_token_ = t;
      return t;
    }
    action_.reset();  // played: back to what the session did before
  }
  int token;
  if (!options_.client_tokens) {
    token = auto_source_->Next();
  } else if (!scripted_.empty()) {
    token = scripted_.Next();
  } else if (options_.source == TokenSourceChoice::kHold) {
    token = last_token_;  // hold
  } else {
    token = auto_source_->Next();
  }
  last_token_ = token;
  return token;
}

void Session::SwitchModel(const std::shared_ptr<const ServableModel>& to) {
  const bool ar_prior_changed = model_->model->prior() != to->model->prior();
  const MotionModel& m = *to->model;
  stream_->SwitchTo(*model_->model, m, output_seed_ + static_cast<uint64_t>(to->version),
                    output_seed_ ^ static_cast<uint64_t>(to->version), RootMotionOfSource());
  model_ = to;
  if (ar_prior_changed && !options_.client_tokens &&
      options_.source == TokenSourceChoice::kAutoregressive) {
    MakeAutoSource(TokenSourceChoice::kAutoregressive, last_token_);
  }
  // Labels go on in the new version's takes of them.
  const bool labels_changed = m.labels() != push_model_->labels();
  push_model_ = to->model;
  if (labels_changed) {
    if (options_.source == TokenSourceChoice::kClips)
      MakeAutoSource(TokenSourceChoice::kClips, last_token_);
  }
}

RootMotion Session::RootMotionOfSource() const {
  // The takes' tokens move the root at their velocity (DefaultRootMotion).
  return DefaultRootMotion(!options_.client_tokens && options_.source == TokenSourceChoice::kClips);
}

bool Session::Deliver(Eigen::Ref<const Eigen::VectorXf> raw, bool good) {
  if (crowd_ != nullptr) {
    // Engine thread only: the crowd counts its frames; no lock per character.
    crowd_->Put(crowd_index_, raw.data(), stream_->token(), model_->version);
    ++frame_index_;
    return good;
  }
  absl::MutexLock l(&mu_);
  outbox_.Push(raw, options_.first_sequence + static_cast<uint64_t>(frame_index_), stream_->token(),
               model_version_);
  ++frame_index_;
  ++frames_generated_;
  // The sink hears of it from MotionEngine, after the tick.
  return good;
}

void Session::NotifySink() {
  absl::MutexLock l(&mu_);
  if (sink_) sink_->OnSessionReady(this);
}

}  // namespace undriven
