undriven_library(util
  SRCS util/bytes.cc util/crc32.cc util/file.cc util/numbers.cc util/command_line.cc
       util/thread_pool.cc
  DEPS absl::status absl::statusor absl::strings absl::flags absl::flags_reflection
       absl::synchronization ZLIB::ZLIB Threads::Threads)

undriven_library(data
  SRCS data/bvh.cc data/livelink.cc data/motion.cc data/body_features.cc
       data/face_features.cc data/dataset.cc data/body_kinematics.cc
       data/head_pose.cc data/mirror.cc data/labels.cc
  DEPS undriven::util Eigen3::Eigen absl::status absl::statusor absl::strings)

undriven_library(nn
  SRCS nn/mlp.cc nn/adam.cc nn/packed_mlp.cc
  DEPS Eigen3::Eigen absl::status absl::statusor absl::strings)

undriven_library(checkpoint
  SRCS checkpoint/checkpoint.cc checkpoint/model_dir.cc
  DEPS undriven::util undriven::data undriven::nn absl::status absl::statusor absl::time)

undriven_library(vqvae
  SRCS vqvae/vqvae.cc vqvae/trainer.cc
  DEPS undriven::nn undriven::data undriven::checkpoint undriven::util absl::status absl::statusor)

undriven_library(metrics
  SRCS metrics/frechet.cc metrics/pca.cc metrics/kmeans.cc metrics/quality.cc
       metrics/foot_contact.cc metrics/blinks.cc metrics/viewer_measures.cc metrics/recogniser.cc
  DEPS undriven::data Eigen3::Eigen absl::status absl::statusor)

undriven_library(tokens
  SRCS tokens/token_source.cc tokens/token_prior.cc tokens/token_prior_trainer.cc
       tokens/label_library.cc
  DEPS undriven::nn undriven::checkpoint absl::status absl::statusor)

undriven_library(policy
  SRCS policy/policy.cc policy/generate.cc policy/trainer_base.cc policy/rollout_trainer.cc policy/ppo_trainer.cc
       policy/heldout_score.cc
  DEPS undriven::vqvae undriven::tokens undriven::nn undriven::data undriven::checkpoint
  PRIVATE_DEPS undriven::metrics)

# The comparison methods of the quality report: real clips concatenated
# (Random-T / SRandom-T) and the continuous autoregressive model.
undriven_library(baselines
  SRCS baselines/clip_baselines.cc baselines/ar_baseline.cc
  DEPS undriven::data undriven::nn undriven::checkpoint Eigen3::Eigen absl::status absl::statusor)

undriven_library(model
  SRCS model/motion_model.cc model/output_stage.cc model/token_catalogue.cc model/head_motion.cc
       model/channel_drive.cc model/motion_stream.cc
  DEPS undriven::policy undriven::tokens undriven::vqvae undriven::checkpoint undriven::data
       undriven::metrics
       absl::status absl::statusor absl::strings absl::str_format)

# Where the data lives and how it is split (the trainer, the evaluator, tests).
undriven_library(load_data
  SRCS tools/load_data.cc
  DEPS undriven::data absl::status absl::statusor absl::strings)

undriven_binary(undriven-train
  SRCS tools/train_main.cc tools/stage_util.cc tools/vqvae_stage.cc tools/policy_stage.cc
       tools/fit_stages.cc tools/mode_stage.cc tools/all_stages.cc
  DEPS undriven::load_data undriven::model undriven::metrics undriven::policy undriven::baselines undriven::tokens undriven::vqvae undriven::checkpoint undriven::data
       undriven::util absl::flags absl::strings absl::str_format)

undriven_binary(undriven-eval
  SRCS tools/eval_main.cc tools/eval_figures.cc tools/eval_labels.cc
  DEPS undriven::load_data undriven::model undriven::baselines undriven::metrics undriven::policy undriven::tokens undriven::vqvae undriven::checkpoint
       undriven::data undriven::util absl::flags absl::strings absl::str_format)
