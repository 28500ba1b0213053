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

With --window_rank=R [--hidden_rank=R] it compares the low-rank step
instead (undriven-server --window_rank / --hidden_rank): the networks
LowLevelPolicy::StepNetwork runs, dumped by `undriven-mlp-io dump`, as an
ONNX graph over the serving input (window and noise as two inputs, so ONNX
Runtime slices nothing; the token table's rows by Gather), against
Undriven's StepNetwork ("network") and low-rank Step ("step").

With --weights=int16 Undriven's side is its 16-bit fixed-point network and
step (undriven-server --weights=int16); the outputs are then checked to
within the fixed point's error rather than float rounding. With --ort_int8
ONNX Runtime runs its own 8-bit form of the same graph — each Gemm as
DynamicQuantizeLinear (uint8 inputs, a scale and zero point per call) +
MatMulInteger with int8 weights (a scale per output) + the scales and bias
in float, the form onnxruntime.quantization.quantize_dynamic emits.

usage: onnx_compare.py CKPT MLP_IO_BIN ORT_NODE_MODULES [--window_rank=R] [--hidden_rank=R]
                       [--weights=int16] [--ort_int8]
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
const [model, identity, specJson, outPath] = process.argv.slice(3);
// Inputs: [{name, type: "float32" | "int64", cols (0: one value a row), max, path}].
const spec = JSON.parse(specJson);
const batches = %s;
function feedFor(b) {
  const feed = {};
  for (const s of spec) {
    const dims = s.cols ? [b, s.cols] : [b];
    const n = b * (s.cols || 1);
    feed[s.name] = s.type === "int64"
        ? new ort.Tensor("int64", BigInt64Array.from({length: n}, (_, i) => BigInt(i %% s.max)), dims)
        : new ort.Tensor("float32", Float32Array.from({length: n}, () => Math.random() - 0.5), dims);
  }
  return feed;
}
function feedFromFiles() {
  const feed = {};
  for (const s of spec) {
    const raw = fs.readFileSync(s.path);
    if (s.type === "int64") {
      const v = new BigInt64Array(raw.buffer, raw.byteOffset, raw.length / 8);
      feed[s.name] = new ort.Tensor("int64", v, s.cols ? [v.length / s.cols, s.cols] : [v.length]);
    } else {
      const v = new Float32Array(raw.buffer, raw.byteOffset, raw.length / 4);
      feed[s.name] = new ort.Tensor("float32", v, [v.length / s.cols, s.cols]);
    }
  }
  return feed;
}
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
      const feed = feedFor(b);
      const tNet = await best(net, "x", feed);
      const tId = await best(id, "x", feed);
      results.push({threads, batch: b, net_s: tNet, call_s: tId});
    }
    if (threads === 1) {  // outputs for the equality check
      const y = await net.run(feedFromFiles());
      fs.writeFileSync(outPath, Buffer.from(y.y.data.buffer));
    }
  }
  console.log(JSON.stringify({version: ort.env.versions ? ort.env.versions : "", results}));
})().catch((e) => { console.error(e); process.exit(1); });
"""


def dense(nodes, inits, x, w, b, name, out, int8):
    """out = x w^T + b: a Gemm, or with int8 ONNX Runtime's dynamic 8-bit form."""
    if not int8:
        inits += [numpy_helper.from_array(w.astype(np.float32), f"w{name}"),
                  numpy_helper.from_array(b.astype(np.float32), f"b{name}")]
        nodes.append(helper.make_node("Gemm", [x, f"w{name}", f"b{name}"], [out], transB=1))
        return
    scale = np.abs(w).max(axis=1) / 127.0
    scale[scale == 0] = 1.0
    wq = np.clip(np.rint(w / scale[:, None]), -127, 127).astype(np.int8).T  # in x out
    inits += [numpy_helper.from_array(np.ascontiguousarray(wq), f"wq{name}"),
              numpy_helper.from_array(scale.astype(np.float32), f"ws{name}"),
              numpy_helper.from_array(b.astype(np.float32), f"b{name}")]
    nodes += [
        helper.make_node("DynamicQuantizeLinear", [x], [f"xq{name}", f"xs{name}", f"xz{name}"]),
        helper.make_node("MatMulInteger", [f"xq{name}", f"wq{name}", f"xz{name}"], [f"yi{name}"]),
        helper.make_node("Cast", [f"yi{name}"], [f"yf{name}"], to=TensorProto.FLOAT),
        helper.make_node("Mul", [f"xs{name}", f"ws{name}"], [f"s{name}"]),
        helper.make_node("Mul", [f"yf{name}", f"s{name}"], [f"ym{name}"]),
        helper.make_node("Add", [f"ym{name}", f"b{name}"], [out]),
    ]


def build_onnx(config, tensors, path, int8=False):
    layers = int(config["policy.layers"]) + 1
    inits, nodes = [], []
    prev = "x"
    for l in range(layers):
        w, b = tensors[f"policy.net.{l}.w"], tensors[f"policy.net.{l}.b"][:, 0]
        dense(nodes, inits, prev, w, b, str(l), f"g{l}", int8)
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


def value_info(s):
    t = TensorProto.INT64 if s["type"] == "int64" else TensorProto.FLOAT
    return helper.make_tensor_value_info(s["name"], t, ["batch", s["cols"]] if s["cols"] else ["batch"])


def build_identity(spec, path):
    # The same inputs in, their shapes out: the cost of a call (input tensors
    # across the JS binding, session run, output back) without the network's
    # arithmetic.
    nodes = [helper.make_node("Shape", [s["name"]], [f"s{i}"]) for i, s in enumerate(spec)]
    nodes.append(helper.make_node("Concat", [f"s{i}" for i in range(len(spec))], ["y"], axis=0))
    graph = helper.make_graph(
        nodes, "call_cost", [value_info(s) for s in spec],
        [helper.make_tensor_value_info("y", TensorProto.INT64, [None])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, path)


def build_lowrank_onnx(dump, path, int8=False):
    """The low-rank step's networks (undriven-mlp-io dump) over the serving
    input: xw (window), xn (noise), ids (tokens; the token table's rows)."""
    man = {}
    nets = []
    for line in open(os.path.join(dump, "manifest.txt")):
        f = line.split()
        if f[0] == "net":
            nets.append({"layers": int(f[2]), "hidden": f[3], "output": f[4], "shapes": []})
        elif f[0] == "layer":
            nets[int(f[1])]["shapes"].append((int(f[3]), int(f[4])))
        else:
            man[f[0]] = int(f[1])
    dw, n, hidden, k = man["dim"] * man["window"], man["noise"], man["hidden"], man["tokens"]
    acts = {"relu": "Relu", "tanh": "Tanh", "identity": None}
    inits = [numpy_helper.from_array(
        np.fromfile(os.path.join(dump, "token_table.f32"), np.float32).reshape(k, hidden), "T")]
    nodes = [helper.make_node("Gather", ["T", "ids"], ["tb"], axis=0)]
    flops = 0
    cur = "xw" if man["window_rank"] > 0 else "xwn"
    if man["window_rank"] == 0:
        nodes.append(helper.make_node("Concat", ["xw", "xn"], ["xwn"], axis=1))
    for i, net in enumerate(nets):
        first = i == (1 if man["window_rank"] > 0 else 0)
        for l, (out, inp) in enumerate(net["shapes"]):
            w = np.fromfile(os.path.join(dump, f"net{i}.{l}.w.f32"), np.float32).reshape(out, inp)
            b = np.fromfile(os.path.join(dump, f"net{i}.{l}.b.f32"), np.float32)
            flops += 2 * w.size
            g = f"g{i}_{l}"
            dense(nodes, inits, cur, w, b, f"{i}_{l}", g, int8)
            if first and l == 0:
                nodes.append(helper.make_node("Add", [g, "tb"], [g + "t"]))
                g += "t"
            last = i == len(nets) - 1 and l == net["layers"] - 1
            act = acts[net["output"] if l == net["layers"] - 1 else net["hidden"]]
            out_name = "y" if last else f"h{i}_{l}"
            nodes.append(helper.make_node(act, [g], [out_name]) if act else
                         helper.make_node("Identity", [g], [out_name]))
            cur = out_name
        if i == 0 and man["window_rank"] > 0:
            nodes.append(helper.make_node("Concat", [cur, "xn"], ["pn"], axis=1))
            cur = "pn"
    spec = [{"name": "xw", "type": "float32", "cols": dw}, {"name": "xn", "type": "float32", "cols": n},
            {"name": "ids", "type": "int64", "cols": 0, "max": k}]
    out_dim = nets[-1]["shapes"][-1][0]
    graph = helper.make_graph(nodes, "undriven_lowrank_step", [value_info(s) for s in spec],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", out_dim])],
                              inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return spec, man, out_dim, flops


def time_ours(tool, ckpt, flags):
    # Undriven first, then ONNX Runtime: same machine, same minute.
    out = subprocess.run([tool, ckpt, "time"] + [str(b) for b in BATCHES] + flags, check=True,
                         capture_output=True, text=True).stdout
    ours = {}
    for line in out.split("\n"):
        if line.strip():
            b, kernel, us = line.split()
            ours.setdefault(kernel, {})[int(b)] = float(us)
    return ours


def main():
    ckpt, tool, modules = sys.argv[1:4]
    flags = [a for a in sys.argv[4:] if a.startswith("--window_rank=") or a.startswith("--hidden_rank=")]
    weights = "fp32"
    ort_int8 = False
    for a in sys.argv[4:]:
        if a in ("--weights=fp32", "--weights=int16"):
            weights = a.split("=")[1]
        elif a == "--ort_int8":
            ort_int8 = True
        elif a not in flags:
            sys.exit("usage: onnx_compare.py CKPT MLP_IO_BIN ORT_NODE_MODULES [--window_rank=R] "
                     "[--hidden_rank=R] [--weights=int16] [--ort_int8]")
    low_rank = any(int(a.split("=")[1]) > 0 for a in flags)
    config, tensors = read_checkpoint(ckpt)
    rng = np.random.default_rng(1)
    check_batch = 64
    with tempfile.TemporaryDirectory() as d:
        model, identity = os.path.join(d, "policy.onnx"), os.path.join(d, "identity.onnx")
        yo, ort_out = os.path.join(d, "ours.f32"), os.path.join(d, "ort.f32")
        if low_rank:
            subprocess.run([tool, ckpt, "dump", d] + flags, check=True)
            spec, man, out_dim, flops = build_lowrank_onnx(d, model, ort_int8)
            dw, n = man["dim"] * man["window"], man["noise"]
            xw = rng.standard_normal((check_batch, dw)).astype(np.float32)
            xn = rng.standard_normal((check_batch, n)).astype(np.float32)
            ids = rng.integers(0, man["tokens"], check_batch)
            for s, v in zip(spec, (xw, xn, ids.astype(np.int64))):
                s["path"] = os.path.join(d, s["name"] + ".bin")
                v.tofile(s["path"])
            xi, idi = os.path.join(d, "x.f32"), os.path.join(d, "ids.i32")
            np.concatenate([xw, xn], axis=1).tofile(xi)
            ids.astype(np.int32).tofile(idi)
            apply = [tool, ckpt, "apply-step", xi, idi, yo, str(check_batch),
                     f"--weights={weights}"] + flags
            desc = (f"low-rank step ({', '.join(a[2:] for a in flags)}): window {dw} + noise {n}"
                    f" -> ... -> {out_dim}")
        else:
            in_dim, out_dim = build_onnx(config, tensors, model, ort_int8)
            xi = os.path.join(d, "in.f32")
            rng.standard_normal((check_batch, in_dim)).astype(np.float32).tofile(xi)
            spec = [{"name": "x", "type": "float32", "cols": in_dim, "path": xi}]
            apply = [tool, ckpt, "apply", xi, yo, str(check_batch)] + (
                ["int16"] if weights == "int16" else [])
            layers = int(config["policy.layers"]) + 1
            flops = sum(2 * tensors[f"policy.net.{l}.w"].size for l in range(layers))
            desc = f"network {in_dim} -> ... -> {out_dim} ({int(config['policy.layers'])} hidden layers)"
        build_identity(spec, identity)
        script = os.path.join(d, "time.js")
        with open(script, "w") as f:
            f.write(NODE_SCRIPT % json.dumps(BATCHES))
        ours = time_ours(tool, ckpt, flags)
        node = subprocess.run(["node", script, os.path.abspath(modules), model, identity,
                               json.dumps(spec), ort_out], check=True, capture_output=True, text=True)
        ort = json.loads(node.stdout.strip().split("\n")[-1])
        subprocess.run(apply, check=True)
        a = np.fromfile(yo, dtype=np.float32).reshape(check_batch, out_dim)
        b = np.fromfile(ort_out, dtype=np.float32).reshape(check_batch, out_dim)
        err = float(np.abs(a - b).max())
    print(f"{desc} ({flops / 1e3:.0f} k FLOP per frame); Undriven {weights}, ONNX Runtime "
          f"{'int8 (dynamic quantisation)' if ort_int8 else 'fp32'}; "
          f"max |Undriven - ONNX Runtime| over {check_batch} x {out_dim} outputs: {err:.2e}")
    # Both fp32: float rounding only. Either side in fixed point: its error
    # (the outputs are tanh's, in [-1, 1]).
    assert err < (1e-4 if weights == "fp32" and not ort_int8 else 0.1), \
        "ONNX Runtime and Undriven disagree"
    q = "" if weights == "fp32" else "-" + weights
    serving = next((k for k in ("avx512", "avx2") if k in ours), "eigen")
    if weights == "int16":
        serving = "avx2int16"
    if low_rank:  # the low-rank networks and step in the serving columns
        serving = "lowrank" + q
        for t in ("", "-2t"):
            ours["step" + q + t] = ours["step-lowrank" + q + t]
    for t in ("", "-2t"):
        ours["step" + t] = ours["step" + q + t]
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
