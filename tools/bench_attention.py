"""Attention core of the exported policy vs ONNX Runtime's fused MultiHeadAttention contrib op.

    .venv/bin/python tools/bench_attention.py [--drones 6 20 50] [--calls 3000]

The deploy form of the transformer layers (`EncoderLayer._deploy`) computes attention for
D drones x T = L tokens as elementwise products summed over each head's dims; a fused attention
kernel (`com.microsoft.MultiHeadAttention`, ORT's CPU contrib op) is the obvious candidate for
fewer, faster nodes. This times the two on the same q, k, v (after the projections, which both
share) in one run, 1 thread, for all queries (first layer, Tq = T) and the last query only (last
layer, Tq = 1), checks that they agree, and prints median microseconds per call.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import onnxruntime as ort
from onnx import TensorProto as TP
from onnx import helper as H

E, HEADS, T = 128, 4, 3


def session(nodes, inputs, inits=()):
    graph = H.make_graph(nodes, "attention", inputs,
                         [H.make_tensor_value_info("y", TP.FLOAT, None)], list(inits))
    model = H.make_model(graph, opset_imports=[H.make_opsetid("", 18),
                                               H.make_opsetid("com.microsoft", 1)])
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])


def deploy_form(tq):
    """The ops `EncoderLayer._deploy` exports: q (D,Tq,E) x k (D,T,E) -> per-head sums."""
    dk = E // HEADS
    ints = lambda name, v: H.make_tensor(name, TP.INT64, [len(v)], v)   # noqa: E731
    inits = [ints("s5", [0, tq, T, HEADS, dk]), ints("ax4", [4]), ints("ax2", [2]),
             ints("ax5", [-1]), ints("s3", [0, tq, E]), ints("s4v", [0, 1, T, HEADS, dk]),
             ints("ax1", [1]), H.make_tensor("scale", TP.FLOAT, [], [dk ** -0.5])]
    nodes = [H.make_node("Unsqueeze", ["q", "ax2"], ["q4"]),            # (D,Tq,1,E)
             H.make_node("Unsqueeze", ["k", "ax1"], ["k4"]),            # (D,1,T,E)
             H.make_node("Mul", ["q4", "k4"], ["qk"]),
             H.make_node("Reshape", ["qk", "s5"], ["qk5"]),
             H.make_node("ReduceSum", ["qk5", "ax4"], ["s"], keepdims=0),   # (D,Tq,T,h)
             H.make_node("Mul", ["s", "scale"], ["ss"]),
             H.make_node("Softmax", ["ss"], ["a"], axis=2),
             H.make_node("Unsqueeze", ["a", "ax5"], ["a5"]),            # (D,Tq,T,h,1)
             H.make_node("Reshape", ["v", "s4v"], ["v5"]),              # (D,1,T,h,dk)
             H.make_node("Mul", ["a5", "v5"], ["av"]),
             H.make_node("ReduceSum", ["av", "ax2"], ["y4"], keepdims=0),   # (D,Tq,h,dk)
             H.make_node("Reshape", ["y4", "s3"], ["y"])]
    return nodes, inits


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, nargs="+", default=[6, 20, 50])
    ap.add_argument("--calls", type=int, default=3000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"onnxruntime {ort.__version__}, 1 thread, E = {E}, {HEADS} heads, T = {T} tokens; "
          f"median us per call over {args.calls} calls")
    print(f"{'D':>4} {'Tq':>3} {'deploy form':>12} {'MultiHeadAttention':>19} {'ratio':>6} "
          f"{'max |diff|':>10}")
    for d in args.drones:
        for tq in (T, 1):
            vi = lambda n, s: H.make_tensor_value_info(n, TP.FLOAT, s)   # noqa: E731
            ins = [vi("q", [d, tq, E]), vi("k", [d, T, E]), vi("v", [d, T, E])]
            feed = {n: rng.standard_normal(s, dtype=np.float32)
                    for n, s in (("q", (d, tq, E)), ("k", (d, T, E)), ("v", (d, T, E)))}
            nodes, inits = deploy_form(tq)
            ours = session(nodes, ins, inits)
            mha = session([H.make_node("MultiHeadAttention", ["q", "k", "v"], ["y"],
                                       domain="com.microsoft", num_heads=HEADS)], ins)
            diff = np.abs(ours.run(None, feed)[0] - mha.run(None, feed)[0]).max()
            times = {id(s): [] for s in (ours, mha)}
            for _ in range(200):
                ours.run(None, feed), mha.run(None, feed)
            for _ in range(args.calls):                  # interleaved: load hits both alike
                for s in (ours, mha):
                    t0 = time.perf_counter()
                    s.run(None, feed)
                    times[id(s)].append(time.perf_counter() - t0)
            a, b = (1e6 * np.median(times[id(s)]) for s in (ours, mha))
            print(f"{d:>4} {tq:>3} {a:>12.1f} {b:>19.1f} {b / a:>5.2f}x {diff:>10.1e}")


if __name__ == "__main__":
    main()
