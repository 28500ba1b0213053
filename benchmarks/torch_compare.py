#!/usr/bin/env python3
"""The same policy network in PyTorch (Debian's python3-torch with OpenBLAS)
and in Undriven's inference (PackedMlp, both kernels), same weights, timed in
one run.

Reads the checkpoint format directly (engine/checkpoint/checkpoint.h), builds
the MLP in torch, checks every Undriven kernel's outputs against torch on the
same inputs, then times torch eager at batch 1, 64 and 256 at its best thread
count (1 or 2) and Undriven on one thread, and prints a markdown table. The
ratio is against the serving kernel (AVX-512 where the CPU has it).

usage: torch_compare.py CKPT MLP_IO_BIN
"""
import os
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ckpt_reader import read_checkpoint  # noqa: E402


def build_torch(config, tensors):
    layers = int(config["policy.layers"]) + 1
    mods = []
    for l in range(layers):
        w, bias = tensors[f"policy.net.{l}.w"], tensors[f"policy.net.{l}.b"]
        lin = torch.nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(w))
            lin.bias.copy_(torch.from_numpy(bias[:, 0]))
        mods.append(lin)
        mods.append(torch.nn.Tanh() if l == layers - 1 else torch.nn.ReLU())
    return torch.nn.Sequential(*mods).eval()


def time_torch(net, batch, in_dim, threads):
    torch.set_num_threads(threads)
    x = torch.randn(batch, in_dim)
    best = 1e30
    with torch.inference_mode():
        for _ in range(5):
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < 0.2:
                net(x)
                n += 1
            best = min(best, (time.perf_counter() - t0) / n / batch * 1e6)
    return best


def main():
    ckpt, tool = sys.argv[1], sys.argv[2]
    config, tensors = read_checkpoint(ckpt)
    net = build_torch(config, tensors)
    in_dim = tensors["policy.net.0.w"].shape[1]
    # Same outputs?
    rng = np.random.default_rng(1)
    batch = 64
    x = rng.standard_normal((batch, in_dim)).astype(np.float32)
    batches = [1, 64, 256]
    out = subprocess.run([tool, ckpt, "time"] + [str(b) for b in batches], check=True, capture_output=True, text=True)
    ours_us = {}
    for line in out.stdout.split("\n"):
        if line.strip():
            b, kernel, us = line.split()
            ours_us.setdefault(kernel, {})[int(b)] = float(us)
    with torch.inference_mode():
        ref = net(torch.from_numpy(x)).numpy()
    for kernel in [k for k in ours_us if not k.startswith("step")]:
        with tempfile.TemporaryDirectory() as d:
            xi, yo = os.path.join(d, "in.f32"), os.path.join(d, "out.f32")
            x.tofile(xi)  # row-major batch x in = column-major in x batch
            subprocess.run([tool, ckpt, "apply", xi, yo, str(batch), kernel], check=True)
            ours = np.fromfile(yo, dtype=np.float32).reshape(batch, -1)
        err = float(np.abs(ours - ref).max())
        print(f"{kernel}: max |ours - torch| over {batch} x {ref.shape[1]} outputs: {err:.2e}")
        # bf16 weights (opt-in) are not fp32's: bounded, not equal.
        limit = 5e-2 if kernel.endswith("bf16") else 1e-4
        assert err < limit, f"{kernel} outputs differ beyond tolerance {limit}"
    serving = next((k for k in ("avx512", "avx2") if k in ours_us), "eigen")
    blas = sorted({l.split()[-1] for l in open("/proc/self/maps") if "blas" in l.lower() and ".so" in l})
    print(f"torch {torch.__version__}; BLAS libraries mapped: {', '.join(blas) or 'none'}")
    # The network (same computation as torch's), and the whole serving step
    # (LowLevelPolicy::Step, whose first layer takes its token part from a
    # per-token table: equal outputs, tests/policy_test.cc).
    print(f"| batch | Undriven {serving} network (1 thread) us/frame | Undriven eigen network us/frame "
          "| Undriven step us/frame | PyTorch eager best us/frame (threads) | PyTorch / Undriven network "
          "| PyTorch / Undriven step |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for b in batches:
        t1, t2 = time_torch(net, b, in_dim, 1), time_torch(net, b, in_dim, 2)
        best, th = (t1, 1) if t1 <= t2 else (t2, 2)
        rows.append((b, best, th))
        ours = ours_us[serving][b]
        step = ours_us["step"][b]
        print(f"| {b} | {ours:.2f} | {ours_us['eigen'][b]:.2f} | {step:.2f} | {best:.2f} ({th}) "
              f"| {best / ours:.1f}x | {best / step:.1f}x |")
    if "step-bf16" in ours_us:
        print()
        print("Opt-in bfloat16 weights (--weights=bf16; fp32 arithmetic), against the same fp32 PyTorch times:")
        print("| batch | Undriven avx512bf16 network us/frame | Undriven step-bf16 us/frame "
              "| PyTorch / network | PyTorch / step |")
        print("|---|---|---|---|---|")
        for b, best, th in rows:
            nb, sb = ours_us["avx512bf16"][b], ours_us["step-bf16"][b]
            print(f"| {b} | {nb:.2f} | {sb:.2f} | {best / nb:.1f}x | {best / sb:.1f}x |")


if __name__ == "__main__":
    main()
