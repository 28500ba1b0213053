// Named control's token space: the training takes' token sequences with the
// labels the data gives them (data/labels.h), and the high-level policy that
// plays them.
//
// A LabelLibrary holds, for every training clip, its action and style and its
// run-length token segments (what the VQ-VAE makes of the clip, frame by
// frame), plus the vocabulary with each label's share of training frames.
// `undriven-train labels` builds one into a checkpoint; it is small (two ints
// per segment).
//
// ClipTokens is the retrieval high-level policy: it draws a clip of the asked
// label (weighted by length, so the data's own mix), plays its segments at a
// speed drawn around 1, then another; `jump` > 0 lets it continue, at a
// segment boundary, from another place where the same token occurs in a
// matching clip (jump = 1: an order-1 Markov chain over the label's
// segments). With no label, every clip: the body does what the data does, one
// action at a time, instead of wandering between unrelated poses.
//
//   absl::StatusOr<std::vector<int>> pool = library->Select("bow", "tired");
//   ClipTokens src(library, *std::move(pool), ClipTokenOptions{.seed = 7});
//   int token = src.Next();
#ifndef UNDRIVEN_ENGINE_TOKENS_LABEL_LIBRARY_H_
#define UNDRIVEN_ENGINE_TOKENS_LABEL_LIBRARY_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/data/motion.h"
#include "engine/tokens/token_source.h"
#include "engine/util/random.h"

namespace undriven {

// Whether a checkpoint carries a label library.
bool CheckpointHasLabels(const Checkpoint& ckpt);

class LabelLibrary {
 public:
  struct Sequence {
    int action = -1;  // index into actions(); -1 unlabelled
    int style = -1;   // index into styles(); -1 unlabelled
    int frames = 0;
    std::vector<std::pair<int, int>> segments;  // (token, frames)
  };

  // From clips and each clip's tokens (one per frame), runs shorter than
  // `min_duration` merged into the segment before (SegmentsWithoutFlicker).
  // Labels are sorted by name; a label's share is its clips' frames over all
  // clips' frames. InvalidArgument when the sizes disagree or a token is
  // outside [0, K).
  static absl::StatusOr<LabelLibrary> Build(const std::vector<MotionClip>& clips,
                                            const std::vector<std::vector<int>>& tokens,
                                            int codebook_size, int min_duration = 1);
  // Null when the checkpoint has none; InvalidArgument naming the part that
  // is inconsistent (a token past the codebook, a label index past its list).
  static absl::StatusOr<std::shared_ptr<const LabelLibrary>> FromCheckpoint(const Checkpoint& ckpt,
                                                                            int codebook_size);
  void SaveTo(Checkpoint* ckpt) const;

  const std::vector<std::string>& actions() const { return actions_; }
  const std::vector<std::string>& styles() const { return styles_; }
  const std::vector<double>& action_shares() const { return action_shares_; }
  const std::vector<double>& style_shares() const { return style_shares_; }
  const std::vector<Sequence>& sequences() const { return sequences_; }
  int codebook_size() const { return k_; }
  // -1 when unknown.
  int FindAction(absl::string_view name) const;
  int FindStyle(absl::string_view name) const;

  // The sequences showing `action` in `style` (empty = any). InvalidArgument
  // for a name the model does not know (listing the ones it does), or a pair
  // no take shows (listing the styles the action comes in).
  absl::StatusOr<std::vector<int>> Select(absl::string_view action, absl::string_view style) const;
  // "bow (3.1 %), bye (2.0 %), ..." for errors and tools.
  static std::string Describe(const std::vector<std::string>& names,
                              const std::vector<double>& shares);

  // Every place token t starts a segment: (sequence, segment).
  const std::vector<std::pair<int, int>>& Occurrences(int token) const {
    return occurrences_[token];
  }

 private:
  void Index();

  int k_ = 0;
  std::vector<std::string> actions_, styles_;
  std::vector<double> action_shares_, style_shares_;
  std::vector<Sequence> sequences_;
  std::vector<std::vector<std::pair<int, int>>> occurrences_;  // by token
};

struct ClipTokenOptions {
  // At a segment boundary, the chance of continuing from another occurrence
  // of the same token in a matching clip (0: clips play whole).
  double jump = 0;
  // Each clip plays at a speed drawn from [1 - speed_spread, 1 + speed_spread].
  double speed_spread = 0.1;
  // The first clip starts at a random segment (an idle that was already
  // going) rather than at its beginning (an action that starts now).
  bool start_anywhere = false;
  // Play one clip, then end (Next() returns -1; finished()).
  bool once = false;
  // When a clip ends, the chance that the next one is drawn from the pool's
  // clips of the same action (still by length) rather than from all of it:
  // the character goes on with what it does for a few takes before it
  // changes, as one actor's session does, where takes drawn independently
  // change the action at nearly every 4-s window (a take lasts ~5 s).
  // Applies only where the pool holds more than one action.
  double stay = 0;
  uint64_t seed = 0;
};

// A session's idle: clips one after another, the first already under way.
// (`stay` stays 0: measured at 0.5-0.9 it raised consecutive windows alike
// 0.68 -> 0.71-0.77 and lowered the arms' spread 1.24 -> 1.17-1.22, but a
// stream then covers fewer actions and its FD-5 against the held-out takes
// rose 1.3-1.8x; RESULTS §11.8.)
inline ClipTokenOptions IdleClipOptions() {
  ClipTokenOptions o;
  o.start_anywhere = true;
  return o;
}

class ClipTokens : public TokenSource {
 public:
  // REQUIRES: `pool` non-empty, indices into library->sequences().
  ClipTokens(std::shared_ptr<const LabelLibrary> library, std::vector<int> pool,
             const ClipTokenOptions& options);
  int Next() override;
  bool AtBoundary() const override { return left_ == 0; }
  // `once`: the clip has played to its end.
  bool finished() const { return finished_; }
  // The sequence playing now (an index into the library's sequences), and
  // the token it plays (before the first Next(): the first token).
  int current_sequence() const { return seq_; }
  int current_token() const { return token_; }
  // How many clips have started so far (the first one included): where it
  // grows, one take ended and another began.
  int64_t clips_started() const { return clips_started_; }
  // Where to enter the take now playing: of its first `fraction` of
  // segments, the first one whose token is nearest `token` by `distance`
  // (a caller's measure between two tokens); playing goes on from there.
  // What a pushed action does, so that it starts from where the character
  // is rather than jumping to the take's first pose.
  void EnterNear(int token, double fraction, const std::function<double(int, int)>& distance);

 private:
  void StartClip(bool anywhere);
  void StartSegment();

  std::shared_ptr<const LabelLibrary> lib_;
  std::vector<int> pool_;
  std::vector<double> cumulative_;  // pool frames, for drawing by length
  // Per action (library index): the pool's clips of it and their cumulative
  // frames; empty unless `stay` applies (the pool holds two actions or more).
  std::vector<std::vector<int>> action_pool_;
  std::vector<std::vector<double>> action_cumulative_;
  std::vector<bool> in_pool_;  // by sequence
  ClipTokenOptions options_;
  Rng rng_;
  int seq_ = -1, seg_ = 0;
  double speed_ = 1, carry_ = 0;
  int token_ = 0, left_ = 0;
  bool finished_ = false;
  int64_t clips_started_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOKENS_LABEL_LIBRARY_H_
