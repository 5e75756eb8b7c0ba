#!/usr/bin/env python
"""Train the five shipped models from scratch: STGNN L=1/2/3, DGNN L=3, TGNN L=3.

    .venv/bin/python tools/train_all.py --out models            # 2 models at a time
    .venv/bin/python tools/train_all.py --out models --jobs 1   # one after the other

One `crazyflock train` per model (same seed; the expert dataset is generated once and shared
through an npz cache), `--jobs` at a time, one torch thread each (so at most 2 threads with the
default). Prints each model's wall time and the total.

Recipes: epoch budgets (reproducible: the same recipe and seed give the same weights), set to
the epochs today's shipped models ran under their former wall-clock budgets (first fit / each
DAgger refit, from their metadata.json). STGNN L=3, the model the flights use, is trained with
sum aggregation (`STGNN_L3`): the recipe that completes every trial at N = 20..50
(docs/learning.md, "Looking closer"). With --jobs 2 and the former wall-clock budgets the five
took 31.4 min of wall time from scratch (docs/learning.md), STGNN L=3 ~20 min of it on one core.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STGNN_L3 = ("--aggr", "sum", "--epochs", "26", "--dagger-epochs", "8")
# (kind, L, recipe), most expensive first, so that two jobs finish together
MODELS = (("stgnn", 3, STGNN_L3), ("stgnn", 2, ("--epochs", "6", "--dagger-epochs", "3")),
          ("dgnn", 3, ("--epochs", "8", "--dagger-epochs", "4")),
          ("stgnn", 1, ("--epochs", "12", "--dagger-epochs", "5")),
          ("tgnn", 3, ("--epochs", "23", "--dagger-epochs", "6")))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "models"))
    ap.add_argument("--data", default=str(ROOT / "data" / "expert_n20.npz"))
    ap.add_argument("--only", nargs="*", default=None, help="e.g. stgnn_l3 dgnn_l3")
    ap.add_argument("--jobs", type=int, default=2, help="models trained at the same time")
    ap.add_argument("extra", nargs=argparse.REMAINDER,
                    help="after --: extra arguments for every `crazyflock train`")
    args = ap.parse_args(argv)
    extra = [a for a in args.extra if a != "--"]
    todo = [m for m in MODELS if not args.only or f"{m[0]}_l{m[1]}" in args.only]
    data = Path(args.data)
    if todo and not data.is_file():  # build the shared expert dataset once, before the jobs
        subprocess.run([sys.executable, "-c",
                        "from crazyflock.learn.dagger import DaggerConfig, expert_dataset;"
                        "from crazyflock.world import training_scenario;"
                        "c = DaggerConfig();"
                        f"expert_dataset(training_scenario(20), c.expert_episodes, c.seed, "
                        f"cache={str(data)!r}, kick=c.kick)"], check=True, cwd=ROOT)

    def train(job):
        kind, L, recipe = job
        name = f"{kind}_l{L}"
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "crazyflock.cli", "train", "--model", kind, "--L", str(L),
               "--out", str(Path(args.out) / name), "--data", str(data), "--quiet", *recipe,
               *extra]
        print("$", " ".join(cmd[1:]), flush=True)
        log = Path(args.out) / f"{name}.stdout"
        Path(args.out).mkdir(parents=True, exist_ok=True)
        with open(log, "w") as f:
            r = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
        log.unlink(missing_ok=True) if r.returncode == 0 else None
        print(f"{name}: {'ok' if r.returncode == 0 else f'FAILED (see {log})'} "
              f"{time.perf_counter() - t0:.0f}s", flush=True)
        return r.returncode

    total = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        codes = list(pool.map(train, todo))
    print(f"all models: {(time.perf_counter() - total) / 60:.1f} min wall", flush=True)
    return 1 if any(codes) else 0


if __name__ == "__main__":
    sys.exit(main())
