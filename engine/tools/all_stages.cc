// undriven-train all: every stage in order, resumable, with candidates on
// threads, processes or machines.
#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/model/motion_model.h"
#include "engine/model/output_stage.h"
#include "engine/tokens/token_prior.h"
#include "engine/tools/stage_util.h"
#include "engine/tools/streamed_scorer.h"
#include "engine/tools/train_stages.h"

namespace undriven {
namespace {

// The stages of `all`, in order; a checkpoint's contents say which are done.
enum class Stage { kVqVae, kPrior, kPolicy, kPpo, kOutput, kLabels, kMode, kDone };

const char* StageName(Stage s) {
  static const char* kNames[] = {"vqvae",  "prior",  "policy", "ppo",
                                 "output", "labels", "mode",   "done"};
  return kNames[static_cast<int>(s)];
}

// The first stage that `ckpt` (the staging root's newest version) still lacks.
Stage NextStage(const Checkpoint& ckpt, int ppo_steps) {
  if (!CheckpointHasTokenPrior(ckpt)) return Stage::kPrior;
  if (!CheckpointHasPolicy(ckpt)) return Stage::kPolicy;
  if (ppo_steps > 0 && ckpt.config.count("train.policy.flag.trainer") == 0) return Stage::kPpo;
  if (ckpt.tensors.count("output.range") == 0) return Stage::kOutput;
  if (!CheckpointHasLabels(ckpt)) return Stage::kLabels;
  if (ckpt.config.count(kDefaultSourceKey) == 0) return Stage::kMode;
  return Stage::kDone;
}

// The data checks `all` makes before any training: the loader's own (rig
// consistency, rates, malformed files, named), then enough data and a test
// split to measure on.
struct DataSize {
  int64_t train_frames = 0;
  int dim = 0;
};

// A stage's expected wall time with one core of the reference machine to
// itself, from the CPU time `all` runs took there (RESULTS §7.3): the
// rollout trainer ~1.09 core-s per step of 128 x 48 face frames (61
// features) and ~1.76 for bodies (136), VQ-VAE ~4e-5 core-s per frame and
// epoch. Runs sharing the cores take longer.
// A stage's time on `threads` threads when `parallel` of it runs on all of
// them (Amdahl): the shares measured on 2 cores (RESULTS §10, §10.1).
double OnThreads(double seconds, double parallel, int threads) {
  return seconds * ((1 - parallel) + parallel / std::max(1, threads));
}

double EstimateSeconds(Stage s, const AllStageOptions& o, const DataSize& d) {
  const RolloutTrainOptions& r = o.policy.rollout;
  switch (s) {
    case Stage::kVqVae:
      return OnThreads(2.9e-5 * o.vqvae.epochs * d.train_frames, 0.75, o.vqvae.train.threads);
    case Stage::kPrior:
      return 2e-6 * o.prior.train.epochs * d.train_frames;
    case Stage::kPolicy:
      // Seconds a step on one core: 0.52 for the shipped body (d = 136), RESULTS §10.3.
      return OnThreads((0.165 + 0.0026 * d.dim) * r.steps * (r.batch * r.unroll / 6144.0), 0.9,
                       r.threads);
    case Stage::kPpo:
      return OnThreads(0.8 * o.ppo_steps * d.dim / 61.0, 0.8, r.threads);
    case Stage::kOutput:
      return 2e-6 * d.train_frames + 1;
    case Stage::kLabels:
      return 1e-6 * d.train_frames + 1;
    case Stage::kMode:
      return 3 * 3e-6 * o.mode.seqs * o.mode.length * d.dim + 2;
    case Stage::kDone:
      break;
  }
  return 0;
}

absl::StatusOr<DataSize> CheckData(const AllStageOptions& o) {
  absl::StatusOr<LoadedSplit> d = LoadAndSplit(o.vqvae.data);
  if (!d.ok()) return d.status();
  // The data's own frames: mirror images (--mirror) do not make it more.
  int64_t train = 0;
  size_t clips = 0;
  for (const MotionClip& c : d->split.train) {
    if (absl::StrContains(c.source, kMirroredMarker)) continue;
    train += c.num_frames();
    ++clips;
  }
  const int64_t rows = train + d->dataset.lost_rows;
  Say("[all] data: %zu training clips (%lld frames, %.1f min at %.0f fps)%s, %zu held-out clips, "
      "%d features, %d lost rows\n",
      clips, static_cast<long long>(train), train / o.vqvae.data.fps / 60, o.vqvae.data.fps,
      o.vqvae.data.mirror ? " and their mirror images" : "", d->split.test.size(),
      d->dataset.spec.dim(), d->dataset.lost_rows);
  if (train < o.min_train_frames) {
    return absl::FailedPreconditionError(absl::StrFormat(
        "too little data in %s: %lld training frames (%.1f s); `all` needs at least %lld (%.0f s)",
        o.vqvae.data.data_root, static_cast<long long>(train), train / o.vqvae.data.fps,
        static_cast<long long>(o.min_train_frames), o.min_train_frames / o.vqvae.data.fps));
  }
  if (d->split.test.empty()) {
    return absl::FailedPreconditionError(
        "no held-out clips: the default token source and the version's score are measured on "
        "them; use more files or a larger --test_fraction");
  }
  if (o.policy.select_fraction > 0) {
    const Split held = SelectionSplit(d->split.train, o.policy.select_fraction);
    if (held.test.empty() || held.train.empty()) {
      return absl::FailedPreconditionError(
          "--select_fraction holds training takes out for model selection: it needs at least "
          "two training files");
    }
  }
  if (rows > 0 && d->dataset.lost_rows > rows / 10) {
    return absl::FailedPreconditionError(absl::StrFormat(
        "%d of %lld rows of %s were malformed and dropped (more than 10%%); fix the files",
        d->dataset.lost_rows, static_cast<long long>(rows), o.vqvae.data.data_root));
  }
  return DataSize{train, d->dataset.spec.dim()};
}

// Runs the stages of `stages` that the newest version in `staging` still
// lacks (all of them in a new staging root), each publishing into it.
absl::Status RunStagesIn(const AllStageOptions& o, const std::string& staging,
                         const std::vector<Stage>& stages, const DataSize& size) {
  auto t0 = std::chrono::steady_clock::now();
  auto common = [&](const StageCommon& c) {
    StageCommon r = c;
    r.out = staging;
    r.model = o.common.model;
    return r;
  };
  Stage next = stages.front();
  if (!ListVersions(staging, o.common.model).empty()) {
    absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(staging, o.common.model);
    if (!l.ok()) return l.status();
    next = NextStage(l->checkpoint, o.ppo_steps);
    if (next > stages.front())
      Say("[all] resuming %s from stage %s\n", staging.c_str(), StageName(next));
  }
  const int n = static_cast<int>(stages.size());
  double left = 0;  // estimated seconds of the stages still to run
  for (Stage s : stages)
    if (s >= next) left += EstimateSeconds(s, o, size);
  for (int i = 0; i < n; ++i) {
    const Stage s = stages[i];
    if (s < next) continue;
    auto ts = std::chrono::steady_clock::now();
    const double est = EstimateSeconds(s, o, size);
    Say("[all] stage %d/%d %s (elapsed %.0fs; this stage est. %.0fs, eta %.0fs)\n", i + 1, n,
        StageName(s), SecondsSince(t0), est, left);
    left -= est;
    absl::Status st;
    switch (s) {
      case Stage::kVqVae: {
        VqVaeStageOptions v = o.vqvae;
        v.common = common(v.common);
        // An interrupted vqvae stage continues from its per-epoch state.
        v.resume = std::filesystem::exists(
            absl::StrCat(staging, "/", o.common.model, "/.train-vqvae.ckpt"));
        st = RunVqVaeStage(v);
        break;
      }
      case Stage::kPrior: {
        PriorStageOptions p = o.prior;
        p.common = common(p.common);
        st = RunPriorStage(p);
        break;
      }
      case Stage::kPolicy: {
        PolicyStageOptions p = o.policy;
        p.common = common(p.common);
        p.trainer = "rollout";
        p.init = false;
        p.publish = o.common.model;
        st = RunPolicyStage(p);
        break;
      }
      case Stage::kPpo: {
        PolicyStageOptions p = o.policy;
        p.common = common(p.common);
        p.common.flags["trainer"] = "ppo";
        p.trainer = "ppo";
        p.init = true;
        p.rollout.steps = o.ppo_steps;
        p.rollout.lr = 3e-5f;
        p.publish = o.common.model;
        st = RunPolicyStage(p);
        break;
      }
      case Stage::kOutput: {
        OutputStageOptions out = o.output;
        out.common = common(o.common);
        st = RunOutputStage(out);
        break;
      }
      case Stage::kLabels: {
        LabelsStageOptions l = o.labels;
        l.common = common(l.common);
        st = RunLabelsStage(l);
        break;
      }
      case Stage::kMode: {
        ModeStageOptions m = o.mode;
        m.common = common(m.common);
        st = RunModeStage(m);
        break;
      }
      case Stage::kDone:
        break;
    }
    if (!st.ok()) {
      return absl::Status(st.code(), absl::StrCat("stage ", StageName(s), ": ", st.message(),
                                                  " (rerun with --resume to continue)"));
    }
    Say("[all] stage %d/%d %s done in %.0fs (elapsed %.0fs)\n", i + 1, n, StageName(s),
        SecondsSince(ts), SecondsSince(t0));
  }
  return absl::OkStatus();
}

// `all --candidates`: candidate i (0-based) trains with seed + i in every
// stage, which is all that tells two candidates apart.
AllStageOptions CandidateOptions(const AllStageOptions& o, int i) {
  AllStageOptions c = o;
  const uint64_t seed = o.vqvae.train.seed + static_cast<uint64_t>(i);
  c.vqvae.train.seed = seed;
  c.prior.train.seed = seed;
  c.policy.rollout.seed = seed;
  for (StageCommon* sc :
       {&c.common, &c.vqvae.common, &c.prior.common, &c.policy.common, &c.mode.common}) {
    sc->flags["seed"] = absl::StrCat(seed);
  }
  return c;
}

// What a candidate scores on the training takes the selection holds out:
// the better of uniform and data-frequency tokens (the sources `mode` most
// often keeps), each the mean of two rollout seeds of FD-5 + FD-10 as
// streamed.
struct CandidateScore {
  double fd5 = 0, fd10 = 0;
  TokenSourceKind source = TokenSourceKind::kUniform;
  double total() const { return fd5 + fd10; }
};

absl::StatusOr<CandidateScore> ScoreCandidate(const AllStageOptions& o,
                                              const std::string& staging) {
  StageCommon c = o.common;
  c.out = staging;
  absl::StatusOr<Base> base = LoadBase(c);
  if (!base.ok()) return base.status();
  MotionModelOptions mo;
  mo.require_policy = true;
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(base->loaded.checkpoint, mo);
  if (!m.ok()) return m.status();
  const Split held = SelectionSplit(base->data.split.train, o.policy.select_fraction);
  absl::StatusOr<StreamedScorer> scorer =
      StreamedScorer::Make(**m, held.test, o.mode.seqs, o.mode.length);
  if (!scorer.ok()) return scorer.status();
  CandidateScore best;
  bool first = true;
  for (TokenSourceKind kind : (*m)->SupportedTokenSources()) {
    if (kind == TokenSourceKind::kAutoregressive) continue;
    CandidateScore sc;
    sc.source = kind;
    for (uint64_t seed : {1, 2}) {
      double fd5 = 0, fd10 = 0;
      if (absl::Status s = scorer->Score(kind, 5, 1, SegmentLengths::kData, seed, &fd5, &fd10);
          !s.ok())
        return s;
      sc.fd5 += fd5 / 2;
      sc.fd10 += fd10 / 2;
    }
    Say("[all] %s tokens on %zu held-out training clips: FD-5 %.4f FD-10 %.4f\n",
        TokenSourceKindName(kind), held.test.size(), sc.fd5, sc.fd10);
    if (first || sc.total() < best.total()) best = sc;
    first = false;
  }
  return best;
}

// Holds an exclusive flock on <dir>/.lock while it lives: one process at a
// time trains (or resumes) a candidate's folder, wherever it runs, as long as
// the folder is on a file system with working locks (local disks, NFS v4).
class FolderLock {
 public:
  static absl::StatusOr<std::unique_ptr<FolderLock>> Take(const std::string& dir) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    const std::string path = dir + "/.lock";
    const int fd = open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd < 0)
      return absl::UnavailableError(absl::StrCat("cannot open ", path, ": ", std::strerror(errno)));
    if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
      Say("[all] %s is being trained by another process: waiting for it\n", dir.c_str());
      while (flock(fd, LOCK_EX) != 0 && errno == EINTR) {
      }
    }
    return std::unique_ptr<FolderLock>(new FolderLock(fd));
  }
  ~FolderLock() { close(fd_); }  // releases the lock

 private:
  explicit FolderLock(int fd) : fd_(fd) {}
  int fd_;
};

// Trains the candidates (at most o.jobs at a time, a thread each), scores
// each on the held-out training takes and returns the index of the best.
absl::StatusOr<int> TrainCandidates(const AllStageOptions& o, const std::string& staging,
                                    const std::vector<Stage>& stages, const DataSize& size,
                                    std::vector<CandidateScore>* scores) {
  const int n = o.candidates;
  std::vector<absl::Status> status(n);
  scores->assign(n, CandidateScore{});
  std::atomic<int> next{0};
  auto work = [&] {
    for (int i = next++; i < n; i = next++) {
      SetSayPrefix(absl::StrCat("[c", i + 1, "] "));
      const AllStageOptions c = CandidateOptions(o, i);
      const std::string dir = absl::StrCat(staging, "/candidate-", i + 1);
      absl::StatusOr<std::unique_ptr<FolderLock>> lock = FolderLock::Take(dir);
      status[i] = lock.ok() ? RunStagesIn(c, dir, stages, size) : lock.status();
      if (status[i].ok()) {
        absl::StatusOr<CandidateScore> sc = ScoreCandidate(c, dir);
        if (sc.ok()) (*scores)[i] = *sc;
        status[i] = sc.status();
      }
      SetSayPrefix("");
    }
  };
  std::vector<std::thread> threads;
  for (int j = 0; j < std::min(o.jobs, n); ++j) threads.emplace_back(work);
  for (std::thread& t : threads) t.join();
  for (int i = 0; i < n; ++i) {
    if (!status[i].ok()) {
      return absl::Status(
          status[i].code(),
          absl::StrCat("candidate ", i + 1, " (seed ",
                       o.vqvae.train.seed + static_cast<uint64_t>(i), "): ", status[i].message()));
    }
  }
  int best = 0;
  for (int i = 1; i < n; ++i)
    if ((*scores)[i].total() < (*scores)[best].total()) best = i;
  return best;
}

}  // namespace

absl::Status RunAllStages(const AllStageOptions& o) {
  auto t0 = std::chrono::steady_clock::now();
  const std::string staging = absl::StrCat(o.common.out, "/.train-", o.common.model);
  if (o.only_candidate != 0 && (o.only_candidate < 1 || o.only_candidate > o.candidates)) {
    return absl::InvalidArgumentError(absl::StrCat("--candidate=", o.only_candidate,
                                                   " is not one of --candidates=", o.candidates,
                                                   " (1..", o.candidates, ")"));
  }
  // Candidates trained one per process share the staging root.
  if (std::filesystem::exists(staging) && !o.resume && o.only_candidate == 0) {
    return absl::AlreadyExistsError(absl::StrCat(
        staging, " exists (an earlier run): --resume continues it; remove it to start over"));
  }
  if (o.candidates < 1 || o.jobs < 1)
    return absl::InvalidArgumentError("--candidates and --jobs must be at least 1");
  if (o.candidates > 1 && !(o.policy.select_fraction > 0)) {
    return absl::InvalidArgumentError(
        "--candidates > 1 keeps the candidate with the lowest FD on held-out training takes: "
        "--select_fraction must be > 0");
  }
  absl::StatusOr<DataSize> size = CheckData(o);
  if (!size.ok()) return size.status();
  std::vector<Stage> stages = {Stage::kVqVae, Stage::kPrior, Stage::kPolicy};
  if (o.ppo_steps > 0) stages.push_back(Stage::kPpo);
  stages.push_back(Stage::kOutput);
  stages.push_back(Stage::kLabels);
  double per_run = 0;
  for (Stage s : stages) per_run += EstimateSeconds(s, o, *size);
  std::string dir = staging;  // the staging root of the run that is published
  std::vector<CandidateScore> scores;
  int chosen = 0;
  if (o.candidates == 1) {
    Say("[all] estimated %.0f min on %d thread%s\n",
        (per_run + EstimateSeconds(Stage::kMode, o, *size)) / 60, o.policy.rollout.threads,
        o.policy.rollout.threads == 1 ? "" : "s");
    stages.push_back(Stage::kMode);
    if (absl::Status s = RunStagesIn(o, staging, stages, *size); !s.ok()) return s;
  } else {
    const int rounds = (o.candidates + o.jobs - 1) / o.jobs;
    Say("[all] %d candidates (seeds %llu..%llu), %d at a time, each in %s/candidate-<N>; "
        "selection on held-out training takes (--select_fraction=%g): estimated %.0f min on %d "
        "thread%s each\n",
        o.candidates, static_cast<unsigned long long>(o.vqvae.train.seed),
        static_cast<unsigned long long>(o.vqvae.train.seed + o.candidates - 1),
        std::min(o.jobs, o.candidates), staging.c_str(), o.policy.select_fraction,
        (rounds * per_run + EstimateSeconds(Stage::kMode, o, *size)) / 60, o.policy.rollout.threads,
        o.policy.rollout.threads == 1 ? "" : "s");
    if (o.only_candidate > 0) {
      const int i = o.only_candidate - 1;
      const std::string cdir = absl::StrCat(staging, "/candidate-", i + 1);
      absl::StatusOr<std::unique_ptr<FolderLock>> lock = FolderLock::Take(cdir);
      if (!lock.ok()) return lock.status();
      if (absl::Status s = RunStagesIn(CandidateOptions(o, i), cdir, stages, *size); !s.ok())
        return s;
      Say("[all] candidate %d of %d (seed %llu) trained in %s in %.0fs; when every candidate is, "
          "the same command without --candidate and with --resume scores them and publishes the "
          "best\n",
          i + 1, o.candidates, static_cast<unsigned long long>(o.vqvae.train.seed + i),
          cdir.c_str(), SecondsSince(t0));
      return absl::OkStatus();
    }
    absl::StatusOr<int> best = TrainCandidates(o, staging, stages, *size, &scores);
    if (!best.ok()) return best.status();
    chosen = *best;
    for (int i = 0; i < o.candidates; ++i) {
      Say("[all] candidate %d (seed %llu): FD-5 %.4f FD-10 %.4f with %s tokens%s\n", i + 1,
          static_cast<unsigned long long>(o.vqvae.train.seed + i), scores[i].fd5, scores[i].fd10,
          TokenSourceKindName(scores[i].source), i == chosen ? " (kept)" : "");
    }
    dir = absl::StrCat(staging, "/candidate-", chosen + 1);
    if (absl::Status s = RunStagesIn(CandidateOptions(o, chosen), dir, {Stage::kMode}, *size);
        !s.ok())
      return s;
  }
  absl::StatusOr<LoadedCheckpoint> last = ReadLatestVersion(dir, o.common.model);
  if (!last.ok()) return last.status();
  Checkpoint ckpt = last->checkpoint;
  ckpt.config["train.all.seconds"] = absl::StrCat(SecondsSince(t0));
  if (o.candidates > 1) {
    ckpt.config["train.all.candidates"] = absl::StrCat(o.candidates);
    ckpt.config["train.all.chosen"] = absl::StrCat(chosen + 1);
    ckpt.config["train.all.chosen_seed"] = absl::StrCat(o.vqvae.train.seed + chosen);
    for (int i = 0; i < o.candidates; ++i) {
      const std::string k = absl::StrCat("train.all.candidate.", i + 1);
      ckpt.config[k + ".fd5"] = absl::StrCat(scores[i].fd5);
      ckpt.config[k + ".fd10"] = absl::StrCat(scores[i].fd10);
      ckpt.config[k + ".source"] = TokenSourceKindName(scores[i].source);
    }
  }
  absl::StatusOr<int64_t> v = PublishVersion(o.common.out, o.common.model, 0, ckpt);
  if (!v.ok()) return v.status();
  Say("[all] published %s (default tokens: %s) in %.0fs; staging kept in %s\n",
      VersionPath(o.common.out, o.common.model, *v).c_str(), ckpt.config[kDefaultSourceKey].c_str(),
      SecondsSince(t0), staging.c_str());
  return absl::OkStatus();
}

}  // namespace undriven
