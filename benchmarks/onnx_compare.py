#!/usr/bin/env python3
"""The policy network in ONNX Runtime next to Undriven's own, same weights,
timed in one run.

Builds the checkpoint's policy network as an ONNX graph with Debian's
python3-onnx (Gemm + Relu per hidden layer, Gemm + Tanh at the end: the
network torch_compare.py builds in PyTorch), checks ONNX Runtime's outputs
against Undriven's on the same inputs, then times ONNX Runtime (the npm
package onnxruntime-node, its bundled CPU library, run from Node.js) at batch
1 / 64 / 256 / 1024 with 1 and 2 intra-op threads, and Undriven's network
(PackedMlp, the serving kernel) and whole serving step (LowLevelPolicy::Step)
on 1 and 2 threads (undriven-mlp-io time). ONNX Runtime's JavaScript call
costs something per call on top of the graph: a Shape graph over an
input of the same size gives it, and it is subtracted (both columns shown).

usage: onnx_compare.py CKPT MLP_IO_BIN ORT_NODE_MODULES
  ORT_NODE_MODULES: a node_modules holding onnxruntime-node 1.17.3, installed
  with `npm install --ignore-scripts onnxruntime-node@1.17.3` (its install
  script fetches GPU extras from elsewhere; the CPU library ships in the package).
"""
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ckpt_reader import read_checkpoint  # noqa: E402

BATCHES = [1, 64, 256, 1024]

NODE_SCRIPT = r"""
const ort = require(process.argv[2] + "/onnxruntime-node");
const fs = require("fs");
const [model, identity, inDim, outPath, inPath] = process.argv.slice(3);
const D = Number(inDim);
const batches = %s;
async function best(session, name, feed) {
  let out = 1e30;
  for (let rep = 0; rep < 5; ++rep) {
    let n = 0;
    const t0 = process.hrtime.bigint();
    let el = 0;
    do {
      await session.run(feed);
      ++n;
      el = Number(process.hrtime.bigint() - t0) / 1e9;
    } while (el < 0.2);
    out = Math.min(out, el / n);
  }
  return out;
}
(async () => {
  const results = [];
  for (const threads of [1, 2]) {
    const opts = {intraOpNumThreads: threads, interOpNumThreads: 1, executionMode: "sequential",
                  graphOptimizationLevel: "all"};
    const net = await ort.InferenceSession.create(model, opts);
    const id = await ort.InferenceSession.create(identity, opts);
    for (const b of batches) {
      const x = new ort.Tensor("float32", Float32Array.from({length: b * D}, () => Math.random() - 0.5), [b, D]);
      const tNet = await best(net, "x", {x});
      const tId = await best(id, "x", {x});
      results.push({threads, batch: b, net_s: tNet, call_s: tId});
    }
    if (threads === 1) {  // outputs for the equality check
      const raw = fs.readFileSync(inPath);
      const xin = new Float32Array(raw.buffer, raw.byteOffset, raw.length / 4);
      const y = await net.run({x: new ort.Tensor("float32", xin, [xin.length / D, D])});
      fs.writeFileSync(outPath, Buffer.from(y.y.data.buffer));
    }
  }
  console.log(JSON.stringify({version: ort.env.versions ? ort.env.versions : "", results}));
})().catch((e) => { console.error(e); process.exit(1); });
"""


def build_onnx(config, tensors, path):
    layers = int(config["policy.layers"]) + 1
    inits, nodes = [], []
    prev = "x"
    for l in range(layers):
        w, b = tensors[f"policy.net.{l}.w"], tensors[f"policy.net.{l}.b"][:, 0]
        inits += [numpy_helper.from_array(w.astype(np.float32), f"w{l}"),
                  numpy_helper.from_array(b.astype(np.float32), f"b{l}")]
        nodes.append(helper.make_node("Gemm", [prev, f"w{l}", f"b{l}"], [f"g{l}"], transB=1))
        out = "y" if l == layers - 1 else f"h{l}"
        nodes.append(helper.make_node("Tanh" if l == layers - 1 else "Relu", [f"g{l}"], [out]))
        prev = out
    in_dim = tensors["policy.net.0.w"].shape[1]
    out_dim = tensors[f"policy.net.{layers - 1}.w"].shape[0]
    graph = helper.make_graph(
        nodes, "undriven_policy",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", in_dim])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", out_dim])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8  # what onnxruntime 1.17 reads
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return in_dim, out_dim


def build_identity(in_dim, path):
    # The same input in, two integers out (its shape): the cost of a call
    # (input tensor across the JS binding, session run, output back) without
    # the network's arithmetic.
    graph = helper.make_graph(
        [helper.make_node("Shape", ["x"], ["y"])], "call_cost",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", in_dim])],
        [helper.make_tensor_value_info("y", TensorProto.INT64, [2])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, path)


def main():
    ckpt, tool, modules = sys.argv[1:4]
    config, tensors = read_checkpoint(ckpt)
    with tempfile.TemporaryDirectory() as d:
        model, identity = os.path.join(d, "policy.onnx"), os.path.join(d, "identity.onnx")
        in_dim, out_dim = build_onnx(config, tensors, model)
        build_identity(in_dim, identity)
        rng = np.random.default_rng(1)
        check_batch = 64
        x = rng.standard_normal((check_batch, in_dim)).astype(np.float32)
        xi, yo, ort_out = (os.path.join(d, n) for n in ("in.f32", "ours.f32", "ort.f32"))
        x.tofile(xi)
        script = os.path.join(d, "time.js")
        with open(script, "w") as f:
            f.write(NODE_SCRIPT % json.dumps(BATCHES))
        # Undriven first, then ONNX Runtime: same machine, same minute.
        out = subprocess.run([tool, ckpt, "time"] + [str(b) for b in BATCHES], check=True,
                             capture_output=True, text=True).stdout
        ours = {}
        for line in out.split("\n"):
            if line.strip():
                b, kernel, us = line.split()
                ours.setdefault(kernel, {})[int(b)] = float(us)
        node = subprocess.run(["node", script, os.path.abspath(modules), model, identity, str(in_dim),
                               ort_out, xi], check=True, capture_output=True, text=True)
        ort = json.loads(node.stdout.strip().split("\n")[-1])
        subprocess.run([tool, ckpt, "apply", xi, yo, str(check_batch)], check=True)
        a = np.fromfile(yo, dtype=np.float32).reshape(check_batch, out_dim)
        b = np.fromfile(ort_out, dtype=np.float32).reshape(check_batch, out_dim)
        err = float(np.abs(a - b).max())
    layers = int(config["policy.layers"]) + 1
    flops = sum(2 * tensors[f"policy.net.{l}.w"].size for l in range(layers))
    print(f"network {in_dim} -> ... -> {out_dim} ({int(config['policy.layers'])} hidden layers, "
          f"{flops / 1e3:.0f} k FLOP per frame); "
          f"max |Undriven - ONNX Runtime| over {check_batch} x {out_dim} outputs: {err:.2e}")
    assert err < 1e-4, "ONNX Runtime and Undriven disagree"
    serving = next((k for k in ("avx512", "avx2") if k in ours), "eigen")
    print(f"onnxruntime-node 1.17.3 (bundled CPU library) via Node {subprocess.run(['node', '--version'], capture_output=True, text=True).stdout.strip()}")
    print("| batch | threads | ONNX Runtime us/frame (raw) | JS call us/frame (Shape graph) "
          "| ONNX Runtime less call us/frame | Undriven network us/frame | Undriven step us/frame "
          "| ORT (less call) / Undriven network | ORT (less call) / Undriven step "
          "| GFLOP/s per thread: ORT (less call) / Undriven network |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in ort["results"]:
        bt, th = r["batch"], r["threads"]
        raw = r["net_s"] / bt * 1e6
        call = r["call_s"] / bt * 1e6
        less = max(raw - call, 1e-9)
        if th == 1:
            net, step = ours[serving][bt], ours["step"][bt]
        elif bt >= 2:
            net, step = ours[f"{serving}-2t"][bt], ours["step-2t"][bt]
        else:
            continue  # a batch of one is not split
        print(f"| {bt} | {th} | {raw:.2f} | {call:.2f} | {less:.2f} | {net:.2f} | {step:.2f} "
              f"| {less / net:.2f}x | {less / step:.2f}x "
              f"| {flops / less / 1e3 / th:.1f} / {flops / net / 1e3 / th:.1f} |")


if __name__ == "__main__":
    main()
