#include "server/crowd.h"

#include <algorithm>
#include <cstring>

#include "absl/strings/str_cat.h"

namespace undriven {

namespace {

constexpr size_t kMessageBytes = 1 << 20;

}  // namespace

Crowd::Crowd(std::string id, CrowdOptions options, std::vector<std::shared_ptr<Session>> members,
             int ring_ticks, absl::Time now)
    : id_(std::move(id)),
      options_(std::move(options)),
      members_(std::move(members)),
      dim_(members_[0]->stepping_model().model->dim()),
      ring_(static_cast<size_t>(std::max(ring_ticks, 2))),
      live_("crowd", " the crowd", now) {
  const int n = count();
  sub_end_ = n;  // every character until a subscriber asks for fewer
  const size_t per_char = static_cast<size_t>(dim_) * (options_.quantized ? 2 : 4) + 12;
  per_message_ = options_.max_characters_per_message > 0
                     ? std::min(options_.max_characters_per_message, n)
                     : static_cast<int>(std::clamp<size_t>(kMessageBytes / per_char, 1, n));
  for (Block& b : ring_) {
    b.values.resize(dim_, n);
    b.tokens.resize(static_cast<size_t>(n));
    b.versions.resize(static_cast<size_t>(n));
  }
  const MotionModel& m = *members_[0]->stepping_model().model;
  header_.set_crowd_id(id_);
  *header_.mutable_stream() =
      MakeStreamHeader("", members_[0]->stepping_model(), fps(), options_.defaults);
  header_.set_count(static_cast<uint32_t>(n));
  for (const std::shared_ptr<Session>& s : members_) {
    header_.add_first_sequences(s->options().first_sequence);
    header_.add_modes(HeaderMode(s->options()));
  }
  header_.set_encoding(options_.quantized ? undriven::v1::CROWD_ENCODING_UINT16
                                          : undriven::v1::CROWD_ENCODING_FLOAT);
  if (options_.quantized) {
    const OutputStats& st = *m.output_stats();
    quant_lo_ = st.lo;
    quant_scale_ = (st.hi - st.lo).cwiseMax(0.0f) / 65535.0f;
    quant_inv_ = quant_scale_.unaryExpr([](float s) { return s > 0 ? 1.0f / s : 0.0f; });
    for (int c = 0; c < dim_; ++c) {
      header_.add_quant_offset(quant_lo_[c]);
      header_.add_quant_scale(quant_scale_[c]);
    }
  }
}

bool Crowd::Attach(CrowdSink* sink, absl::Time, int first, int end, std::vector<int> indices) {
  absl::MutexLock l(&mu_);
  if (closed_) return false;
  if (sink_ != nullptr && sink_ != sink) sink_->OnReplaced(this);
  sink_ = sink;
  // A new subscriber starts at a tick's first character (of its range or
  // set): the tick the last one was in the middle of is sent again, whole.
  sub_first_ = first;
  sub_end_ = end;
  sub_set_ = std::move(indices);
  cursor_ = sub_set_.empty() ? first : 0;
  sink_->OnCrowdReady(this);
  return true;
}

void Crowd::Detach(CrowdSink* sink, absl::Time now) {
  absl::MutexLock l(&mu_);
  if (sink_ == sink) {
    sink_ = nullptr;
    live_.Unsubscribed(now);
  }
}

void Crowd::Close(const absl::Status& status) {
  absl::MutexLock l(&mu_);
  if (closed_) return;
  closed_ = true;
  close_status_ = status;
  for (const std::shared_ptr<Session>& s : members_) s->Close(status);
  if (sink_) sink_->OnCrowdReady(this);
}

bool Crowd::closed() const {
  absl::MutexLock l(&mu_);
  return closed_;
}

uint64_t Crowd::frames_generated() const {
  absl::MutexLock l(&mu_);
  return ticks_committed_ * static_cast<uint64_t>(count());
}

Session::Readiness Crowd::CheckReady(absl::Time now) {
  absl::MutexLock l(&mu_);
  if (closed_) return Session::Readiness::kClosed;
  if (ready_ >= static_cast<int>(ring_.size())) {
    // A reader that stopped reading holds its slot only for the stall
    // timeout; with no subscriber at all the idle timeout applies instead.
    live_.Full(now, sink_ != nullptr);
    return Session::Readiness::kFull;
  }
  return Session::Readiness::kReady;
}

bool Crowd::ShouldClose(absl::Time now, absl::Duration idle_timeout, absl::Duration stall_timeout,
                        absl::Status* status) const {
  absl::MutexLock l(&mu_);
  if (closed_) {
    *status = close_status_;
    return true;
  }
  return live_.Expired(now, sink_ != nullptr, idle_timeout, stall_timeout, fps(), status);
}

void Crowd::Put(int index, const float* raw, int token, int64_t version) {
  // The block being filled is the one after the committed ones; CheckReady
  // said there is room, and only the engine thread advances past it.
  Block& b = ring_[next_tick_ % ring_.size()];
  std::memcpy(b.values.col(index).data(), raw, sizeof(float) * static_cast<size_t>(dim_));
  b.tokens[static_cast<size_t>(index)] = token;
  b.versions[static_cast<size_t>(index)] = version;
}

void Crowd::CommitTick() {
  Block& b = ring_[next_tick_ % ring_.size()];
  b.tick = next_tick_++;
  absl::MutexLock l(&mu_);
  ++ready_;
  ++ticks_committed_;
}

void Crowd::NotifySink() {
  absl::MutexLock l(&mu_);
  if (sink_) sink_->OnCrowdReady(this);
}

void Crowd::PackValues(const float* v, int n, undriven::v1::CrowdFrames* out) const {
  const size_t values = static_cast<size_t>(n) * static_cast<size_t>(dim_);
  if (!options_.quantized) {
    out->mutable_values()->Add(v, v + values);
    return;
  }
  std::string* q = out->mutable_quantized();
  const size_t at = q->size();
  q->resize(at + values * 2);
  unsigned char* p = reinterpret_cast<unsigned char*>(q->data()) + at;
  const float* lo = quant_lo_.data();
  const float* inv = quant_inv_.data();
  for (int k = 0; k < n; ++k) {
    for (int c = 0; c < dim_; ++c, ++v, p += 2) {
      // QuantizeValue with the reciprocal (constant channels: inv 0, code 0).
      const float x = (*v - lo[c]) * inv[c] + 0.5f;
      const uint16_t code = x <= 0 ? 0 : x >= 65535.0f ? 65535 : static_cast<uint16_t>(x);
      p[0] = static_cast<unsigned char>(code & 0xff);
      p[1] = static_cast<unsigned char>(code >> 8);
    }
  }
}

bool Crowd::TakeLocked(undriven::v1::CrowdFrames* out) {
  const Block& b = ring_[static_cast<size_t>(head_)];
  const bool named = !sub_set_.empty();
  const int end = named ? static_cast<int>(sub_set_.size()) : sub_end_;
  const int n = std::min(per_message_, end - cursor_);
  const size_t values = static_cast<size_t>(n) * static_cast<size_t>(dim_);
  out->set_tick(b.tick);
  out->set_characters(static_cast<uint32_t>(n));
  if (options_.quantized) {
    out->mutable_quantized()->reserve(values * 2);
  } else {
    out->mutable_values()->Reserve(static_cast<int>(values));
  }
  if (named) {
    // A set: each character's column on its own (they are not adjacent).
    const int* idx = sub_set_.data() + cursor_;
    out->set_first_character(static_cast<uint32_t>(idx[0]));
    out->mutable_character_indices()->Reserve(n);
    out->mutable_tokens()->Reserve(n);
    out->mutable_model_versions()->Reserve(n);
    for (int k = 0; k < n; ++k) {
      const size_t c = static_cast<size_t>(idx[k]);
      out->add_character_indices(static_cast<uint32_t>(c));
      PackValues(b.values.col(idx[k]).data(), 1, out);
      out->add_tokens(b.tokens[c]);
      out->add_model_versions(b.versions[c]);
    }
  } else {
    out->set_first_character(static_cast<uint32_t>(cursor_));
    PackValues(b.values.col(cursor_).data(), n, out);
    out->mutable_tokens()->Add(b.tokens.begin() + cursor_, b.tokens.begin() + cursor_ + n);
    out->mutable_model_versions()->Add(b.versions.begin() + cursor_,
                                       b.versions.begin() + cursor_ + n);
  }
  frames_sent_ += static_cast<uint64_t>(n);
  live_.Read();
  cursor_ += n;
  if (cursor_ < end) return false;
  cursor_ = named ? 0 : sub_first_;
  head_ = (head_ + 1) % static_cast<int>(ring_.size());
  --ready_;
  return true;
}

bool Crowd::DrainedLocked(absl::Status* status) const {
  if (!closed_ || ready_ > 0) return false;
  *status = close_status_;
  return true;
}

}  // namespace undriven
