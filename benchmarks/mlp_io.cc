// undriven-mlp-io: runs a checkpoint's policy network, for the PyTorch
// comparison (benchmarks/torch_compare.py).
//
//   undriven-mlp-io CKPT apply IN.f32 OUT.f32 BATCH [eigen|avx512|avx512bf16]
//       in: input_dim x BATCH floats (column-major); default kernel: the serving one
//   undriven-mlp-io CKPT time BATCH...
//       prints "batch kernel us_per_frame" lines, for each kernel this CPU runs
//
// `time` runs the policy network's inference (PackedMlp::Infer, the kernel
// LowLevelPolicy::Step uses; the same network PyTorch runs) for ~1 s per batch
// size and kernel on one thread and reports the best of 5 repeats; then the
// whole serving step (kernel "step": LowLevelPolicy::Step — input assembly,
// the first layer's token part from its per-token table, the network, bound,
// range guard and window update) the same way, with fp32 weights ("step")
// and, on AVX-512 CPUs, bfloat16 weights ("step-bf16", --weights=bf16).
#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "engine/checkpoint/checkpoint.h"
#include "engine/policy/policy.h"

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

int main(int argc, char** argv) {
  using namespace undriven;
  if (argc < 4) {
    std::fprintf(stderr, "usage: undriven-mlp-io CKPT apply IN OUT BATCH | CKPT time BATCH...\n");
    return 2;
  }
  absl::StatusOr<Checkpoint> c = ReadCheckpointFile(argv[1]);
  if (!c.ok()) {
    std::fprintf(stderr, "%s\n", std::string(c.status().message()).c_str());
    return 1;
  }
  absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> p = LowLevelPolicy::FromCheckpoint(*c);
  if (!p.ok()) {
    std::fprintf(stderr, "%s\n", std::string(p.status().message()).c_str());
    return 1;
  }
  const Mlp& net = (*p)->net();
  const std::string mode = argv[2];
  if (mode == "apply" && (argc == 6 || argc == 7)) {
    const int batch = std::stoi(argv[5]);
    const std::string kname = argc == 7 ? argv[6] : "auto";
    PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto;
    PackedMlp::Precision precision = PackedMlp::Precision::kFp32;
    if (kname == "eigen") {
      kernel = PackedMlp::Kernel::kEigen;
    } else if (kname == "avx512") {
      kernel = PackedMlp::Kernel::kAvx512;
    } else if (kname == "avx512bf16") {
      kernel = PackedMlp::Kernel::kAvx512;
      precision = PackedMlp::Precision::kBf16;
    } else if (kname != "auto") {
      std::fprintf(stderr, "unknown kernel %s (eigen, avx512, avx512bf16, auto)\n", kname.c_str());
      return 2;
    }
    PackedMlp packed(net, kernel, precision);
    if (kernel != PackedMlp::Kernel::kAuto && packed.kernel() != kernel) {
      std::fprintf(stderr, "this CPU cannot run the %s kernel\n", kname.c_str());
      return 1;
    }
    Eigen::MatrixXf x(net.in_dim(), batch);
    std::ifstream in(argv[3], std::ios::binary);
    in.read(reinterpret_cast<char*>(x.data()), x.size() * sizeof(float));
    if (!in) {
      std::fprintf(stderr, "short input file\n");
      return 1;
    }
    Mlp::Workspace ws;
    Eigen::MatrixXf y = packed.Infer(x, &ws);
    std::ofstream(argv[4], std::ios::binary)
        .write(reinterpret_cast<const char*>(y.data()), y.size() * sizeof(float));
    return 0;
  }
  if (mode == "time") {
    std::vector<PackedMlp> kernels = {PackedMlp(net, PackedMlp::Kernel::kEigen)};
    if (PackedMlp::CpuHasAvx512()) {
      kernels.emplace_back(net, PackedMlp::Kernel::kAvx512);
      kernels.emplace_back(net, PackedMlp::Kernel::kAvx512, PackedMlp::Precision::kBf16);
    }
    std::vector<std::pair<std::string, std::shared_ptr<const LowLevelPolicy>>> steps = {{"step", *p}};
    if (PackedMlp::CpuHasAvx512()) {
      absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> b =
          LowLevelPolicy::FromCheckpoint(*c, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kBf16);
      if (b.ok()) steps.emplace_back("step-bf16", *b);
    }
    for (int i = 3; i < argc; ++i) {
      for (const PackedMlp& packed : kernels) {
        const int batch = std::stoi(argv[i]);
        Eigen::MatrixXf x = Eigen::MatrixXf::Random(net.in_dim(), batch);
        Mlp::Workspace ws;
        net.Reserve(batch, &ws);
        float sink = 0;
        const double best = BestUsPerFrame(batch, [&] { sink += packed.Infer(x, &ws)(0, 0); });
        if (sink == 12345.678f) std::printf(" ");
        std::printf("%d %s%s %.4f\n", batch, PackedMlp::KernelName(packed.kernel()),
                    packed.precision() == PackedMlp::Precision::kBf16 ? "bf16" : "", best);
      }
      for (const auto& [name, policy] : steps) {
        const int batch = std::stoi(argv[i]);
        std::vector<PolicyState> states;
        std::vector<PolicyState*> ptrs;
        for (int b = 0; b < batch; ++b) states.push_back(policy->NewState(b + 1, b % policy->vqvae().codebook_size(), {}));
        for (PolicyState& s : states) ptrs.push_back(&s);
        LowLevelPolicy::Workspace ws;
        Eigen::MatrixXf out(policy->config().dim, batch);
        policy->Step(ptrs, &ws, &out);
        const double best = BestUsPerFrame(batch, [&] { policy->Step(ptrs, &ws, &out); });
        std::printf("%d %s %.4f\n", batch, name.c_str(), best);
      }
    }
    return 0;
  }
  std::fprintf(stderr, "bad arguments\n");
  return 2;
}
