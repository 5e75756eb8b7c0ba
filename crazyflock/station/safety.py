"""Safety, every tick: what is wrong with the swarm right now, and what to do about it.

`check_tick` is pure numpy (testable without radios). It returns findings; the flight loop acts:

| finding                         | action                                                          |
| ------------------------------- | --------------------------------------------------------------- |
| geofence breach (x, y or z max) | land all                                                        |
| pair closer than min separation | land all                                                        |
| non-finite policy output        | land all                                                        |
| low battery (1 s below limit)   | land all                                                        |
| stale state / lost link         | that drone: land it (if reachable), drop it from the policy,    |
|                                 | its last position becomes an obstacle; the others settle, land  |
| position variance too high      | the same, but that drone's motors stop at once by default       |
|                                 | (safety.on_position_lost: stop | land)                          |
| exception in the tick           | land all                                                        |
| SIGINT / SIGTERM                | land all within landing_timeout_s; a second one: emergency stop |

The operator's interrupts arrive as findings too (`operator_findings`), so the mission sees one
list of what is wrong; `crazyflock.station.mission` decides what each finding does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crazyflock.station.shaping import clamp_norm  # noqa: F401 -- its home is shaping

LAND_ALL = "land"          # land every drone now
DROP = "drop"              # drone i is lost/untrusted: obstacle for the others, then land all
INTERRUPT = "interrupt"    # the operator asked to stop (first SIGINT / SIGTERM): land all
ESTOP = "estop"            # the operator insists (second one): emergency stop


@dataclass
class Finding:
    action: str
    reason: str
    drones: list[int] = field(default_factory=list)
    position_lost: bool = False   # DROP because its position estimate is not trusted


def operator_findings(stop_requested: str | None, emergency: bool) -> list[Finding]:
    """The operator's requests as findings: a second interrupt is an emergency stop."""
    if emergency:
        return [Finding(ESTOP, f"second {stop_requested or 'interrupt'}")]
    if stop_requested:
        return [Finding(INTERRUPT, stop_requested)]
    return []


def pair_distances(p: np.ndarray) -> np.ndarray:
    """(N, N) distances with inf on the diagonal."""
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d


def check_tick(snap, active: np.ndarray, labels: list[str], arena_min, arena_max, safety,
               low_batt_since: np.ndarray, now: float, airborne: bool) -> list[Finding]:
    """Findings for one tick. `active`: drones still part of the flight (not dropped).

    low_batt_since (N,) is updated in place (time the battery first read below the limit).
    """
    out: list[Finding] = []
    lost = active & (snap.lost | (snap.age > safety.link_timeout_s) | ~np.isfinite(snap.pos).all(1))
    var_bad = active & ~lost & np.isfinite(snap.var) & (snap.var > safety.max_position_variance)
    for i in np.flatnonzero(lost):
        why = ("link lost" if snap.lost[i] else
               f"no state for {snap.age[i] * 1000:.0f} ms (link_timeout_s {safety.link_timeout_s:g})")
        out.append(Finding(DROP, f"{labels[i]}: {why}", [int(i)]))
    for i in np.flatnonzero(var_bad):
        out.append(Finding(DROP, f"{labels[i]}: position variance {snap.var[i]:.3g} m^2 above "
                           f"{safety.max_position_variance:g} (Lighthouse lost?)", [int(i)],
                           position_lost=True))
    ok = active & ~lost & ~var_bad
    if not airborne:
        return out
    lo, hi = np.asarray(arena_min), np.asarray(arena_max)
    p = snap.pos
    outside = ok & ((p[:, 0] < lo[0]) | (p[:, 0] > hi[0]) | (p[:, 1] < lo[1]) | (p[:, 1] > hi[1])
                    | (p[:, 2] > hi[2]))
    for i in np.flatnonzero(outside):
        out.append(Finding(LAND_ALL, f"{labels[i]}: geofence breach at "
                           f"({p[i, 0]:.2f}, {p[i, 1]:.2f}, {p[i, 2]:.2f})", [int(i)]))
    idx = np.flatnonzero(ok)
    if len(idx) >= 2:
        d = pair_distances(p[idx])
        a, b = np.unravel_index(np.argmin(d), d.shape)
        if d[a, b] < safety.min_separation_m:
            i, j = int(idx[a]), int(idx[b])
            out.append(Finding(LAND_ALL, f"{labels[i]}-{labels[j]}: separation {d[a, b]:.4f} m below "
                               f"{safety.min_separation_m:g}", [i, j]))
    low = ok & np.isfinite(snap.vbat) & (snap.vbat < safety.min_battery_v)
    low_batt_since[~low] = np.inf
    low_batt_since[low] = np.minimum(low_batt_since[low], now)
    for i in np.flatnonzero(low & (now - low_batt_since >= 1.0)):
        out.append(Finding(LAND_ALL, f"{labels[i]}: battery {snap.vbat[i]:.2f} V below "
                           f"{safety.min_battery_v:g} V", [int(i)]))
    return out
