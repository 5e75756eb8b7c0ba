"""Safety, every tick: what is wrong with the swarm right now, and what to do about it.

`check_tick` is pure (no radio, no clock: tested on hand-made snapshots). It returns findings; the
flight loop acts:

| finding                         | action                                                          |
| ------------------------------- | --------------------------------------------------------------- |
| geofence breach (x, y or z max) | land all                                                        |
| pair closer than min separation | land all; the pair held apart first (landing.py `_push_apart`)  |
| or closing to it within horizon | (safety.separation_horizon_s + link delay, at closing speed)     |
| non-finite policy output        | land all                                                        |
| low battery (1 s below limit)   | land all                                                        |
| link delay above the limit      | land all (measured one-way delay, max_link_delay_ms; preflight  |
| (echo round trip / 2)           | refuses such a link before takeoff)                             |
| stale state / lost link         | that drone: land it (if reachable), drop it from the policy,    |
|                                 | its last position becomes an obstacle; the others settle, land  |
| position variance too high      | the same, but that drone's motors stop at once by default       |
|                                 | (safety.on_position_lost: stop | land)                          |
| a flying drone inside a blind   | the blind drone's motors stop (`keepout_findings`: its keep-out |
| drone's keep-out (+ min sep.)   | R grows with its time without position, station/keepout.py)     |
| exception in the tick           | land all                                                        |
| SIGINT / SIGTERM                | land all within landing_timeout_s; a second one: emergency stop |

The operator's interrupts arrive as findings too (`operator_findings`), so the mission sees one
list of what is wrong; `crazyflock.station.mission` decides what each finding does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crazyflock._lazy import Lazy
from crazyflock.station.shaping import clamp_norm  # noqa: F401 -- its home is shaping

_K = Lazy("crazyflock.station._kernels")

LAND_ALL = "land"          # land every drone now
DROP = "drop"              # drone i is lost/untrusted: obstacle for the others, then land all
INTERRUPT = "interrupt"    # the operator asked to stop (first SIGINT / SIGTERM): land all
ESTOP = "estop"            # the operator insists (second one): emergency stop
BLIND_STOP = "blind_stop"  # drone i flies blind next to others: its motors stop now


@dataclass
class Finding:
    action: str
    reason: str
    drones: list[int] = field(default_factory=list)
    position_lost: bool = False   # DROP because its position estimate is not trusted
    apart: bool = False           # LAND_ALL for a pair too close: pushed apart before its land


def operator_findings(stop_requested: str | None, emergency: bool) -> list[Finding]:
    """The operator's requests as findings: a second interrupt is an emergency stop."""
    if emergency:
        return [Finding(ESTOP, f"second {stop_requested or 'interrupt'}")]
    if stop_requested:
        return [Finding(INTERRUPT, stop_requested)]
    return []


def keepout_findings(keepout, pos: np.ndarray, watched: np.ndarray, labels: list[str],
                     min_separation: float, now: float) -> list[Finding]:
    """A blind drone (position lost, motors on) whose keep-out (`keepout.KeepOut`, R grown with its
    time without position) plus min_separation holds a drone still flying: its path can no longer
    be kept clear of that one, so its motors stop (the shortest path left to it is a fall)."""
    if not keepout.flying_blind(now).any():
        return []
    hit = keepout.threats(pos, watched, min_separation, now)
    r = keepout.radius(now)
    out = []
    for i in np.flatnonzero(hit.any(1)):
        near = ", ".join(labels[j] for j in np.flatnonzero(hit[i]))
        out.append(Finding(BLIND_STOP, f"{labels[i]}: flying blind for {now - keepout.t[i]:.2f} s, its "
                           f"keep-out ({r[i]:.2f} m: from {np.linalg.norm(keepout.v[i, :2]):.2f} m/s and "
                           f"{keepout.a_max:.2f} m/s^2) holds {near}", [int(i)], position_lost=True))
    return out


def carried_forward(snap, link_timeout_s: float):
    """The snapshot with each position carried forward by its state's age (p + v * age): the
    separation and geofence checks act on where a drone is now, not where it was when its last
    state left it. Ages past link_timeout_s are not extrapolated (that drone is handled as lost)."""
    age = np.where(np.isfinite(snap.age), np.minimum(snap.age, link_timeout_s), 0.0)
    if not age.any():
        return snap
    from dataclasses import replace

    return replace(snap, pos=snap.pos + snap.vel * age[:, None])


def pair_distances(p: np.ndarray) -> np.ndarray:
    """(N, N) distances, inf on the diagonal and for drones whose position is not finite (the
    preflight's check, the recorder's list of colliding pairs)."""
    diff = p[:, None, :] - p[None, :, :]
    d = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    d[np.isnan(d)] = np.inf
    np.fill_diagonal(d, np.inf)
    return d


def closest_pair(pos: np.ndarray, mask: np.ndarray) -> tuple[int, int, float]:
    """(i, j, distance) of the closest pair of drones both in `mask` (i < j; distance inf if
    none): safety's separation check and the recorder's dmin. One kernel call, no N x N matrix."""
    i, j, d = _K.closest_pair_kernel(_K.kernel_array(pos), _K.kernel_array(mask, dtype=np.bool_))
    return int(i), int(j), float(d)


def check_tick(snap, active: np.ndarray, labels: list[str], arena_min, arena_max, safety,
               low_batt_since: np.ndarray, now: float, airborne: bool) -> list[Finding]:
    """Findings for one tick. `active`: drones still part of the flight (not dropped). The
    per-drone tests are one kernel call (station/_kernels.py); only a finding costs Python.

    low_batt_since (N,) is updated in place (time the battery first read below the limit).
    """
    arr = _K.kernel_array
    n = len(active)
    lost, var_bad, outside, low = np.empty((4, n), np.bool_)
    flagged, ci, cj, dmin = _K.safety_kernel(
        arr(snap.pos), arr(snap.age), arr(snap.lost, dtype=np.bool_), arr(snap.var), arr(snap.vbat),
        arr(active, dtype=np.bool_), airborne, float(safety.link_timeout_s),
        float(safety.max_position_variance), arr(arena_min), arr(arena_max), float(safety.min_battery_v),
        float(now), low_batt_since, lost, var_bad, outside, low)
    slow = np.flatnonzero(active & ~snap.lost & link_too_slow(snap, safety)) if airborne else []
    closing = _closing_pair(snap, active & ~lost & ~var_bad, safety) if airborne else None
    if not flagged and not (airborne and dmin < safety.min_separation_m) and not len(slow) \
            and closing is None:
        return []
    return _findings(snap, labels, safety, airborne, lost, var_bad, outside, low, (ci, cj, dmin), slow,
                     closing)


def _closing_pair(snap, ok: np.ndarray, safety):
    """(i, j, d, closing speed, horizon, predicted gap) of the pair that would come closer than
    min_separation_m within safety.separation_horizon_s + its measured one-way link delay at its
    closing speed (`_kernels.closing_pair_kernel`), while it is still at min_separation_m or more
    (closer is the plain finding); None when there is none or the horizon is 0."""
    if safety.separation_horizon_s <= 0.0 or ok.sum() < 2:
        return None
    delay = link_delay(snap)
    if delay is None:
        delay = np.zeros(len(ok))
    arr = _K.kernel_array
    i, j, d, c, h, pred = _K.closing_pair_kernel(arr(snap.pos), arr(snap.vel), arr(delay),
                                                 arr(ok, dtype=np.bool_), float(safety.separation_horizon_s))
    if not (pred < safety.min_separation_m <= d):
        return None
    return int(i), int(j), float(d), float(c), float(h), float(pred)


def link_delay(snap) -> np.ndarray | None:
    """(N,) s: the one-way link delay the limit is checked on: the larger of the window's
    (`Snapshot.delay`, what state ages include) and the last few echoes' (`delay_recent`: a link
    that slowed down in the air shows there 0.2-0.4 s + a round trip after, in the window 3.2 s
    after). None without a measurement."""
    if snap.delay is None:
        return None
    recent = getattr(snap, "delay_recent", None)
    return snap.delay if recent is None else np.maximum(snap.delay, recent)


def link_too_slow(snap, safety) -> np.ndarray:
    """(N,) bool: the measured one-way link delay (`link_delay`) is above max_link_delay_ms (never
    without a measurement). Preflight refuses such a drone; in the air it lands all."""
    delay = link_delay(snap)
    if delay is None:
        return np.zeros(len(snap.pos), dtype=bool)
    return delay * 1000.0 > safety.max_link_delay_ms


def _findings(snap, labels, safety, airborne, lost, var_bad, outside, low, pair, slow,
              closing=None) -> list[Finding]:
    """The findings of what check_tick's kernel flagged, in the table's order."""
    out: list[Finding] = []
    for i in np.flatnonzero(lost):
        why = ("link lost" if snap.lost[i] else
               f"no state for {snap.age[i] * 1000:.0f} ms (link_timeout_s {safety.link_timeout_s:g})")
        out.append(Finding(DROP, f"{labels[i]}: {why}", [int(i)]))
    for i in np.flatnonzero(var_bad):
        out.append(Finding(DROP, f"{labels[i]}: position variance {snap.var[i]:.3g} m^2 above "
                           f"{safety.max_position_variance:g} (Lighthouse lost?)", [int(i)],
                           position_lost=True))
    if not airborne:
        return out
    p = snap.pos
    for i in np.flatnonzero(outside):
        out.append(Finding(LAND_ALL, f"{labels[i]}: geofence breach at "
                           f"({p[i, 0]:.2f}, {p[i, 1]:.2f}, {p[i, 2]:.2f})", [int(i)]))
    i, j, dmin = pair
    if dmin < safety.min_separation_m:
        out.append(Finding(LAND_ALL, f"{labels[i]}-{labels[j]}: separation {dmin:.4f} m below "
                           f"{safety.min_separation_m:g}", [int(i), int(j)], apart=True))
    if closing is not None:
        i, j, d, c, h, pred = closing
        out.append(Finding(LAND_ALL, f"{labels[i]}-{labels[j]}: closing at {c:.2f} m/s, {d:.4f} m "
                           f"apart: {pred:.4f} m in {h:.3f} s (separation_horizon_s "
                           f"{safety.separation_horizon_s:g} + link delay), below "
                           f"{safety.min_separation_m:g}", [int(i), int(j)], apart=True))
    for i in np.flatnonzero(low):
        out.append(Finding(LAND_ALL, f"{labels[i]}: battery {snap.vbat[i]:.2f} V below "
                           f"{safety.min_battery_v:g} V", [int(i)]))
    if len(slow):                     # one land-all for every link slower than the limit
        delay = link_delay(snap)
        worst = max(slow, key=lambda i: delay[i])
        out.append(Finding(LAND_ALL, f"link delay {delay[worst] * 1000.0:.0f} ms on "
                           f"{', '.join(labels[i] for i in slow)} above safety.max_link_delay_ms "
                           f"{safety.max_link_delay_ms:g}", [int(i) for i in slow]))
    return out
