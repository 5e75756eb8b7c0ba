"""Which collisions end a controller's failed episodes: a pair closer than min_dist, or a robot
inside an obstacle, and at which tick; and how often the expert's label is saturated on the
states the controller visits. A diagnostic for docs/learning.md.

    python tools/collision_kinds.py --controller models/stgnn_l3.onnx --n 50 --trials 8
    python tools/collision_kinds.py --controller expert --n 50 --trials 8      # the reference
    python tools/collision_kinds.py ... --detail     # the colliding pair 50/20/5/1 ticks before

Saturated: a component of the expert's raw action beyond the world's +-umax clip, so the label
says "full thrust" and nothing about how much. Counted over live robots and ticks, with the gains
the controller was trained with (its metadata; the expert's own for --controller expert) or
--expert-gains NAME. tools/label_saturation.py compares gain sets. The episodes are flown by the
one closed loop, `crazyflock.rollout.rollout` (as `crazyflock sim`).
"""

from __future__ import annotations

import argparse
from collections import deque

import numpy as np

from crazyflock.control.expert import (GAIN_SETS, expert_action, gain_set, gain_set_name, saturation,
                                       trained_gains)
from crazyflock.evaluate import make_controller
from crazyflock.rollout import rollout
from crazyflock.world.scenario import training_scenario
from crazyflock.world.termination import min_pair_distance

BACK = (50, 20, 5, 1)   # ticks before the collision shown by --detail


def _pair(p):
    """Indices of the closest pair in one swarm p (N, 2)."""
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return int(i), int(j)


def _detail(hist, b, i, j, rc):
    """One line per robot of the pair and tick back: distance to the leader, speed, neighbours,
    pair distance and closing speed, the controller's u and the expert's label."""
    for back in BACK:
        if back > len(hist):
            continue
        p, v, p_r, u, ue = (x[b] for x in hist[len(hist) - back])
        dp, dv = p[i] - p[j], v[i] - v[j]
        dist = float(np.linalg.norm(dp))
        closing = -float(dv @ dp) / dist
        for k in (i, j):
            nbrs = int((np.linalg.norm(p - p[k], axis=1) < rc).sum() - 1)
            print(f"    t-{back:<2d} robot {k:2d}: |p - p_r| {np.linalg.norm(p[k] - p_r):.2f} m, "
                  f"|v| {np.linalg.norm(v[k]):.2f} m/s, {nbrs:2d} neighbours, pair {dist:.3f} m "
                  f"closing {closing:+.2f} m/s, u {np.round(u[k], 1)}, expert {np.round(ue[k], 1)}")


def fly(sc, ctrl, trials: int, seed: int, gains, detail: bool):
    """Roll out `ctrl`; returns (collision events, saturated label components, counted ones).
    An event: (episode, tick, "pair" | "obstacle", closest pair i, j, the ticks before it)."""
    events, hist = [], deque(maxlen=max(BACK))
    seen = {}                                     # "alive": alive when last looked at
    counts = [0, 0]

    def collisions(world, t):
        """Episodes that collided in the step to tick t (a collided episode is frozen)."""
        for b in np.flatnonzero(seen.get("alive", world.alive) & ~world.alive):
            pair = min_pair_distance(world.p[b:b + 1])[0] < sc.min_dist
            events.append((int(b), t, "pair" if pair else "obstacle", *_pair(world.p[b]),
                           list(hist)))
        seen["alive"] = world.alive.copy()

    def on_tick(t, world, p_r, v_r, u, u_e, live):
        collisions(world, t)
        raw = expert_action(world.p, world.v, p_r, v_r, world.obstacles, sc.rc, gains, umax=None)
        hit, total = saturation(raw, world.alive, sc.umax)
        counts[0], counts[1] = counts[0] + hit, counts[1] + total
        if detail:
            hist.append((world.p.copy(), world.v.copy(), p_r.copy(), u,
                         np.clip(raw, -sc.umax, sc.umax)))

    res = rollout(sc, trials, seed, ctrl, gains=gains, on_tick=on_tick)
    collisions(res.world, res.ticks)
    return events, counts[0], counts[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="models/stgnn_l3.onnx")
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--detail", action="store_true", help="the colliding pair before the end")
    ap.add_argument("--expert-gains", choices=sorted(GAIN_SETS), default=None,
                    help="label with this gain set (default: the controller's own)")
    a = ap.parse_args()
    sc = training_scenario(a.n)
    ctrl = make_controller(a.controller)
    gains = (gain_set(a.expert_gains) if a.expert_gains else
             getattr(ctrl, "gains", None) or trained_gains(getattr(ctrl, "metadata", None)))
    events, saturated, counted = fly(sc, ctrl, a.trials, a.seed, gains, a.detail)
    print(f"{a.controller}: N={a.n}, {a.trials} trials, seed {a.seed}, {sc.steps} ticks: "
          f"{len(events)} collided; expert label ({gain_set_name(gains) or gains}) saturated "
          f"(|u*| > {sc.umax:g}) in {saturated / max(counted, 1):.0%} of components on the "
          "visited states")
    for b, t, kind, i, j, h in sorted(events, key=lambda e: e[1]):
        print(f"  episode {b}: tick {t} ({t * sc.dt:.2f} s): {kind}"
              + (f" (robots {i}, {j})" if kind == "pair" else ""))
        if a.detail and kind == "pair":
            _detail(h, b, i, j, sc.rc)


if __name__ == "__main__":
    main()
