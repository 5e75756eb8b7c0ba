"""numba kernels of the station's per-tick arithmetic (compiled on first use, cached on disk).

For a few drones a numpy call costs more than the work it does (the tick is made of dozens of
them), so each kernel does one unit's whole per-tick loop over the drones in one call. No
fastmath: every operation rounds as the numpy formula it replaced (same order, no fused
multiply-add), so flights are bit-identical. NaN passes through the clamps as through numpy's
minimum / maximum / clip.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from crazyflock.world._kernels import kernel_array  # noqa: F401 -- the callers' argument check


@njit(cache=True)
def _clamp2(x, y, limit):
    """(x, y) scaled down to norm <= limit (shaping.clamp_norm for one row)."""
    r = math.sqrt(x * x + y * y)
    if r < 1e-12:
        r = 1e-12
    k = limit / r
    if k > 1.0:
        k = 1.0
    return x * k, y * k


@njit(cache=True)
def _finite_or(x, fallback):
    return x if math.isfinite(x) else fallback


@njit(cache=True)
def _clip(x, lo, hi):
    """np.clip: min(max(x, lo), hi)."""
    y = lo if x < lo else x
    return hi if y > hi else y


@njit(cache=True)
def shape_kernel(u, pos, vel, active, v_cmd, p_cmd, scale, dt, max_accel, max_lead, max_speed,
                 velocity_mode, lead_s, altitude_gain, alt, max_vz, max_pos_lead, lo, hi,
                 sp_vel, sp_pos):
    """One tick of `shaping.Shaper.step` for every drone: v_cmd, p_cmd (N, 2) updated in place,
    sp_vel, sp_pos (N, 3) written (nan where the mode sends nothing)."""
    nan = math.nan
    for i in range(u.shape[0]):
        ax, ay = _clamp2(scale * u[i, 0], scale * u[i, 1], max_accel)
        mx, my = _finite_or(vel[i, 0], 0.0), _finite_or(vel[i, 1], 0.0)
        cx, cy = v_cmd[i, 0] + ax * dt, v_cmd[i, 1] + ay * dt
        dx, dy = _clamp2(cx - mx, cy - my, max_lead)
        cx, cy = _clamp2(mx + dx, my + dy, max_speed)
        on = active[i]
        if not on:
            cx, cy = 0.0, 0.0
        v_cmd[i, 0], v_cmd[i, 1] = cx, cy
        if velocity_mode:
            sx, sy = _clamp2(cx + lead_s * ax, cy + lead_s * ay, max_speed)
            if not on:
                sx, sy = 0.0, 0.0
            sp_vel[i, 0], sp_vel[i, 1] = sx, sy
            sp_vel[i, 2] = _finite_or(_clip(altitude_gain * (alt - pos[i, 2]), -max_vz, max_vz), 0.0)
            sp_pos[i, 0] = sp_pos[i, 1] = sp_pos[i, 2] = nan
        else:
            px, py = p_cmd[i, 0] + cx * dt, p_cmd[i, 1] + cy * dt
            lx, ly = px - _finite_or(pos[i, 0], px), py - _finite_or(pos[i, 1], py)
            kx, ky = _clamp2(lx, ly, max_pos_lead)
            px, py = _clip(px - lx + kx, lo[0], hi[0]), _clip(py - ly + ky, lo[1], hi[1])
            p_cmd[i, 0], p_cmd[i, 1] = px, py
            sp_pos[i, 0], sp_pos[i, 1], sp_pos[i, 2] = px, py, alt
            sp_vel[i, 0], sp_vel[i, 1], sp_vel[i, 2] = cx, cy, nan


@njit(cache=True)
def policy_inputs_kernel(pos, vel, age, lead, max_age, ox, oy, scale, pp, vp):
    """`shaping.Shaper.policy_inputs`: pp, vp (N, 2) <- each drone's x, y position carried
    forward by h = min(age, max_age) + lead[i] at its velocity (lead 0: as measured), and
    its velocity, in the policy frame ((p - offset) / scale, v / scale); 0 where unknown."""
    for i in range(pos.shape[0]):
        px, py, vx, vy = pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1]
        if lead[i] != 0.0:
            h = _clip(_finite_or(age[i], 0.0), 0.0, max_age) + lead[i]
            px, py = px + h * _finite_or(vx, 0.0), py + h * _finite_or(vy, 0.0)
        pp[i, 0] = (px - ox) / scale if math.isfinite(px) else 0.0
        pp[i, 1] = (py - oy) / scale if math.isfinite(py) else 0.0
        vp[i, 0] = vx / scale if math.isfinite(vx) else 0.0
        vp[i, 1] = vy / scale if math.isfinite(vy) else 0.0


@njit(cache=True)
def closest_pair_kernel(pos, mask):
    """(i, j, distance) of the closest pair i < j both in `mask`, the first in index order on a
    tie; (0, 0, inf) when there is none. pos (N, 3); a non-finite distance never counts. The
    squares are summed x + z, then + y: the order numpy's einsum takes in `safety.pair_distances`
    (measured on numpy 2.4), so dmin is bit-identical to the N x N code this replaced."""
    best, bi, bj = math.inf, 0, 0
    n = pos.shape[0]
    for i in range(n):
        if not mask[i]:
            continue
        for j in range(i + 1, n):
            if not mask[j]:
                continue
            dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
            d = math.sqrt((dx * dx + dz * dz) + dy * dy)
            if d < best:
                best, bi, bj = d, i, j
    return bi, bj, best


@njit(cache=True)
def closing_pair_kernel(pos, vel, delay, mask, horizon):
    """The pair i < j both in `mask` whose gap predicted `horizon` + the larger of their one-way
    link delays (delay (N,) s) ahead at its closing speed is the least: d - max(0, c) * h, c the
    closing speed (rate at which d shrinks, from the relative velocity along the line between
    them; a non-finite velocity counts as 0). Returns (i, j, d, c, h, predicted); (0, 0, inf, 0,
    0, inf) when there is no pair. Distances as closest_pair_kernel's."""
    best, bi, bj, bd, bc, bh = math.inf, 0, 0, math.inf, 0.0, 0.0
    n = pos.shape[0]
    for i in range(n):
        if not mask[i]:
            continue
        for j in range(i + 1, n):
            if not mask[j]:
                continue
            dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
            d = math.sqrt((dx * dx + dz * dz) + dy * dy)
            if not d < math.inf:
                continue
            c = 0.0
            if d > 1e-9:
                wx = _finite_or(vel[j, 0], 0.0) - _finite_or(vel[i, 0], 0.0)
                wy = _finite_or(vel[j, 1], 0.0) - _finite_or(vel[i, 1], 0.0)
                wz = _finite_or(vel[j, 2], 0.0) - _finite_or(vel[i, 2], 0.0)
                c = (dx * wx + dy * wy + dz * wz) / d     # (p_i - p_j) . (v_j - v_i) / d
            h = horizon + max(_finite_or(delay[i], 0.0), _finite_or(delay[j], 0.0))
            pred = d - max(c, 0.0) * h
            if pred < best:
                best, bi, bj, bd, bc, bh = pred, i, j, d, c, h
    return bi, bj, bd, bc, bh, best


@njit(cache=True)
def safety_kernel(pos, age, lost_link, var, vbat, active, airborne, link_timeout, max_var, lo, hi,
                  min_batt, now, low_since, lost, var_bad, outside, low_long):
    """`safety.check_tick`'s per-drone tests into the bool arrays lost, var_bad, outside and
    low_long (a battery low for 1 s; low_since (N,) updated in place). Returns how many of those
    flags are set and, when airborne, the closest pair of the drones still trusted (i, j, d) as
    closest_pair_kernel ((0, 0, inf) otherwise)."""
    n = pos.shape[0]
    ok = np.empty(n, np.bool_)
    n_ok = 0
    for i in range(n):
        finite = math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1]) and math.isfinite(pos[i, 2])
        lost[i] = active[i] and (lost_link[i] or age[i] > link_timeout or not finite)
        var_bad[i] = active[i] and not lost[i] and math.isfinite(var[i]) and var[i] > max_var
        ok[i] = active[i] and not lost[i] and not var_bad[i]
        n_ok += ok[i]
        outside[i] = low_long[i] = False
    flags = int(lost.sum() + var_bad.sum())
    if not airborne:
        return flags, 0, 0, math.inf
    for i in range(n):
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        outside[i] = ok[i] and (x < lo[0] or x > hi[0] or y < lo[1] or y > hi[1] or z > hi[2])
        if ok[i] and math.isfinite(vbat[i]) and vbat[i] < min_batt:
            if now < low_since[i]:
                low_since[i] = now
            low_long[i] = now - low_since[i] >= 1.0
        else:
            low_since[i] = math.inf
        flags += outside[i] + low_long[i]
    if n_ok < 2:
        return flags, 0, 0, math.inf
    i, j, d = closest_pair_kernel(pos, ok)
    return flags, i, j, d


@njit(cache=True)
def min_clearance_kernel(pos, mask, obstacles):
    """Smallest distance from a drone in `mask` with a finite position (x, y, z) to an obstacle's
    edge (in x, y; obstacles (K, 3) [x, y, r]); inf when none."""
    best = math.inf
    for i in range(pos.shape[0]):
        if not (mask[i] and math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1])
                and math.isfinite(pos[i, 2])):
            continue
        for k in range(obstacles.shape[0]):
            dx, dy = pos[i, 0] - obstacles[k, 0], pos[i, 1] - obstacles[k, 1]
            c = math.sqrt(dx * dx + dy * dy) - obstacles[k, 2]
            if c < best:
                best = c
    return best


def warm_up() -> None:
    """Run every kernel once on a tiny case with the argument types of a flight tick: compiles
    (or loads from numba's on-disk cache, ~10 ms each) now, before takeoff, not in the first
    tick with the drones on their way up."""
    n = 2
    pos, f1, b1 = np.zeros((n, 3)), np.zeros(n), np.ones(n, np.bool_)
    flags = np.zeros((4, n), np.bool_)
    safety_kernel(pos, f1, b1, f1, f1, b1, True, 0.5, 1.0, np.zeros(3), np.ones(3), 3.0, 0.0,
                  np.full(n, np.inf), *flags)
    closest_pair_kernel(pos, b1)
    closing_pair_kernel(pos, pos, f1, b1, 0.1)
    min_clearance_kernel(pos, b1, np.zeros((1, 3)))
    v2 = np.zeros((n, 2))
    policy_inputs_kernel(pos, pos, f1, f1, 0.1, 0.0, 0.0, 1.0, v2, v2.copy())
    for velocity in (True, False):
        shape_kernel(v2, pos, pos, b1, v2.copy(), v2.copy(), 1.0, 0.01, 1.0, 0.5, 1.0, velocity, 0.1,
                     1.0, 1.0, 0.3, 0.3, np.zeros(2), np.ones(2), np.empty((n, 3)), np.empty((n, 3)))
