"""Closed-loop throughput: the expert world, and learned policies against the issue-11 baseline.

    .venv/bin/python tools/bench_sim.py [--quick]                      # expert + policies
    .venv/bin/python tools/bench_sim.py --policy [--threads 1 2]       # learned policies only

Expert: the fused numba kernel vs a plain per-episode numpy loop, side by side in this one run.
The plain loop steps one episode at a time with numpy over robots (as gym-flock steps an env:
expert, integrate, collision test, per tick); it is timed on a few episodes and reported per
robot-step. Start-up (numba compile / cache load) is excluded. Target: >= 1e7 robot-steps/s at
N = 20 (B = 256) on 2 cores, >= 100x the plain loop.

Learned policies: `crazyflock.evaluate.run_trials` of a model folder (`--model`, default
models/stgnn_l3) and of its .onnx export at N = 20 / 50 / 100 (--trials episodes as one batch,
--steps ticks, seed 0), robot-steps/s as `crazyflock sim` reports it (robots x ticks of running
episodes per second of stepping) and per CPU second of the cell's process (on a shared machine
the steadier figure; it does not count a second thread's gain); the best of --repeat runs. Each
cell runs in its own process, this checkout's with ONNX Runtime on each of --threads threads
($CRAZYFLOCK_ORT_THREADS). Every cell also runs on the baseline -- the code of git revision
--before (default BASELINE, the commit issue 11 was filed against: "today"), extracted with
`git archive` and imported instead of this checkout, at its defaults (1 thread), flying the same
model or --baseline-model's -- interleaved cell by cell so that both see the same machine load,
and the ratio is printed. First it prints the GEMM bound of the .onnx graph
(tools/profile_policy.py --flops): the robot-steps per CPU second one core could reach if the
policy were only its GEMMs.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np


def plain_loop(scenario, p0, v0, steps):
    """One episode at a time; numpy over the robots inside each tick."""
    from crazyflock.control.expert import expert_action
    from crazyflock.world.dynamics import integrate
    from crazyflock.world.termination import collided

    pr, vr = scenario.leader_trajectory(steps)
    obs = scenario.obstacles
    for b in range(p0.shape[0]):
        p, v = p0[b].copy(), v0[b].copy()
        for t in range(steps):
            u = expert_action(p, v, pr[t], vr[t], obs, scenario.rc, umax=scenario.umax)
            p, v = integrate(p, v, u, scenario.dt, scenario.umax, scenario.vmax)
            if collided(p, obs, scenario.min_dist):
                break


ROOT = Path(__file__).resolve().parents[1]
SIZES = (20, 50, 100)
BASELINE = "92cb609"     # the code issue 11 was filed against ("today": ~3.5e4 robot-steps/s)


def policy_cell(spec: str, n: int, trials: int, steps: int) -> dict:
    """One learned-policy cell on whatever `crazyflock` this process imports."""
    from crazyflock.evaluate import make_controller, run_trials
    from crazyflock.world import training_scenario

    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass
    kw = {}
    if not spec.endswith(".onnx") and "backend" in inspect.signature(make_controller).parameters:
        kw["backend"] = "auto"                     # the default; older code has no backends
    ctrl = make_controller(spec, **kw)
    scenario = training_scenario(n, steps)
    run_trials(training_scenario(n, 3), ctrl, trials, 1, progress=False)   # warm-up, untimed
    cpu = time.process_time()
    res = run_trials(scenario, ctrl, trials, 0, progress=False)
    cpu = time.process_time() - cpu
    s = res.summary()
    return dict(rate=s["robot_steps_per_s"], cpu_rate=res.robot_steps / cpu,
                completion=s["completion_rate"],
                backend=res.extra.get("backend", "ort" if spec.endswith(".onnx") else "torch"))


def best_of(runs: list[dict]) -> dict:
    """The fastest of repeated runs (a shared machine only ever slows a run down)."""
    return dict(runs[0], rate=max(r["rate"] for r in runs),
                cpu_rate=max(r["cpu_rate"] for r in runs))


def run_cell(spec, n, trials, steps, code: Path | None, threads: int = 1) -> dict:
    """policy_cell in a fresh process, importing crazyflock from `code` (None: this checkout)
    with `threads` ONNX Runtime threads (the baseline always at its default, 1)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               CRAZYFLOCK_ORT_THREADS=str(threads))
    if code is not None:
        env["PYTHONPATH"] = str(code)
    cmd = [sys.executable, __file__, "--cell", spec, str(n), str(trials), str(steps)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=code or ROOT)
    if r.returncode != 0:
        raise SystemExit(f"bench_sim: cell {spec} N={n} failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def checkout(rev: str, where: Path) -> Path:
    """The crazyflock package of git revision `rev`, extracted under `where`."""
    blob = subprocess.run(["git", "archive", rev, "crazyflock"], cwd=ROOT, capture_output=True,
                          check=True).stdout
    path = where / "archive.tar"
    path.write_bytes(blob)
    with tarfile.open(path) as tar:
        tar.extractall(where, filter="data")
    return where


def gemm_bound(onnx_path: Path, n: int, trials: int) -> str:
    """tools/profile_policy.py's GEMM count and rate at this batch's rows, as one line."""
    sys.path.insert(0, str(ROOT / "tools"))
    from profile_policy import gemm_macs, gemm_rate

    macs = sum(gemm_macs(onnx_path, n * trials).values())
    rate = gemm_rate(rows=3 * n * trials)
    return (f"GEMM bound ({onnx_path.name}): {macs / 1e3:.0f} k multiply-adds per robot step, "
            f"{rate:.1f} GFLOP/s per CPU second (one [{3 * n * trials} x 128] x [128 x 128] Gemm, "
            f"1 thread) -> at most {rate * 1e9 / (2 * macs):.3g} robot-steps per CPU second")


def bench_policies(args) -> None:
    folder = Path(args.model).resolve()         # cells run in the checkout they import
    specs = [str(folder), str(folder.with_suffix(".onnx"))][1 if args.onnx_only else 0:]
    base = Path(args.baseline_model).resolve() if args.baseline_model else folder
    base_specs = dict(zip([str(folder), str(folder.with_suffix(".onnx"))],
                          [str(base), str(base.with_suffix(".onnx"))]))
    before_rev = None if args.before.lower() == "none" else args.before
    print(f"learned policies: {args.trials} trials x {args.steps} ticks per cell, seed 0, best of "
          f"{args.repeat} runs per cell, load average {os.getloadavg()[0]:.2f} at start")
    print("robot-steps/s: per second of stepping (wall, as crazyflock sim) and per CPU second "
          "of the process (robust to other processes' load)")
    if folder.with_suffix(".onnx").is_file():
        print(gemm_bound(folder.with_suffix(".onnx"), args.sizes[0], args.trials))
    with tempfile.TemporaryDirectory() as tmp:
        before = checkout(before_rev, Path(tmp)) if before_rev else None
        width = max(18, *(len(Path(spec).name) + 2 for spec in specs))
        head = f"{'policy':<{width}}{'N':>4}{'thr':>4}{'wall':>10}{'cpu':>10}{'C':>6}  {'backend':<8}"
        if before:
            print(f"baseline: git {before_rev} (1 thread) flying {base.name}, side by side; "
                  "ratio = this / baseline")
            head += f"{'baseline':>10}{'cpu':>10}{'C':>6}  {'backend':<8}{'wall':>7}{'cpu':>7}"
        print(head)
        for n in args.sizes:
            for spec in specs:
                olds, news = [], {t: [] for t in args.threads}
                for _ in range(args.repeat):              # alternate: all see the same load
                    if before:
                        olds.append(run_cell(base_specs[spec], n, args.trials, args.steps, before))
                    for t in args.threads:
                        news[t].append(run_cell(spec, n, args.trials, args.steps, None, t))
                old = best_of(olds) if before else None
                for t in args.threads:
                    print(cell_line(spec, n, t, best_of(news[t]), old, width), flush=True)
    print(f"load average at end {os.getloadavg()[0]:.2f}")


def cell_line(spec: str, n: int, threads: int, new: dict, old: dict | None, width: int) -> str:
    line = (f"{Path(spec).name:<{width}}{n:>4}{threads:>4}{new['rate']:>10.3g}{new['cpu_rate']:>10.3g}"
            f"{new['completion']:>6.2f}  {new['backend']:<8}")
    if old is not None:
        line += (f"{old['rate']:>10.3g}{old['cpu_rate']:>10.3g}{old['completion']:>6.2f}  "
                 f"{old['backend']:<8}{new['rate'] / old['rate']:>6.2f}x"
                 f"{new['cpu_rate'] / old['cpu_rate']:>6.2f}x")
    return line


def bench_expert(args) -> None:
    import numba

    from crazyflock.control.expert import expert_rollout, warm_up
    from crazyflock.world import sample_initial, training_scenario

    warm_up()
    print(f"numba threads: {numba.get_num_threads()}  (cpu count {os.cpu_count()})")
    print(f"{'case':<16}{'fused numba':>16}{'plain numpy loop':>20}{'ratio':>9}")
    for n, batch in ((20, 256), (50, 64)):
        s = training_scenario(n)
        steps = s.steps // (4 if args.quick else 1)
        p0, v0 = sample_initial(s, batch, np.random.default_rng(0))
        t0 = time.perf_counter()
        out = expert_rollout(s, p0, v0, steps=steps)
        fused_s = time.perf_counter() - t0
        ticks = np.where(out["failed_at"] < 0, steps, out["failed_at"]).sum()
        fused = ticks * n / fused_s
        few, psteps = (2, steps // 4) if args.quick else (4, steps)
        t0 = time.perf_counter()
        plain_loop(s, p0[:few], v0[:few], psteps)
        plain = few * psteps * n / (time.perf_counter() - t0)
        print(f"N={n:<3} B={batch:<8}{fused:>16.3g}{plain:>20.3g}{fused / plain:>8.0f}x"
              f"   robot-steps/s ({steps} ticks; plain: {few} episodes x {psteps} ticks)")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--cell":     # one cell, in a child process
        spec, n, trials, steps = sys.argv[2], *map(int, sys.argv[3:6])
        print(json.dumps(policy_cell(spec, n, trials, steps)))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (noisier)")
    ap.add_argument("--policy", action="store_true", help="learned policies only")
    ap.add_argument("--model", default=str(ROOT / "models" / "stgnn_l3"),
                    help="model folder (its .onnx export next to it is benched too)")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--steps", type=int, default=None, help="ticks per episode (default 600; "
                    "--quick 200)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per cell, the best kept")
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="swarm sizes N")
    ap.add_argument("--onnx-only", action="store_true", help="only the .onnx export")
    ap.add_argument("--before", default=BASELINE, metavar="REV",
                    help=f"run every policy cell on the code of this git revision too (default "
                         f"{BASELINE}, issue 11's baseline; 'none': skip)")
    ap.add_argument("--baseline-model", default=None, metavar="FOLDER",
                    help="the model the baseline cells fly (default: --model, so that the ratio "
                         "is the code's alone; models/stgnn_l3: today's learned policy on today's "
                         "code, against a different --model on this code)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1],
                    help="ONNX Runtime threads of this checkout's cells, one row each (default 1)")
    args = ap.parse_args()
    args.steps = args.steps or (200 if args.quick else 600)
    if not args.policy:
        bench_expert(args)
    bench_policies(args)


if __name__ == "__main__":
    main()
