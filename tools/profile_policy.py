"""Where an exported policy's inference time goes: ONNX Runtime's node profile, summed per op type.

    .venv/bin/python tools/profile_policy.py [--model models/stgnn_l3.onnx] [--drones 50]
                                             [--neighbours 8] [--runs 500]

Runs the graph with the session options the ground station uses (1 thread, all graph
optimisations) on random inputs of the given size, then once more with ORT's profiler on, and
prints each op type's share of the node time (profiling itself adds a few us per node, so the
shares matter, not the absolute sum; `tools/bench_policy.py` is the timing).

`--flops` instead counts the graph's GEMM multiply-adds per drone per tick, by block of the
model (from the weights each Gemm / MatMul reads, shapes by ONNX shape inference at the given D),
and times one [D*L x 128] x [128 x 128] Gemm in ONNX Runtime (one thread, CPU time) to turn them
into a bound: the robot-steps per CPU second this core could reach if the policy were nothing
but its GEMMs at that rate (`tools/bench_sim.py --policy` prints it next to the closed loop).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[1]


def session(path, profile_dir=None):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if profile_dir is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = str(Path(profile_dir) / "policy")
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def _origin(name, producers, inits):
    """The initializer a Gemm's weight comes from (the export slices qkv into q, k, v)."""
    while name not in inits and name in producers and producers[name].op_type in (
            "Slice", "Transpose", "Cast", "Identity"):
        name = producers[name].input[0]
    return name


def _block(weight: str) -> str:
    """`model.fuse_t.layers.0.qkv.weight` -> `fuse_t.layers.0.qkv`; convs and MLPs by module."""
    name = weight.removeprefix("model.").removesuffix(".weight")
    return name if ".layers." in name else name.split(".")[0]


def gemm_macs(path, drones: int = 100, neighbours: int = 8) -> dict[str, float]:
    """GEMM multiply-adds per drone per tick of an exported DroneStep, by block."""
    import onnx
    from onnx import shape_inference

    model = onnx.load(str(path))
    for inp in model.graph.input:
        dims = inp.type.tensor_type.shape.dim
        dims[0].dim_value = drones
        if inp.name in ("inbox", "inbox_mask"):
            dims[1].dim_value = neighbours
    del model.graph.value_info[:]
    model = shape_inference.infer_shapes(model, data_prop=True)
    inits = {i.name: list(i.dims) for i in model.graph.initializer}
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in (*model.graph.value_info, *model.graph.input)} | inits
    producers = {o: n for n in model.graph.node for o in n.output}
    macs = collections.Counter()
    for node in model.graph.node:
        if node.op_type not in ("Gemm", "MatMul"):
            continue
        a, w = shapes[node.input[0]], shapes[node.input[1]]
        trans_b = any(at.name == "transB" and at.i for at in node.attribute)
        out = w[0] if trans_b else w[-1]
        macs[_block(_origin(node.input[1], producers, inits))] += np.prod(a) * out / drones
    return dict(macs)


def gemm_rate(rows: int = 300, width: int = 128, runs: int = 200) -> float:
    """GFLOP/s of one [rows x width] x [width x width] Gemm in ONNX Runtime, one thread, per CPU
    second (the best of 5 blocks: other processes only slow a block down)."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    w = numpy_helper.from_array(rng.random((width, width), np.float32), "W")
    b = numpy_helper.from_array(rng.random(width, np.float32), "B")
    graph = helper.make_graph(
        [helper.make_node("Gemm", ["X", "W", "B"], ["Y"], transB=1)], "gemm",
        [helper.make_tensor_value_info("X", TensorProto.FLOAT, [rows, width])],
        [helper.make_tensor_value_info("Y", TensorProto.FLOAT, [rows, width])], [w, b])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    x = {"X": rng.random((rows, width), np.float32)}
    for _ in range(20):
        sess.run(None, x)
    best = np.inf
    for _ in range(5):
        c0 = time.process_time()
        for _ in range(runs):
            sess.run(None, x)
        best = min(best, time.process_time() - c0)
    return 2.0 * rows * width * width * runs / best / 1e9


def print_flops(path, drones: int) -> None:
    macs = gemm_macs(path, drones)
    total = sum(macs.values())
    print(f"{path}: GEMM multiply-adds per drone per tick (D = {drones})")
    for block, n in macs.items():
        print(f"  {block:<24} {n:>9.0f}  {100 * n / total:5.1f}%")
    print(f"  {'all GEMMs':<24} {total:>9.0f}")
    qkv = macs.get("fuse_t.layers.0.qkv", 0.0)
    if qkv:
        print(f"  of which recomputed from earlier ticks: the temporal transformer's first-layer "
              f"q/k/v of the 2 past tokens, {2 / 3 * qkv:.0f} ({200 / 3 * qkv / total:.1f}%)")
    rate = gemm_rate(rows=3 * drones)
    print(f"one [{3 * drones} x 128] x [128 x 128] Gemm: {rate:.1f} GFLOP/s per CPU second "
          f"(1 thread) -> at most {rate * 1e9 / (2 * total):.3g} robot-steps per CPU second "
          f"if the policy were only its GEMMs")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "stgnn_l3.onnx"))
    ap.add_argument("--drones", type=int, default=50)
    ap.add_argument("--neighbours", type=int, default=8)
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--flops", action="store_true",
                    help="GEMM multiply-adds per drone per tick by block, and the GEMM bound")
    args = ap.parse_args(argv)
    if not Path(args.model).is_file():
        sys.exit(f"{args.model}: missing")
    if args.flops:
        print_flops(args.model, args.drones)
        return
    d, k = args.drones, args.neighbours
    plain = session(args.model)
    dims = {i.name: i.shape for i in plain.get_inputs()}
    rng = np.random.default_rng(0)
    feed = {"obs": rng.standard_normal((d, 18)), "memory": rng.standard_normal((d, dims["memory"][1])),
            "inbox": rng.standard_normal((d, k, dims["inbox"][2])),
            "inbox_mask": (rng.random((d, k)) < 0.7).astype(float)}
    feed = {n: v.astype(np.float32) for n, v in feed.items()}
    feed["memory"][:, :2] = 1.0                       # the temporal slots' "valid" flags
    for _ in range(100):
        plain.run(None, feed)
    t = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        plain.run(None, feed)
        t.append(time.perf_counter() - t0)
    print(f"{args.model}: D = {d}, {k} inbox slots, {args.runs} runs, 1 thread: median "
          f"{1e3 * np.median(t):.3f} ms, p99 {1e3 * np.percentile(t, 99):.3f} ms (no profiler)")
    with tempfile.TemporaryDirectory() as tmp:
        prof = session(args.model, tmp)
        for _ in range(args.runs):
            prof.run(None, feed)
        events = json.loads(Path(prof.end_profiling()).read_text())
    total, nodes = collections.defaultdict(float), collections.defaultdict(set)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            total[e["args"]["op_name"]] += e["dur"]
            nodes[e["args"]["op_name"]].add(e["name"])
    node_time = sum(total.values())
    print(f"{'op type':<22} {'nodes':>5} {'us / run':>9} {'share':>6}")
    for op, us in sorted(total.items(), key=lambda kv: -kv[1]):
        print(f"{op:<22} {len(nodes[op]):>5} {us / args.runs:>9.1f} {100 * us / node_time:>5.1f}%")
    print(f"{'all nodes':<22} {sum(len(v) for v in nodes.values()):>5} "
          f"{node_time / args.runs:>9.1f} (with the profiler on)")


if __name__ == "__main__":
    main()
