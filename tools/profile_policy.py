"""Where an exported policy's inference time goes: ONNX Runtime's node profile, summed per op type.

    .venv/bin/python tools/profile_policy.py [--model models/stgnn_l3.onnx] [--drones 50]
                                             [--neighbours 8] [--runs 500]

Runs the graph with the session options the ground station uses (1 thread, all graph
optimisations) on random inputs of the given size, then once more with ORT's profiler on, and
prints each op type's share of the node time (profiling itself adds a few us per node, so the
shares matter, not the absolute sum; `tools/bench_policy.py` is the timing).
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "stgnn_l3.onnx"))
    ap.add_argument("--drones", type=int, default=50)
    ap.add_argument("--neighbours", type=int, default=8)
    ap.add_argument("--runs", type=int, default=500)
    args = ap.parse_args(argv)
    if not Path(args.model).is_file():
        sys.exit(f"{args.model}: missing")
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
