#!/usr/bin/env python
"""How often the expert's labels are saturated, and how the expert flies, for expert gain sets.

    .venv/bin/python tools/label_saturation.py                      # stiff vs soft, both tables
    .venv/bin/python tools/label_saturation.py --gains stiff ca=1,cb=1,cg=2,c1=3
    .venv/bin/python tools/label_saturation.py --search             # the grid search, ranked

A label is saturated when a component of the expert's raw action is beyond the world's +-umax
clip: it says "full thrust" and nothing about how much, so imitation of it measures little.
Two tables per gain set:

* saturation (% of components, live robots and ticks, every `--every`-th tick) on the expert's
  OWN states (the expert with those gains flies) and on the states a shipped policy visits
  (`--policy`, flown once, relabelled by each gain set: the states a learner drifts into);
* the expert's closed loop at N = `--sizes` (`--trials` seeded trials, the fused numba rollout,
  the same code as `crazyflock sim --controller expert`): C, tau (against the paper's
  0.97 / 1.17 / 1.29 / 1.39 at N = 20..50, within `--tau-tol`), Dmin, V.

--search runs a grid of gain sets through the cheap filters first (C = 1 and tau within the
tolerance at N = 20..50, 8 trials), then ranks the survivors by the mean saturation on the
policy's states and checks the best `--top` at every size with `--trials` trials.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crazyflock.control.expert import (  # noqa: E402
    GAIN_SETS, ExpertController, ExpertGains, expert_action, gain_set_name, saturation)
from crazyflock.evaluate import make_controller, run_trials  # noqa: E402
from crazyflock.rollout import rollout  # noqa: E402
from crazyflock.world.scenario import training_scenario  # noqa: E402

PAPER_TAU = {20: 0.97, 30: 1.17, 40: 1.29, 50: 1.39}
GRID = dict(ca=(0.25, 0.5, 1.0, 2.0), cb=(1.0, 2.0), cg=(0.5, 1.0, 2.0, 4.0, 8.0),
            c1=(1.0, 3.0, 6.0))


def parse_gains(spec: str) -> ExpertGains:
    """A gain-set name (crazyflock.control.expert.GAIN_SETS) or 'ca=1,cb=1,cg=2,c1=3'."""
    if spec in GAIN_SETS:
        return GAIN_SETS[spec]
    try:
        fields = dict(kv.split("=") for kv in spec.split(","))
        return ExpertGains(**{k.strip(): float(v) for k, v in fields.items()})
    except (ValueError, TypeError):
        sys.exit(f"label_saturation: --gains {spec!r}: expected one of {', '.join(GAIN_SETS)} "
                 "or ca=..,cb=..,cg=..,c1=..")


def label(gains: ExpertGains) -> str:
    name = gain_set_name(gains)
    text = f"ca={gains.ca:g},cb={gains.cb:g},cg={gains.cg:g},c1={gains.c1:g}"
    return f"{name} ({text})" if name else text


def visited_states(controller, n: int, trials: int, seed: int, every: int, steps=None) -> dict:
    """Fly `controller` (an ExpertGains: the expert with those gains) in the training scenario at
    N = n through the one closed loop (`crazyflock.rollout.rollout`, as `crazyflock sim`); keep
    p, v, leader and the alive mask every `every`-th tick while an episode is running, stacked as
    `(T', B, ...)`. Collided episodes skip the policy, so once one has, the others' GEMMs run on
    fewer rows and round differently from a loop that ran every row: the flight is the same to
    float rounding, which the flock's dynamics amplify (docs/notes/policy-speed.md)."""
    sc = training_scenario(n, steps)
    gains = controller if isinstance(controller, ExpertGains) else None
    keep = {k: [] for k in ("p", "v", "p_r", "v_r", "alive")}

    def on_tick(t, world, p_r, v_r, u, u_e, live):
        if t % every == 0 and (t == 0 or world.alive.any()):
            for k, x in zip(keep, (world.p, world.v, p_r, v_r, world.alive)):
                keep[k].append(np.array(x))

    rollout(sc, trials, seed, None if gains is not None else controller,
            gains=gains if gains is not None else ExpertGains(), on_tick=on_tick)
    out = {k: np.stack(x) for k, x in keep.items()}
    out["scenario"] = sc
    return out


def saturated_share(states: dict, gains: ExpertGains) -> float:
    """Share of the raw expert label components beyond the clip on recorded `states`."""
    sc, p = states["scenario"], states["p"]
    T, B, N, _ = p.shape
    u = expert_action(p.reshape(T * B, N, 2), states["v"].reshape(T * B, N, 2),
                      states["p_r"].reshape(T * B, 2), states["v_r"].reshape(T * B, 2),
                      sc.obstacles, sc.rc, gains, umax=None, backend="numba")
    hit, total = saturation(u.reshape(T, B, N, 2), states["alive"], sc.umax)
    return hit / max(total, 1)


def expert_closed_loop(gains: ExpertGains, n: int, trials: int, seed: int) -> dict:
    """`crazyflock sim --controller expert` with these gains: C, tau, Dmin, V (means)."""
    s = run_trials(training_scenario(n), ExpertController(gains), trials, seed,
                   progress=False).summary()
    mean = lambda k: s[k]["mean"] if s[k] and s[k]["mean"] is not None else float("nan")  # noqa: E731
    return dict(C=s["completion_rate"], tau=mean("tau"), dmin=mean("dmin"), v=mean("v"))


def tau_ok(n: int, tau: float, tol: float) -> bool:
    return n not in PAPER_TAU or abs(tau / PAPER_TAU[n] - 1.0) <= tol


def expert_table(gains, sizes, trials, seed, tol) -> list[str]:
    lines = [f"expert {label(gains)}: {trials} trials, seed {seed}",
             "| N | C | tau | paper tau | tau within tol | Dmin | V | wall s |",
             "|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        t0 = time.perf_counter()
        r = expert_closed_loop(gains, n, trials, seed)
        paper = PAPER_TAU.get(n)
        ok = "-" if paper is None else ("yes" if tau_ok(n, r["tau"], tol) else "NO")
        lines.append(f"| {n} | {r['C']:.2f} | {r['tau']:.3f} | {paper if paper else '-'} | {ok} | "
                     f"{r['dmin']:.3f} | {r['v']:.4f} | {time.perf_counter() - t0:.1f} |")
    return lines


def saturation_table(gain_list, policy, policy_states, own_sizes, trials, seed, every):
    head = ([f"expert own N={n}" for n in own_sizes]
            + [f"{Path(policy).name} N={n}" for n in policy_states])
    lines = ["| gains | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for g in gain_list:
        own = [saturated_share(visited_states(g, n, trials, seed, every), g) for n in own_sizes]
        pol = [saturated_share(st, g) for st in policy_states.values()]
        lines.append(f"| {label(g)} | " + " | ".join(f"{x:.1%}" for x in own + pol) + " |")
    return lines


def _cache_tag(policy, n, trials, seed, every, steps) -> str:
    """What a cached recording depends on: the policy file's bytes, the run's settings and the
    loop that flew it (recordings of the former hand-written loop are not reused: once an
    episode of the batch has collided it rounded differently, see `visited_states`)."""
    digest = hashlib.sha256(Path(policy).read_bytes()).hexdigest()[:16]
    return json.dumps(dict(policy=digest, n=n, trials=trials, seed=seed, every=every,
                           steps=steps, loop="crazyflock.rollout"), sort_keys=True)


def _load_cached(cache, tag):
    if cache is None or not Path(cache).is_file():
        return None
    with np.load(cache, allow_pickle=False) as z:
        if str(z["tag"]) != tag:
            return None
        return {k: z[k] for k in ("p", "v", "p_r", "v_r", "alive")}


def record_policy(policy, sizes, trials, seed, every, steps_100, cache_dir=None):
    """The policy's visited states at each N (N = 100 runs `steps_100` ticks: the issue's 3000),
    cached per N as npz (no pickle) in `cache_dir` when given."""
    out = {}
    for n in sizes:
        steps = steps_100 if n == 100 else None
        cache = None if cache_dir is None else Path(cache_dir) / f"states_n{n}.npz"
        tag = _cache_tag(policy, n, trials, seed, every, steps)
        st = _load_cached(cache, tag)
        if st is not None:
            out[n] = dict(st, scenario=training_scenario(n, steps))
            continue
        t0 = time.perf_counter()
        st = visited_states(make_controller(policy), n, trials, seed, every, steps=steps)
        out[n] = st
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, tag=np.array(tag),
                     **{k: v for k, v in st.items() if k != "scenario"})
        print(f"# recorded {policy} at N={n}: {st['alive'].shape[0] * every} ticks, "
              f"{time.perf_counter() - t0:.0f}s", file=sys.stderr, flush=True)
    return out


def search(args, policy_states):
    """Grid -> filter (C = 1, tau within tol at N = 20..50, 8 trials) -> rank by the mean
    policy-state saturation -> the best `--top` at every size with `--trials` trials."""
    grid = [ExpertGains(**dict(zip(GRID, vals))) for vals in itertools.product(*GRID.values())]
    passed = []
    for g in grid:
        rows = {n: expert_closed_loop(g, n, 8, args.seed) for n in PAPER_TAU}
        ok = all(r["C"] == 1.0 and tau_ok(n, r["tau"], args.tau_tol) for n, r in rows.items())
        sat = float(np.mean([saturated_share(st, g) for st in policy_states.values()]))
        print(f"{label(g):32s} tau " + " ".join(f"{r['tau']:.3f}" for r in rows.values())
              + f"  C {min(r['C'] for r in rows.values()):.2f}  policy-state saturation "
              f"{sat:.1%}  {'PASS' if ok else '-'}", flush=True)
        if ok:
            passed.append((sat, g))
    passed.sort(key=lambda x: x[0])
    print(f"\n{len(passed)} of {len(grid)} gain sets pass C = 1 and tau within "
          f"{args.tau_tol:.0%} at N = 20..50 (8 trials); the best {args.top} at every size:")
    for _, g in passed[:args.top]:
        print("\n".join(expert_table(g, args.sizes, args.trials, args.seed, args.tau_tol)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", nargs="+", default=list(GAIN_SETS),
                    help="gain-set names or ca=..,cb=..,cg=..,c1=.. (default: every named set)")
    ap.add_argument("--policy", default=str(ROOT / "models" / "stgnn_l3.onnx"),
                    help="shipped policy whose visited states are relabelled")
    ap.add_argument("--policy-sizes", type=int, nargs="+", default=[20, 50, 100])
    ap.add_argument("--own-sizes", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 30, 40, 50, 100, 200],
                    help="sizes of the expert's closed-loop table")
    ap.add_argument("--trials", type=int, default=20, help="closed-loop trials per expert cell")
    ap.add_argument("--sat-trials", type=int, default=8, help="trials for the saturation runs")
    ap.add_argument("--every", type=int, default=5, help="keep every k-th tick for saturation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tau-tol", type=float, default=0.10)
    ap.add_argument("--search", action="store_true", help="grid search instead of --gains")
    ap.add_argument("--top", type=int, default=3)
    ap.add_argument("--skip-expert", action="store_true", help="saturation table only")
    ap.add_argument("--cache", default=str(ROOT / "data" / "label_saturation"),
                    help="folder caching the policy's recorded states (npz per N; '' = none)")
    args = ap.parse_args(argv)
    if not Path(args.policy).is_file():
        sys.exit(f"label_saturation: --policy {args.policy}: no such file")
    policy_states = record_policy(args.policy, args.policy_sizes, args.sat_trials, args.seed,
                                  args.every, 3000, args.cache or None)
    if args.search:
        return search(args, policy_states)
    gains = [parse_gains(s) for s in args.gains]
    print(f"label saturation (% of expert label components beyond +-10 m/s^2; {args.sat_trials} "
          f"trials, seed {args.seed}, every {args.every}th tick; N = 100 runs 3000 ticks):")
    print("\n".join(saturation_table(gains, args.policy, policy_states, args.own_sizes,
                                     args.sat_trials, args.seed, args.every)))
    if not args.skip_expert:
        for g in gains:
            print()
            print("\n".join(expert_table(g, args.sizes, args.trials, args.seed, args.tau_tol)))


if __name__ == "__main__":
    main()
