"""The one closed-loop rollout: B seeded episodes of a scenario in the batched world, flown by a
controller (or the expert, or DAgger's mixture of the two), the expert's label computed on every
visited state. Evaluation (`crazyflock.evaluate.run_trials`), DAgger's data collection
(`crazyflock.learn.data.collect`), the benchmarks (`tools/bench_sim.py`) and the diagnostics
(`tools/collision_kinds.py`, `tools/label_saturation.py`) all run this loop and differ only in
what they record (`on_tick`).

Per tick, for every episode still to be scored (running, or collided on this very tick):

    u* = expert(state)                                   the label (MAE, DAgger targets)
    u  = policy(state)                   beta = 0        (evaluation)
       = beta u* + (1 - beta) policy(state)              (DAgger's mixture)
       = u*                              no controller   (expert data)
    u clipped to +-umax per axis (as the world applies it); on_tick(...); world.step(u)

Finished episodes cost no policy inference (a controller with `takes_live` skips them) and the
loop ends once every episode has collided, so a cell whose episodes fail early ends early.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from crazyflock.control.expert import ExpertGains, expert_action
from crazyflock.world.batch import World
from crazyflock.world.dynamics import clip_action


@dataclass
class Rollout:
    world: World
    ticks: int                     # ticks run (fewer than scenario.steps when all collided)
    wall_s: float                  # stepping time, start-up (World, controller.reset) excluded
    robot_steps: int               # robots x ticks simulated in running episodes
    traj: np.ndarray | None        # (steps + 1, B, N, 2) positions if recorded


def live_episodes(world: World) -> np.ndarray:
    """`(B,)`: episodes whose current state is to be scored -- running, or collided on this very
    tick (its state and the action at it still count)."""
    return (world.collided_at < 0) | (world.collided_at == world.t)


def rollout(scenario, batch: int, seed: int, controller=None, *, beta: float = 0.0,
            gains: ExpertGains = ExpertGains(), kick: float = 0.0, kick_every: int = 100,
            record: bool = False, on_tick=None, progress: bool = False,
            desc: str = "rollout") -> Rollout:
    """Fly `batch` episodes of `scenario` from the initial swarms of `seed`.

    controller: a `crazyflock.evaluate.Controller` (reset here) or None (the expert flies);
    beta: the expert's weight in the applied action (DAgger; 1 = the expert flies);
    kick > 0: every `kick_every` ticks each running robot's velocity gets a seeded N(0, kick^2)
    kick per axis (a gust: DART-style recoveries in expert data);
    on_tick(t, world, p_r, v_r, u, u_e, live): called before each world step with the applied
    action u and the expert's label u_e `(B, N, 2)`; record: keep the positions."""
    world = World(scenario, batch, seed)
    flies = controller is not None and beta < 1.0
    if flies:
        controller.reset(scenario, batch, seed)
    pass_live = flies and getattr(controller, "takes_live", False)
    kicks = np.random.default_rng([seed, 7])
    obs, n = world.obstacles, scenario.n
    traj = [world.p.copy()] if record else None
    robot_steps, t = 0, 0
    t0 = time.perf_counter()
    with tqdm(total=scenario.steps, desc=desc, unit="tick", disable=None if progress else True,
              leave=False) as bar:
        for t in range(scenario.steps):
            live = live_episodes(world)
            if not live.any():
                break
            if kick > 0 and t > 0 and t % kick_every == 0:
                running = world.alive[:, None, None]
                world.v = np.where(running, world.v + kicks.normal(0.0, kick, world.v.shape),
                                   world.v)
            p_r, v_r = world.leader()
            u_e = expert_action(world.p, world.v, p_r, v_r, obs, scenario.rc, gains,
                                umax=scenario.umax)
            if flies:
                u = np.asarray(controller(world.p, world.v, p_r, v_r, obs,
                                          **({"live": live} if pass_live else {})),
                               dtype=np.float64)
                u = clip_action(u if beta == 0.0 else beta * u_e + (1.0 - beta) * u,
                                scenario.umax)
            else:
                u = u_e
            if on_tick is not None:
                on_tick(t, world, p_r, v_r, u, u_e, live)
            robot_steps += int(world.alive.sum()) * n
            world.step(u)
            if record:
                traj.append(world.p.copy())
            bar.update(1)
        else:
            t = scenario.steps
    wall = time.perf_counter() - t0
    if record:   # episodes that all ended early stay where they are (the world freezes them)
        traj += [world.p.copy()] * (scenario.steps + 1 - len(traj))
    return Rollout(world, t, wall, robot_steps, np.array(traj) if record else None)
