"""The centralized expert the policies imitate: paper Eq. (4)-(9).

    u_i = c_a u_a + c_b u_b + c_g u_g
    u_a = -sum_j (v_i - v_j)  [all robots]  -  sum_{r_ij <= Rc} grad_{p_i} U(r_ij)
    u_b = sum_{beta agents k within Rc} [ -(v_i - v_hat_k) - grad_{p_i} U(|p_i - p_hat_k|) ]
    u_g = -c1 (p_i - p_r) - c2 (v_i - v_r),  c2 = sqrt(c1)

with the Tanner potential U(r) = 1/r^2 + log r^2, whose gradient needs no square root:
grad_{p_i} U = (2/r^2 - 2/r^4)(p_i - p_j). U has its minimum at r = 1 = Rc, so inside Rc the
potential only pushes apart; cohesion comes from every robot's pull to the leader (u_g).

Two implementations of the same law: `expert_action` (numpy, any leading batch shape, the
reference and the per-tick labeller) and `expert_rollout` (a numba kernel that fuses the expert,
the integrator and the collision test for whole episodes, one thread per episode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crazyflock.control import use_batch_kernel
from crazyflock.errors import UserError
from crazyflock.world.obstacles import beta_agents

_TINY = 1e-12


@dataclass(frozen=True)
class ExpertGains:
    """The expert's gains (the paper gives none), chosen by the sweep in docs/foundation.md.

    ca = 2: alpha term (consensus + inter-robot potential). The consensus term's discrete-time
        gain is ca * N * dt: 2 * 50 * 0.01 = 1 is dead-beat at N = 50 (it must stay < 2, and
        <= 1 means no overshoot), and the potential is then stiff enough that the flock's
        spacing grows with N like the paper's tau. Larger ca only chatters against the clip.
    cb = 2: beta term (obstacle rims), as strong as a neighbour: C = 1 in every sweep (2 or 4).
    cg = 8, c1 = 3 (c2 = sqrt 3): the pull to the leader. cg * c1 sets how tight the flock
        packs; among the C = 1 settings of the sweep these give tau closest to the paper's
        0.97 / 1.17 / 1.29 / 1.39 at N = 20 / 30 / 40 / 50 with V < 1e-2.
    """

    ca: float = 2.0
    cb: float = 2.0
    cg: float = 8.0
    c1: float = 3.0

    @property
    def c2(self) -> float:
        return float(np.sqrt(self.c1))


# Named gain sets a training can choose (`crazyflock train --expert-gains NAME`, recorded in the
# model's metadata.json, which `run_trials` measures its MAE against). "stiff" is the class
# default above: every model shipped before issue 11 was trained and is evaluated against it.
# "soft" is stiff with the beta gain halved (cb = ca / 2: tau at N = 20 1.024 instead of 1.076)
# and then ca, cb, cg all divided by 4 (c1 kept). Dividing the three by the same factor keeps
# every static balance of the pull to the leader against the potential and the obstacle term,
# so the flock's shape (tau, Dmin) stays, while a state off the expert's manifold gets a label
# 4x smaller, i.e. less often beyond the +-10 clip. Measured (tools/label_saturation.py,
# docs/learning.md): the labels on the shipped STGNN L=3's visited states are saturated in
# 4.4 / 15.2 / 59.2 % of components at N = 20 / 50 / 100 (stiff: 19.4 / 65.4 / 89.1 %); the
# expert keeps C = 1.00 at N = 20..200 and tau within 8 % of the paper's at N = 20..50 (stiff:
# 10.9 % over at N = 20); ca * N * dt = 1 at N = 200.
GAIN_SETS: dict[str, ExpertGains] = {
    "stiff": ExpertGains(),
    "soft": ExpertGains(ca=0.5, cb=0.25, cg=2.0, c1=3.0),
}
DEFAULT_GAIN_SET = "stiff"   # what `crazyflock train` uses without --expert-gains


def gain_set(name: str) -> ExpertGains:
    """The named gain set; a UserError naming the choices for an unknown name."""
    if name not in GAIN_SETS:
        raise UserError(f"expert gains: unknown set {name!r} (expected one of "
                        f"{', '.join(sorted(GAIN_SETS))})")
    return GAIN_SETS[name]


def gain_set_name(gains: ExpertGains) -> str | None:
    """The name of a gain set equal to `gains` (None for a custom set)."""
    return next((k for k, g in GAIN_SETS.items() if g == gains), None)


GAIN_FIELDS = ("ca", "cb", "cg", "c1")


def gains_to_record(gains: ExpertGains) -> dict:
    """{ca, cb, cg, c1} as plain floats: what datasets, metadata.json and summary.json record."""
    return {k: float(getattr(gains, k)) for k in GAIN_FIELDS}


def gains_from_record(rec) -> ExpertGains:
    """The gains of a {ca, cb, cg, c1} record; ValueError when `rec` is not one."""
    try:
        return ExpertGains(**{k: float(rec[k]) for k in GAIN_FIELDS})
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"expert gains {rec!r}: expected ca, cb, cg, c1") from None


def trained_gains(metadata: dict | None) -> ExpertGains:
    """The gains that labelled a model's training data, from its metadata (metadata.json's
    `expert`, or an ONNX file's `source.expert`): its MAE is measured against that expert. A
    model that records none was trained with the class default."""
    meta = metadata or {}
    source = meta.get("source")
    rec = meta.get("expert") or (source.get("expert") if isinstance(source, dict) else None)
    if not rec:
        return ExpertGains()
    try:
        return gains_from_record(rec)
    except ValueError as exc:
        raise UserError(f"model metadata: {exc}") from None


def saturation(u_raw, alive, umax: float) -> tuple[int, int]:
    """(components beyond +-umax, components counted) of raw expert labels `(..., B, N, 2)` over
    the live episodes `alive` `(..., B)`: a saturated label says "full thrust" and nothing about
    how much, so an L2 fit learns little from it."""
    live = np.broadcast_to(np.asarray(alive, bool)[..., None, None], np.shape(u_raw))
    return int((np.abs(u_raw) > umax)[live].sum()), int(live.sum())


def potential_force(d, r2):
    """-grad_{p_i} U for offsets d = p_i - p_j `(..., 2)` with squared lengths r2 `(...)`."""
    inv = 1.0 / np.maximum(r2, _TINY)
    return ((2.0 * inv * inv - 2.0 * inv))[..., None] * d


def expert_action(p, v, p_r, v_r, obstacles, rc: float = 1.0, gains: ExpertGains = ExpertGains(),
                  umax: float | None = 10.0, backend: str = "auto") -> np.ndarray:
    """Expert acceleration `(..., N, 2)` (clipped to +-umax per axis, as the world applies it;
    umax=None: raw). p, v `(..., N, 2)`; p_r, v_r `(..., 2)`; obstacles `(K, 3)`.

    backend: "numpy" (the reference), "numba" (the same law in a compiled kernel, batches
    `(B, N, 2)` only) or "auto" (numba for batches, numpy for a single swarm)."""
    p = np.asarray(p, dtype=np.float64)
    if use_batch_kernel(backend, p):
        return _expert_action_numba(p, v, p_r, v_r, obstacles, rc, gains, umax)
    v = np.asarray(v, dtype=np.float64)
    p_r = np.asarray(p_r, dtype=np.float64)[..., None, :]
    v_r = np.asarray(v_r, dtype=np.float64)[..., None, :]
    n = p.shape[-2]
    # u_a: consensus over all robots is O(N): N v_i - sum_j v_j
    u_a = -(n * v - v.sum(axis=-2, keepdims=True))
    d = p[..., :, None, :] - p[..., None, :, :]
    r2 = (d * d).sum(-1)
    near = (r2 <= rc * rc) & ~np.eye(n, dtype=bool)
    u_a = u_a + (potential_force(d, r2) * near[..., None]).sum(axis=-2)
    # u_b: beta agents within Rc
    obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    u_b = np.zeros_like(u_a)
    if len(obs):
        p_hat, v_hat, rb = beta_agents(p, v, obs)
        db = p[..., :, None, :] - p_hat
        inb = (rb <= rc)[..., None]
        term = -(v[..., :, None, :] - v_hat) + potential_force(db, (db * db).sum(-1))
        u_b = (term * inb).sum(axis=-2)
    u_g = -gains.c1 * (p - p_r) - gains.c2 * (v - v_r)
    u = gains.ca * u_a + gains.cb * u_b + gains.cg * u_g
    return u if umax is None else np.clip(u, -umax, umax)


def _expert_action_numba(p, v, p_r, v_r, obstacles, rc, gains, umax):
    from crazyflock.control._kernels import expert_batch_kernel
    from crazyflock.world._kernels import batch_arrays

    p, v, pr, vr, obs = batch_arrays(p, v, p_r, v_r, obstacles)
    u = np.empty_like(p)
    expert_batch_kernel(p, v, pr, vr, obs, gains.ca, gains.cb, gains.cg, gains.c1, gains.c2,
                        float(rc), 1e300 if umax is None else float(umax), u)
    return u


class ExpertController:
    """The expert as a `Controller` (numpy, per tick). `run_trials` recognises it and runs the
    fused numba rollout instead, which computes the same law."""

    name = "expert"

    def __init__(self, gains: ExpertGains = ExpertGains()):
        self.gains = gains

    def reset(self, scenario, batch: int, seed: int) -> None:
        self.rc, self.umax = scenario.rc, scenario.umax

    def __call__(self, p, v, p_r, v_r, obstacles):
        return expert_action(p, v, p_r, v_r, obstacles, self.rc, self.gains, self.umax)


def expert_rollout(scenario, p0, v0, gains: ExpertGains = ExpertGains(), steps: int | None = None,
                   record: bool = False, chunks: int = 1, on_chunk=None):
    """Run whole episodes of the expert in the fused numba kernel.

    p0, v0: `(B, N, 2)`. Returns a dict: `stats` `(3, B, steps + 1)` per-tick mean distance to the
    leader, min pairwise distance and mean |v_i - v_r|^2 (NaN after a collision), `failed_at`
    `(B,)` (tick of the collision or -1), final `p`, `v`, and `traj` `(steps + 1, B, N, 2)` if
    `record` (positions after a collision stay frozen). With `chunks` > 1 the ticks are run in
    that many calls and `on_chunk(ticks_done)` is called after each (for a progress bar).
    """
    from crazyflock.control._kernels import expert_rollout_kernel

    steps = scenario.steps if steps is None else int(steps)
    from crazyflock.world._kernels import kernel_array

    p0 = kernel_array(p0)
    v0 = kernel_array(v0, p0.shape)
    B, N, _ = p0.shape
    pr, vr = scenario.leader_trajectory(steps)
    obs = kernel_array(np.asarray(scenario.obstacles, dtype=np.float64).reshape(-1, 3))
    stats = np.full((3, B, steps + 1), np.nan)
    failed = np.full(B, -1, dtype=np.int64)
    traj = np.zeros((steps + 1, B, N, 2) if record else (0, B, N, 2))
    p, v = p0.copy(), v0.copy()
    edges = np.linspace(0, steps + 1, max(1, int(chunks)) + 1).round().astype(int)
    for t0, t1 in zip(edges[:-1], edges[1:]):
        expert_rollout_kernel(p, v, kernel_array(pr), kernel_array(vr), obs,
                              gains.ca, gains.cb, gains.cg, gains.c1, gains.c2, scenario.rc,
                              scenario.dt, scenario.umax, scenario.vmax, scenario.min_dist,
                              steps, int(t0), int(t1), stats, failed, traj)
        if on_chunk is not None:
            on_chunk(int(t1))
    if record:
        for b in np.flatnonzero(failed >= 0):  # freeze after the collision, like World
            traj[failed[b] + 1:, b] = traj[failed[b], b]
    return {"stats": stats, "failed_at": failed, "p": p, "v": v,
            "traj": traj if record else None}


def warm_up(rollout: bool = True) -> None:
    """Compile (or load from numba's cache) the expert kernels on a tiny case. rollout=False
    skips the parallel rollout kernel, so numba's thread pool is not started (it slows torch
    running in the same process)."""
    from crazyflock.world.scenario import Leader, Scenario
    from crazyflock.world.termination import min_pair_distance

    s = Scenario("warm-up", 2, 1, Leader(), obstacles=np.array([[5.0, 5.0, 0.5]]))
    p = np.array([[[0.0, 0.0], [0.5, 0.0]]])
    if rollout:
        expert_rollout(s, p, np.zeros((1, 2, 2)))
    expert_action(p, np.zeros_like(p), np.zeros(2), np.zeros(2), s.obstacles, backend="numba")
    min_pair_distance(p)
