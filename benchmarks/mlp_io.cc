// undriven-mlp-io: runs a checkpoint's policy network, for the PyTorch
// comparison (benchmarks/torch_compare.py).
//
//   undriven-mlp-io CKPT apply IN.f32 OUT.f32 BATCH [eigen|avx512|avx512bf16]
//       in: input_dim x BATCH floats (column-major); default kernel: the serving one
//   undriven-mlp-io CKPT time BATCH...
//       prints "batch kernel us_per_frame" lines, for each kernel this CPU runs
//   undriven-mlp-io CKPT dump DIR --window_rank=R [--hidden_rank=R]
//       writes the low-rank step's networks (StepNetworks) and token table
//       as raw floats plus DIR/manifest.txt, for onnx_compare.py
//   undriven-mlp-io CKPT apply-step IN.f32 IDS.i32 OUT.f32 BATCH [--window_rank=...]
//       StepNetwork on [window, noise] x BATCH with those tokens' table rows
//
// With --window_rank / --hidden_rank, `time` also times the low-rank step
// ("step-lowrank") and its networks alone ("lowrank", StepNetwork), on one
// thread and on two ("-2t").
//
// `time` runs the policy network's inference (PackedMlp::Infer, the kernel
// LowLevelPolicy::Step uses; the same network PyTorch runs) for ~1 s per batch
// size and kernel on one thread and reports the best of 5 repeats; then the
// whole serving step (kernel "step": LowLevelPolicy::Step — input assembly,
// the first layer's token part from its per-token table, the network, bound,
// range guard and window update) the same way, with fp32 weights ("step")
// and, on AVX-512 CPUs, bfloat16 weights ("step-bf16", --weights=bf16); on
// AVX2 CPUs the 16-bit fixed-point network and step too ("avx2int16",
// "step-int16", --weights=int16; with a low rank "lowrank-int16" and
// "step-lowrank-int16"). `apply` takes kernel "int16", `apply-step`
// --weights=int16.
#include <atomic>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/model/motion_model.h"
#include "engine/policy/policy.h"
#include "engine/util/command_line.h"

// Best of 5 repeats of ~0.2 s each: microseconds per frame of `run` (one call
// = `batch` frames).
template <typename F>
double BestUsPerFrame(int batch, F run) {
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    int iters = 0;
    const auto t0 = std::chrono::steady_clock::now();
    double el = 0;
    do {
      run();
      ++iters;
      el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    } while (el < 0.2);
    best = std::min(best, el / iters / batch * 1e6);
  }
  return best;
}

// Two threads, each running `run(t)` (half of a batch of `batch` frames)
// back to back for ~0.2 s, best of 5: microseconds per frame of the pair's
// combined throughput (how the engine splits a large batch,
// EngineOptions::step_threads = 2).
template <typename F>
double BestUsPerFrameTwoThreads(int batch, F run) {
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    std::atomic<bool> stop{false};
    std::atomic<int64_t> frames{0};
    const auto t0 = std::chrono::steady_clock::now();
    auto loop = [&](int t) {
      const int half = t == 0 ? batch / 2 : batch - batch / 2;
      int64_t n = 0;
      while (!stop.load(std::memory_order_relaxed)) {
        run(t);
        n += half;
      }
      frames += n;
    };
    std::thread a(loop, 0), b(loop, 1);
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    stop = true;
    a.join();
    b.join();
    const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    best = std::min(best, el / static_cast<double>(frames.load()) * 1e6);
  }
  return best;
}

ABSL_FLAG(int, window_rank, 0, "the low-rank step's window rank (dump, apply-step, time)");
ABSL_FLAG(int, hidden_rank, 0, "the low-rank step's hidden rank (dump, apply-step, time)");
ABSL_FLAG(std::string, weights, "fp32", "apply-step's precision: fp32 or int16");

namespace undriven {
namespace {

constexpr char kUsage[] =
    "undriven-mlp-io: runs a checkpoint's policy network (for benchmarks/torch_compare.py).\n"
    "usage: undriven-mlp-io CKPT apply IN.f32 OUT.f32 BATCH "
    "[eigen|avx512|avx512bf16|avx2|int16|auto]\n"
    "       undriven-mlp-io CKPT time BATCH... [--window_rank=R --hidden_rank=R]\n"
    "       undriven-mlp-io CKPT dump DIR --window_rank=R [--hidden_rank=R]\n"
    "       undriven-mlp-io CKPT apply-step IN.f32 IDS.i32 OUT.f32 BATCH [--window_rank=R ...] "
    "[--weights=int16]";

absl::StatusOr<int> ParseBatch(const std::string& text) {
  int b = 0;
  if (!absl::SimpleAtoi(text, &b) || b < 1 || b > 1 << 20) {
    return absl::InvalidArgumentError("batch '" + text + "' is not a number in 1 .. 2^20");
  }
  return b;
}

// `apply`: the network on input_dim x BATCH floats from IN, written to OUT.
absl::Status Apply(const Mlp& net, const std::vector<std::string>& args) {
  absl::StatusOr<int> batch = ParseBatch(args[4]);
  if (!batch.ok()) return batch.status();
  const std::string kname = args.size() == 6 ? args[5] : "auto";
  if (absl::Status s =
          CheckChoice("kernel", kname, {"eigen", "avx512", "avx512bf16", "avx2", "int16", "auto"});
      !s.ok())
    return s;
  const PackedMlp::Kernel kernel = kname == "avx512bf16" ? PackedMlp::Kernel::kAvx512
                                   : kname == "int16"    ? PackedMlp::Kernel::kAvx2
                                                         : *PackedMlp::KernelFromName(kname);
  const PackedMlp::Precision precision = kname == "avx512bf16" ? PackedMlp::Precision::kBf16
                                         : kname == "int16"    ? PackedMlp::Precision::kInt16
                                                               : PackedMlp::Precision::kFp32;
  PackedMlp packed(net, kernel, precision);
  if ((kernel != PackedMlp::Kernel::kAuto && packed.kernel() != kernel) ||
      packed.precision() != precision) {
    return absl::FailedPreconditionError("this CPU cannot run the " + kname + " kernel");
  }
  Eigen::MatrixXf x(net.in_dim(), *batch);
  std::ifstream in(args[2], std::ios::binary);
  in.read(reinterpret_cast<char*>(x.data()), x.size() * sizeof(float));
  if (!in) return absl::InvalidArgumentError(args[2] + ": shorter than input_dim x batch floats");
  Mlp::Workspace ws;
  Eigen::MatrixXf y = packed.Infer(x, &ws);
  std::ofstream(args[3], std::ios::binary)
      .write(reinterpret_cast<const char*>(y.data()), y.size() * sizeof(float));
  return absl::OkStatus();
}

PolicyLowRank LowRankFromFlags() {
  return {.window = absl::GetFlag(FLAGS_window_rank), .hidden = absl::GetFlag(FLAGS_hidden_rank)};
}

absl::Status WriteFloats(const std::string& path, const Eigen::MatrixXf& m) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(m.data()), m.size() * sizeof(float));
  return f ? absl::OkStatus() : absl::InternalError("cannot write " + path);
}

// `dump`: the step's networks and token table. Weights are written
// transposed (in x out, column-major: row-major out x in), so a reader gets
// W as a C-order [out, in] array; the token table likewise as [K, hidden].
absl::Status Dump(const LowLevelPolicy& p, const std::string& dir) {
  std::string manifest =
      absl::StrCat("window_rank ", p.window_rank(), "\nhidden_rank ", p.hidden_rank(), "\ndim ",
                   p.config().dim, "\nwindow ", p.config().window, "\nnoise ", p.config().noise_dim,
                   "\nhidden ", p.config().hidden, "\ntokens ", p.token_table().cols(), "\n");
  const std::vector<const Mlp*> nets = p.StepNetworks();
  for (size_t i = 0; i < nets.size(); ++i) {
    const Mlp& net = *nets[i];
    absl::StrAppend(&manifest, "net ", i, " ", net.num_layers(), " ",
                    ActivationName(net.hidden_activation()), " ",
                    ActivationName(net.output_activation()), "\n");
    for (int l = 0; l < net.num_layers(); ++l) {
      absl::StrAppend(&manifest, "layer ", i, " ", l, " ", net.weight(l).rows(), " ",
                      net.weight(l).cols(), "\n");
      const std::string stem = absl::StrCat(dir, "/net", i, ".", l);
      if (absl::Status s = WriteFloats(stem + ".w.f32", net.weight(l).transpose()); !s.ok())
        return s;
      if (absl::Status s = WriteFloats(stem + ".b.f32", net.bias(l)); !s.ok()) return s;
    }
  }
  if (absl::Status s = WriteFloats(dir + "/token_table.f32", p.token_table()); !s.ok()) return s;
  std::ofstream(dir + "/manifest.txt") << manifest;
  return absl::OkStatus();
}

// `apply-step`: StepNetwork on [window, noise] x BATCH floats with the token
// ids' table columns (int32 each).
absl::Status ApplyStep(const LowLevelPolicy& p, const std::vector<std::string>& args) {
  absl::StatusOr<int> batch = ParseBatch(args[5]);
  if (!batch.ok()) return batch.status();
  const int rows = p.config().dim * p.config().window + p.config().noise_dim;
  Eigen::MatrixXf x(rows, *batch);
  std::ifstream in(args[2], std::ios::binary);
  in.read(reinterpret_cast<char*>(x.data()), x.size() * sizeof(float));
  if (!in) return absl::InvalidArgumentError(args[2] + ": shorter than inputs x batch floats");
  std::vector<int32_t> ids(*batch);
  std::ifstream id(args[3], std::ios::binary);
  id.read(reinterpret_cast<char*>(ids.data()), ids.size() * sizeof(int32_t));
  if (!id) return absl::InvalidArgumentError(args[3] + ": shorter than batch int32 token ids");
  LowLevelPolicy::Workspace ws;
  ws.first_bias.resize(p.token_table().rows(), *batch);
  for (int b = 0; b < *batch; ++b) {
    if (ids[b] < 0 || ids[b] >= p.token_table().cols())
      return absl::InvalidArgumentError(absl::StrCat("token id ", ids[b], " out of range"));
    ws.first_bias.col(b) = p.token_table().col(ids[b]);
  }
  return WriteFloats(args[4], p.StepNetwork(x, &ws));
}

// `time` (low rank): StepNetwork alone and the whole low-rank step, on one
// thread and on two.
void TimeLowRank(const MotionModel& m, const std::vector<int>& batches, const char* precision) {
  const LowLevelPolicy& p = *m.policy();
  const int rows = p.config().dim * p.config().window + p.config().noise_dim;
  for (const int batch : batches) {
    for (int threads : {1, 2}) {
      if (threads == 2 && batch < 2) continue;
      const int halves[2] = {threads == 1 ? batch : batch / 2, batch - batch / 2};
      Eigen::MatrixXf xs[2];
      LowLevelPolicy::Workspace nws[2], sws[2];
      std::vector<PolicyState> states[2];
      std::vector<PolicyState*> ptrs[2];
      Eigen::MatrixXf outs[2];
      for (int t = 0; t < threads; ++t) {
        xs[t] = Eigen::MatrixXf::Random(rows, halves[t]);
        nws[t].first_bias.resize(p.token_table().rows(), halves[t]);
        for (int b = 0; b < halves[t]; ++b) {
          nws[t].first_bias.col(b) = p.token_table().col(b % m.codebook_size());
          states[t].push_back(p.NewState(t * batch + b + 1, b % m.codebook_size(), {}));
        }
        for (PolicyState& s : states[t]) ptrs[t].push_back(&s);
        outs[t].resize(p.config().dim, halves[t]);
        p.StepNetwork(xs[t], &nws[t]);
        p.Step(ptrs[t], &sws[t], &outs[t]);
      }
      std::atomic<float> sink{0};
      auto net = [&](int t) {
        sink.store(p.StepNetwork(xs[t], &nws[t])(0, 0), std::memory_order_relaxed);
      };
      auto step = [&](int t) { p.Step(ptrs[t], &sws[t], &outs[t]); };
      const char* suffix = threads == 2 ? "-2t" : "";
      std::printf("%d lowrank%s%s %.4f\n", batch, precision, suffix,
                  threads == 1 ? BestUsPerFrame(batch, [&] { net(0); })
                               : BestUsPerFrameTwoThreads(batch, net));
      std::printf("%d step-lowrank%s%s %.4f\n", batch, precision, suffix,
                  threads == 1 ? BestUsPerFrame(batch, [&] { step(0); })
                               : BestUsPerFrameTwoThreads(batch, step));
    }
  }
}

// The whole step on two threads, each half of the batch with its own
// workspace: "NAME-2t".
void TimeStepTwoThreads(const MotionModel& m, int batch, const std::string& name) {
  const LowLevelPolicy& p = *m.policy();
  std::vector<PolicyState> states[2];
  std::vector<PolicyState*> ptrs[2];
  LowLevelPolicy::Workspace sws[2];
  Eigen::MatrixXf outs[2];
  for (int t = 0; t < 2; ++t) {
    const int half = t == 0 ? batch / 2 : batch - batch / 2;
    for (int b = 0; b < half; ++b)
      states[t].push_back(p.NewState(t * batch + b + 1, b % m.codebook_size(), {}));
    for (PolicyState& s : states[t]) ptrs[t].push_back(&s);
    outs[t].resize(p.config().dim, half);
    p.Step(ptrs[t], &sws[t], &outs[t]);
  }
  const double step2 =
      BestUsPerFrameTwoThreads(batch, [&](int t) { p.Step(ptrs[t], &sws[t], &outs[t]); });
  std::printf("%d %s-2t %.4f\n", batch, name.c_str(), step2);
}

// `time`: each kernel's network inference, then the whole serving step.
absl::Status Time(const Checkpoint& c, const LowLevelPolicy& policy,
                  const std::vector<int>& batches) {
  const Mlp& net = policy.net();
  std::vector<PackedMlp> kernels = {PackedMlp(net, PackedMlp::Kernel::kEigen)};
  std::vector<std::pair<std::string, std::shared_ptr<const MotionModel>>> steps;
  for (PackedMlp::Precision p :
       {PackedMlp::Precision::kFp32, PackedMlp::Precision::kBf16, PackedMlp::Precision::kInt16}) {
    if (p == PackedMlp::Precision::kBf16 && !PackedMlp::CpuHasAvx512()) continue;
    if (p == PackedMlp::Precision::kInt16 && !PackedMlp::CpuHasAvx2()) continue;
    absl::StatusOr<std::shared_ptr<const MotionModel>> m =
        LoadMotionModel(c, {.weights = p, .require_policy = true});
    if (!m.ok()) return m.status();
    steps.emplace_back(p == PackedMlp::Precision::kFp32
                           ? "step"
                           : absl::StrCat("step-", PackedMlp::PrecisionName(p)),
                       *m);
  }
  // The serving kernel (kAuto's choice) second: the two-thread lines use it.
  if (PackedMlp::CpuHasAvx512()) {
    kernels.emplace_back(net, PackedMlp::Kernel::kAvx512);
    kernels.emplace_back(net, PackedMlp::Kernel::kAvx512, PackedMlp::Precision::kBf16);
  }
  if (PackedMlp::CpuHasAvx2()) {
    kernels.emplace_back(net, PackedMlp::Kernel::kAvx2);
    kernels.emplace_back(net, PackedMlp::Kernel::kAvx2, PackedMlp::Precision::kInt16);
  }
  for (const int batch : batches) {
    for (const PackedMlp& packed : kernels) {
      Eigen::MatrixXf x = Eigen::MatrixXf::Random(net.in_dim(), batch);
      Mlp::Workspace ws;
      net.Reserve(batch, &ws);
      float sink = 0;
      const double best = BestUsPerFrame(batch, [&] { sink += packed.Infer(x, &ws)(0, 0); });
      if (sink == 12345.678f) std::printf(" ");
      std::printf("%d %s%s %.4f\n", batch, PackedMlp::KernelName(packed.kernel()),
                  packed.precision() == PackedMlp::Precision::kFp32
                      ? ""
                      : PackedMlp::PrecisionName(packed.precision()),
                  best);
    }
    for (const auto& [name, model] : steps) {
      const LowLevelPolicy& p = *model->policy();
      std::vector<PolicyState> states;
      std::vector<PolicyState*> ptrs;
      for (int b = 0; b < batch; ++b)
        states.push_back(p.NewState(b + 1, b % model->codebook_size(), {}));
      for (PolicyState& s : states) ptrs.push_back(&s);
      LowLevelPolicy::Workspace ws;
      Eigen::MatrixXf out(p.config().dim, batch);
      p.Step(ptrs, &ws, &out);
      const double best = BestUsPerFrame(batch, [&] { p.Step(ptrs, &ws, &out); });
      std::printf("%d %s %.4f\n", batch, name.c_str(), best);
    }
    if (batch < 2) continue;
    // Two threads: the serving kernel's network and the fp32 step (and the
    // int16 ones), each half of the batch on its own thread with its own
    // workspace.
    std::vector<const PackedMlp*> two = {kernels.size() > 1 ? &kernels[1] : &kernels[0]};
    for (const PackedMlp& k : kernels)
      if (k.precision() == PackedMlp::Precision::kInt16) two.push_back(&k);
    Eigen::MatrixXf xs[2] = {Eigen::MatrixXf::Random(net.in_dim(), batch / 2),
                             Eigen::MatrixXf::Random(net.in_dim(), batch - batch / 2)};
    Mlp::Workspace wss[2];
    net.Reserve(batch, &wss[0]);
    net.Reserve(batch, &wss[1]);
    std::atomic<float> sink{0};
    for (const PackedMlp* serving : two) {
      const double net2 = BestUsPerFrameTwoThreads(batch, [&](int t) {
        sink.store(serving->Infer(xs[t], &wss[t])(0, 0), std::memory_order_relaxed);
      });
      std::printf("%d %s%s-2t %.4f\n", batch, PackedMlp::KernelName(serving->kernel()),
                  serving->precision() == PackedMlp::Precision::kFp32
                      ? ""
                      : PackedMlp::PrecisionName(serving->precision()),
                  net2);
    }
    for (const auto& [name, model] : steps) {
      if (name != "step-bf16") TimeStepTwoThreads(*model, batch, name);
    }
  }
  return absl::OkStatus();
}

absl::Status Run(const std::vector<std::string>& args) {
  const bool apply =
      args.size() >= 2 && args[1] == "apply" && (args.size() == 5 || args.size() == 6);
  const bool time = args.size() >= 3 && args[1] == "time";
  const bool dump = args.size() == 3 && args[1] == "dump";
  const bool apply_step = args.size() == 6 && args[1] == "apply-step";
  if (!apply && !time && !dump && !apply_step)
    return absl::InvalidArgumentError(
        "expected CKPT apply IN OUT BATCH [kernel], CKPT time BATCH..., CKPT dump DIR or CKPT "
        "apply-step IN IDS OUT BATCH");
  absl::StatusOr<Checkpoint> c = ReadCheckpointFile(args[0]);
  if (!c.ok()) return c.status();
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(*c, {.require_policy = true});
  if (!m.ok()) return m.status();
  if (apply) return Apply((*m)->policy()->net(), args);
  const PolicyLowRank low_rank = LowRankFromFlags();
  const std::string weights = absl::GetFlag(FLAGS_weights);
  if (absl::Status s = CheckChoice("weights", weights, {"fp32", "int16"}); !s.ok()) return s;
  const bool has_rank = low_rank.window > 0 || low_rank.hidden > 0;
  if (apply_step) {
    absl::StatusOr<std::shared_ptr<const MotionModel>> step =
        LoadMotionModel(*c, {.weights = *PackedMlp::PrecisionFromName(weights),
                             .low_rank = low_rank,
                             .require_policy = true});
    if (!step.ok()) return step.status();
    return ApplyStep(*(*step)->policy(), args);
  }
  absl::StatusOr<std::shared_ptr<const MotionModel>> lr =
      has_rank ? LoadMotionModel(*c, {.low_rank = low_rank, .require_policy = true}) : *m;
  if (!lr.ok()) return lr.status();
  if (dump) return Dump(*(*lr)->policy(), args[2]);
  std::vector<int> batches;
  for (size_t i = 2; i < args.size(); ++i) {
    absl::StatusOr<int> b = ParseBatch(args[i]);
    if (!b.ok()) return b.status();
    batches.push_back(*b);
  }
  if (absl::Status s = Time(*c, *(*m)->policy(), batches); !s.ok()) return s;
  if (!has_rank) return absl::OkStatus();
  TimeLowRank(**lr, batches, "");
  if (PackedMlp::CpuHasAvx2()) {
    absl::StatusOr<std::shared_ptr<const MotionModel>> q = LoadMotionModel(
        *c,
        {.weights = PackedMlp::Precision::kInt16, .low_rank = low_rank, .require_policy = true});
    if (!q.ok()) return q.status();
    TimeLowRank(**q, batches, "-int16");
  }
  return absl::OkStatus();
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl =
      undriven::ParseCommandLineOrExit(argc, argv, undriven::kUsage);
  return undriven::ExitCode("undriven-mlp-io", undriven::Run(cl.positional));
}
