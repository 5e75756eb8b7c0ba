"""How close a flight file's drones come to each other when the world answers the policy late.

    .venv/bin/python tools/policy_lag.py flights/swarm20_sim.yaml [--runs 16] [--seed 0]

The flight's own policy flies its layout (starts, leader path, obstacles; world frame = policy
frame * frame.scale) in the 2-D world it was trained in -- a double integrator, u clipped to
+-10 m/s^2 per axis, every drone starting at rest with 2 mm of seeded start and position noise
per run -- and in that world made to answer like a drone: the acceleration clamped to what a
20-degree tilt gives (3.57 m/s^2), a first-order lag on it (the Crazyflie's attitude loop,
~40 ms), whole ticks of delay (state age and setpoint transport in a real-time flight), and the
station's remedy, control.predict_s (positions carried forward at the measured velocity).
Printed per case: the closest approach of any pair over the flocking phase, over the runs
(min / 10th percentile / median, world m) and how many runs came below the flight's
safety.min_separation_m. The mock radio's full flight (`crazyflock fly --dry-run --lockstep`)
is the reference; this isolates one cause at a time in seconds.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TILT_ACCEL = 9.81 * np.tan(np.radians(20.0))   # m/s^2: the firmware's default rLimit / pLimit
CASES = [                                      # name, |a| limit (world), lag s, delay ticks, predict s
    ("training world (double integrator)", None, 0.0, 0, 0.0),
    ("|a| <= 3.57 m/s^2", TILT_ACCEL, 0.0, 0, 0.0),
    ("40 ms lag", None, 0.04, 0, 0.0),
    ("|a| <= 3.57, 40 ms lag", TILT_ACCEL, 0.04, 0, 0.0),
    ("|a| <= 3.57, 40 ms lag, 2 ticks delay", TILT_ACCEL, 0.04, 2, 0.0),
    ("|a| <= 3.57, 40 ms lag, predict 0.06 s", TILT_ACCEL, 0.04, 0, 0.06),
    ("|a| <= 3.57, 40 ms lag, 2 ticks, predict 0.06 s", TILT_ACCEL, 0.04, 2, 0.06),
]


def closest_approach(flight, runs: int, seed: int, accel_limit, lag: float, delay: int,
                     predict: float) -> np.ndarray:
    """(runs,) closest pair distance (world m) over the flocking phase, runs batched."""
    from crazyflock.station.shaping import clamp_norm

    fm, dt, n = flight.frame, flight.dt, flight.n
    rng = np.random.default_rng(seed)
    policy = flight.runner
    policy.reset(seed)
    p = flight.starts[None] + rng.normal(0.0, 0.002, (runs, n, 2))
    v, a = np.zeros_like(p), np.zeros_like(p)
    pending = [np.zeros_like(p)] * (delay + 1)
    obst = fm.obstacles_to_policy(flight.obstacles)
    closest = np.full(runs, np.inf)
    for k in range(int(round(flight.leader.duration() / dt))):
        p_r, v_r = flight.leader.state(k * dt)
        seen = p + predict * v + rng.normal(0.0, 0.002, p.shape)
        u = policy.step(fm.pos_to_policy(seen), fm.vec_to_policy(v),
                        np.broadcast_to(fm.pos_to_policy(p_r), (runs, 2)),
                        np.broadcast_to(fm.vec_to_policy(v_r), (runs, 2)), obst)
        pending = pending[1:] + [fm.vec_to_world(np.clip(u, -10.0, 10.0))]
        cmd = pending[0] if accel_limit is None else clamp_norm(pending[0], accel_limit)
        a = cmd if lag == 0.0 else a + (cmd - a) * min(1.0, dt / lag)
        p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
        d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
        d[:, np.arange(n), np.arange(n)] = np.inf
        closest = np.minimum(closest, d.min(axis=(1, 2)))
    return closest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("flight", type=Path)
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error("--runs: expected at least 1")
    from crazyflock.errors import UserError
    from crazyflock.station.config import load_flight

    try:
        flight = load_flight(a.flight)
    except UserError as exc:
        print(f"policy_lag: error: {exc}", file=sys.stderr)
        return 2
    limit = flight.spec.safety.min_separation_m
    print(f"{a.flight}: {flight.n} drones, {a.runs} runs, seed {a.seed}, closest pair over the "
          f"flocking phase (world m; limit {limit:g})")
    for name, acc, lag, delay, pred in CASES:
        d = closest_approach(flight, a.runs, a.seed, acc, lag, delay, pred)
        print(f"  {name:48s} min {d.min():.3f}  p10 {np.percentile(d, 10):.3f}  "
              f"median {np.median(d):.3f}  below the limit {int((d < limit).sum())}/{a.runs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
