"""Per-tick compute of the on-board policy path: comm emulation + observations + inference.

    .venv/bin/python tools/bench_policy.py [--model models/stgnn_l3.onnx] [--n 6 20 50]
                                           [--ticks 1000] [--threads 1]

For each swarm size N, replays a recorded expert flight of the training scenario through four
variants of the same `PolicyRunner.step` (same radio, same observe), round robin in blocks of
`--block` ticks (load from other processes hits all alike). The first `--settle` ticks of each
block run but are not counted: right after another variant ran, caches and ORT's arena are cold,
which the ground station -- one variant, every tick -- never sees (docs/policy.md compares
block sizes).

  ort-batched   all N drones in ONE InferenceSession.run (what the ground station runs)
  ort-per-drone one InferenceSession.run per drone (D = 1)
  ort-trainform all drones in one call of a graph traced from the training form of the
                transformer layers (what `crazyflock export` wrote before the deploy form)
  torch-eager   the same DroneStep in torch eager (inference_mode), all drones batched, in its
                training form (the faster form in torch)

and prints median and p99 per tick in ms, the ratios to ort-batched, the split of ort-batched
into comm / observe / inference, and the targets (N = 6 p99 <= 1 ms, N = 50 p99 <= 5 ms,
ort-batched >= 3x faster than torch eager). Needs torch (the train extra) for the torch column;
the default model is the shipped STGNN L3 (a random-init STGNN L3 of the same size otherwise).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crazyflock.learn.export import record_expert  # noqa: E402
from crazyflock.observe import observe  # noqa: E402
from crazyflock.policy import PerDrone, PolicyRunner  # noqa: E402

VARIANTS = ("ort-batched", "ort-per-drone", "ort-trainform", "torch-eager")


def torch_eager(step):
    import torch

    def infer(obs, memory, inbox, mask):
        with torch.inference_mode():
            out = step(torch.from_numpy(obs), torch.from_numpy(memory), torch.from_numpy(inbox),
                       torch.from_numpy(mask))
        return [o.numpy() for o in out]
    return infer


def models(args):
    """(onnx path, training-form onnx path, torch DroneStep, description)."""
    import torch

    from crazyflock.learn import checkpoint
    from crazyflock.learn.export import export_model
    from crazyflock.learn.models import build

    torch.set_num_threads(args.threads)
    onnx_path = Path(args.model)
    folder = onnx_path.with_suffix("")
    tmp = Path(tempfile.mkdtemp(prefix="bench_policy_"))
    if onnx_path.is_file() and (folder / "weights.pt").is_file():
        model, meta = checkpoint.load(folder)
        what = f"{onnx_path} (torch: {folder})"
    else:
        torch.manual_seed(0)
        model, meta = build("stgnn", 3).eval(), {"dt": 0.01, "rc": 1.0}
        onnx_path = tmp / "stgnn_l3_random.onnx"
        export_model(model, meta, onnx_path, verify=False)
        what = f"random-init STGNN L3 ({args.model} not found; same architecture and size)"
    trainform = tmp / "trainform.onnx"
    export_model(model, meta, trainform, verify=False, deploy=False)
    return onnx_path, trainform, model.drone_step().eval(), what


def bench_n(n, onnx_path, trainform, step, args):
    scenario, ps, vs, prs, vrs = record_expert(n, args.ticks, seed=args.seed)
    runners = {}
    for name in VARIANTS:
        r = PolicyRunner.load(trainform if name == "ort-trainform" else onnx_path,
                              dt=scenario.dt, rc=scenario.rc, n_drones=n, threads=args.threads)
        if name == "ort-per-drone":
            r.backend = PerDrone(r.backend)
        elif name == "torch-eager":
            r.backend = torch_eager(step)
        runners[name] = r
    times = {name: [] for name in VARIANTS}
    us = {name: [] for name in VARIANTS}
    obs = scenario.obstacles
    for start in range(0, args.ticks, args.block):
        for name, r in runners.items():
            for t in range(start, min(start + args.block, args.ticks)):
                t0 = time.perf_counter()
                u = r.step(ps[t], vs[t], prs[t], vrs[t], obs)
                if t >= args.warmup and t - start >= args.settle:
                    times[name].append(time.perf_counter() - t0)
                us[name].append(u)
    # the split of the batched path (same work, timed stage by stage)
    r = PolicyRunner.load(onnx_path, dt=scenario.dt, rc=scenario.rc, n_drones=n,
                          threads=args.threads)
    stages = {"comm": [], "observe": [], "inference": []}
    r.step(ps[0], vs[0], prs[0], vrs[0], obs)
    for t in range(1, args.ticks):
        t0 = time.perf_counter()
        inbox, mask = r.radio.receive(ps[t])
        t1 = time.perf_counter()
        x = observe(ps[t], vs[t], prs[t], vrs[t], obs, r.rc).astype(np.float32)
        t2 = time.perf_counter()
        _, msg, r.memory = r.backend(x, r.memory, inbox, mask)
        t3 = time.perf_counter()
        r.radio.send(msg)
        stages["comm"].append(t1 - t0)
        stages["observe"].append(t2 - t1)
        stages["inference"].append(t3 - t2)
    w = args.warmup
    stats = {k: (np.median(v) * 1e3, np.percentile(v, 99) * 1e3) for k, v in times.items()}
    split = {k: np.median(v[w:]) * 1e3 for k, v in stages.items()}
    ref = np.array(us["ort-batched"])
    agree = {k: float(np.abs(np.array(v) - ref).max()) for k, v in us.items()}
    return stats, split, agree, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "stgnn_l3.onnx"))
    ap.add_argument("--n", type=int, nargs="+", default=[6, 20, 50])
    ap.add_argument("--ticks", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--block", type=int, default=250,
                    help="ticks each variant runs before the next takes over (round robin)")
    ap.add_argument("--settle", type=int, default=3,
                    help="ticks at the start of each block that run but are not timed")
    ap.add_argument("--threads", type=int, default=1, help="ORT and torch intra-op threads")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.ticks <= args.warmup + 10:
        ap.error("--ticks must exceed --warmup by more than 10")
    if not 0 <= args.settle < args.block // 2:
        ap.error("--settle must be >= 0 and below half of --block")
    import onnxruntime
    import torch

    onnx_path, trainform, step, what = models(args)
    print(f"model: {what}")
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} / {load[1]:.2f} / "
          f"{load[2]:.2f} at start (p99 counts ticks preempted by other processes)")
    print(f"onnxruntime {onnxruntime.__version__}, torch {torch.__version__}, "
          f"{args.threads} thread(s) each, {args.ticks} ticks per N ({args.warmup} warm-up "
          f"dropped), round robin in blocks of {args.block} ticks ({args.settle} settling ticks "
          f"per block not timed), recorded expert flight of the training scenario, loss 0")
    results = {}
    for n in args.n:
        results[n] = bench_n(n, onnx_path, trainform, step, args)
    r = results[args.n[0]][3]
    print(f"message: {r.message_dim} floats = {r.message_bytes['fp32']} B fp32 / "
          f"{r.message_bytes['fp16']} B fp16; fits a 60-byte P2P packet: "
          f"fp32 {r.fits_p2p['fp32']}, fp16 {r.fits_p2p['fp16']}")
    print()
    print("per-tick compute (comm + observe + inference), ms")
    head = f"{'N':>4} " + "".join(f"{v + ' med':>20}{'p99':>8}" for v in VARIANTS)
    print(head + f"{'per-drone/batched':>19}{'trainform/batched':>19}{'torch/batched':>15}")
    for n, (stats, _split, _agree, _) in results.items():
        row = f"{n:>4} " + "".join(f"{stats[v][0]:>20.3f}{stats[v][1]:>8.3f}" for v in VARIANTS)
        b = stats["ort-batched"][0]
        print(row + f"{stats['ort-per-drone'][0] / b:>18.1f}x{stats['ort-trainform'][0] / b:>18.2f}x"
              f"{stats['torch-eager'][0] / b:>14.1f}x")
    print()
    print("ort-batched split (median ms): comm / observe / inference; max |u - u_ort-batched|")
    for n, (_stats, split, agree, _) in results.items():
        print(f"{n:>4}  {split['comm']:.3f} / {split['observe']:.3f} / {split['inference']:.3f}"
              f"    per-drone {agree['ort-per-drone']:.1e}, trainform {agree['ort-trainform']:.1e}, "
              f"torch {agree['torch-eager']:.1e}")
    print()
    checks = []
    if 6 in results:
        checks.append(("N=6 ort-batched p99 <= 1 ms", results[6][0]["ort-batched"][1] <= 1.0))
    if 50 in results:
        checks.append(("N=50 ort-batched p99 <= 5 ms", results[50][0]["ort-batched"][1] <= 5.0))
    for n, (stats, *_rest) in results.items():
        ratio = stats["torch-eager"][0] / stats["ort-batched"][0]
        checks.append((f"N={n} ort-batched >= 3x faster than torch eager (median): {ratio:.1f}x",
                       ratio >= 3.0))
    for text, ok in checks:
        print(f"{'PASS' if ok else 'MISS'}  {text}")
    load = os.getloadavg()
    print(f"load average at end {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
