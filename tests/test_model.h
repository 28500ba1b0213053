// A small servable model (random weights) for server tests: a 4-channel face
// spec, an 8-code VQ-VAE, a window-4 policy and optionally a token prior.
#ifndef UNDRIVEN_TESTS_TEST_MODEL_H_
#define UNDRIVEN_TESTS_TEST_MODEL_H_

#include <memory>

#include "engine/checkpoint/checkpoint.h"
#include "engine/model/motion_model.h"
#include "engine/policy/policy.h"
#include "engine/tokens/label_library.h"
#include "engine/tokens/token_source.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {
namespace testing_util {

inline Checkpoint MakeTestModel(uint64_t seed, bool with_prior = false, int codebook = 8,
                                int dim = 4) {
  Checkpoint c;
  c.model_type = "policy";
  c.spec.kind = MotionKind::kFace;
  c.spec.fps = 30;
  c.spec.names = {"EyeBlinkLeft", "JawOpen", "MouthSmileLeft", "BrowInnerUp"};
  for (int i = 4; i < dim; ++i) c.spec.names.push_back("Channel" + std::to_string(i));
  c.spec.names.resize(dim);
  c.norm.mean = Eigen::VectorXf::Constant(dim, 0.3f);
  c.norm.std = Eigen::VectorXf::Constant(dim, 0.1f);
  c.norm.constant.assign(dim, false);
  c.config["data.fps"] = "30";
  // Scored as a trainer would record it, so that the quality gate serves it.
  c.config["eval.heldout.score"] = "1";
  Rng rng(seed);
  VqVaeConfig vc;
  vc.dim = dim;
  vc.latent = 3;
  vc.codebook_size = codebook;
  vc.hidden = 16;
  vc.layers = 1;
  auto vq = std::make_shared<const VqVae>(vc, &rng);
  PolicyConfig pc;
  pc.dim = dim;
  pc.latent = 3;
  pc.window = 4;
  pc.noise_dim = 2;
  pc.hidden = 16;
  pc.layers = 1;
  LowLevelPolicy policy(pc, vq, MakePolicyNet(pc, &rng), Eigen::VectorXf::Constant(dim, 0.2f),
                        Eigen::VectorXf::Constant(dim, -3.0f),
                        Eigen::VectorXf::Constant(dim, 3.0f));
  policy.SaveTo(&c);
  if (with_prior) {
    TokenPrior prior(codebook, 2, 8, &rng);
    prior.durations() = {10, 20, 30};
    prior.SaveTo(&c);
  }
  return c;
}

// Labelled takes for named control: each (action, style, token runs) a take
// whose frames are `runs` of tokens.
struct TestTake {
  const char* action;
  const char* style;
  std::vector<std::pair<int, int>> runs;
};
// The default takes: bow/tired plays 1 then 2, wave/happy 5 then 6,
// wave/tired 7 (10 frames each run but 7's).
inline std::vector<TestTake> DefaultTestTakes() {
  return {{"bow", "tired", {{1, 6}, {2, 6}}},
          {"wave", "happy", {{5, 8}, {6, 8}}},
          {"wave", "tired", {{7, 10}}}};
}
// Adds a label library of `takes` (LabelLibrary::Build, runs kept whole).
inline void AddTestLabels(Checkpoint* c, const std::vector<TestTake>& takes = DefaultTestTakes(),
                          int codebook = 8) {
  std::vector<MotionClip> clips;
  std::vector<std::vector<int>> tokens;
  for (const TestTake& t : takes) {
    std::vector<int> seq;
    for (const auto& [token, n] : t.runs) seq.insert(seq.end(), n, token);
    MotionClip m;
    m.source = std::string(t.action) + "_" + t.style;
    m.frames = Eigen::MatrixXf::Zero(c->spec.dim(), static_cast<Eigen::Index>(seq.size()));
    m.action = t.action;
    m.style = t.style;
    clips.push_back(std::move(m));
    tokens.push_back(std::move(seq));
  }
  absl::StatusOr<LabelLibrary> lib = LabelLibrary::Build(clips, tokens, codebook);
  if (lib.ok()) lib->SaveTo(c);
}

// A head-pose model (HeadYaw, HeadPitch, HeadRoll), as --head_only trains.
inline Checkpoint MakeTestHeadModel(uint64_t seed, bool with_prior = false) {
  Checkpoint c = MakeTestModel(seed, with_prior, 8, 3);
  c.spec.names = {"HeadYaw", "HeadPitch", "HeadRoll"};
  c.norm.mean.setZero();
  return c;
}

// A 7-channel face whose channels 4..6 are the head's; with `head`, that
// model embedded as its head model (kHeadModelKey).
inline Checkpoint MakeTestFaceWithHead(uint64_t seed, const Checkpoint* head) {
  Checkpoint c = MakeTestModel(seed, true, 8, 7);
  c.spec.names[4] = "HeadYaw";
  c.spec.names[5] = "HeadPitch";
  c.spec.names[6] = "HeadRoll";
  if (head) c.config[kHeadModelKey] = EncodeCheckpoint(*head);
  return c;
}

}  // namespace testing_util
}  // namespace undriven

#endif  // UNDRIVEN_TESTS_TEST_MODEL_H_
