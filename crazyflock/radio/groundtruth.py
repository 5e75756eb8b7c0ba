"""What the mock knows that the station doesn't: each drone's true state after a flight (where it
is, its motors, whether it crashed, whether it touched another one), and the watch of the truth
tick by tick while a lockstep flight runs.

For tests and tools only (tests/groundtruth.py and the flight tests judge on it,
tools/flight_truth.py prints it): the flight code never reads the truth, it flies on what the
drones report. Ground truth is read through `MockRadio.true_state` (one drone's dict: pos, vel,
motors_on, armed, crashed, tumbled, est_pos, ...) and, per tick, the fleet's arrays (`radio.f`).
"""

from __future__ import annotations

import numpy as np

DOWN_Z = 0.05            # m: a drone whose true height is below this is on the floor
SETTLE_TICKS = 300       # 3 simulated s at the mock's 10 ms tick: the firmware's 2 s watchdog acts
SETTLE_LEAST = 50        # ticks: what the station sent last (deferred or delayed) is acted on


def true_states(radio, uris) -> list[dict]:
    """Ground truth of each drone of `uris`, in their order (MockRadio.true_state)."""
    return [radio.true_state(u) for u in uris]


def touched(truth) -> list[int]:
    """Drones that touched another one in flight (ground truth: a propeller contact tumbles both,
    and the mock keeps `tumbled` until a reboot)."""
    return [i for i, st in enumerate(truth) if st["tumbled"]]


def down(st: dict, early: bool) -> bool:
    """One drone on the ground with its motors off (and, for a flight interrupted before takeoff
    when `early`, disarmed)."""
    return not st["motors_on"] and st["pos"][2] < DOWN_Z and not (early and st["armed"])


def settle_on_the_ground(radio, uris, early: bool, ticks: int = SETTLE_TICKS,
                         least: int = SETTLE_LEAST) -> list[dict]:
    """Step a lockstep mock (links closed) at least `least` ticks (what the station sent last,
    deferred or delayed, is handled and acted on) and then until every drone is `down`, at most
    `ticks` (3 simulated s: the firmware's 2 s watchdog acts); returns the ground truth then. A
    drone that is down then stays down: nothing commands it once its link is closed."""
    for k in range(ticks):
        if k >= least:
            truth = true_states(radio, uris)
            if all(down(st, early) for st in truth):
                return truth
        radio.step()
    return true_states(radio, uris)


def min_airborne_separation(p: np.ndarray, air: np.ndarray) -> float:
    """Smallest true distance between two drones, at least one of them in the air (inf: none)."""
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    d[~(air[:, None] | air[None, :])] = np.inf
    return float(d.min())


class Watch:
    """A lockstep clock hook (`LockstepClock.hooks`) that follows the truth after every simulated
    tick: the smallest true distance between two drones while either is in the air (`dmin`, at
    `t_dmin`), each drone's largest gap between its estimate and its true position in the air
    (`est_gap`), and when each drone first tumbled (`t_tumble`: a contact)."""

    AIR_Z = 0.02          # m: a drone with its motors off is in the air above this

    def __init__(self, radio):
        self.f = radio.f
        self.dmin, self.t_dmin = np.inf, None
        self.est_gap = np.zeros(len(radio.drones))
        self.t_tumble: dict[int, float] = {}
        self.ticks: list[tuple[float, float]] = []    # (t, that tick's least airborne separation)

    def __call__(self, now: float) -> None:
        f = self.f
        air = f.motors | (f.p[:, 2] > self.AIR_Z)
        d = min_airborne_separation(f.p, air)
        self.ticks.append((now, d))
        if d < self.dmin:
            self.dmin, self.t_dmin = d, now
        self.est_gap = np.maximum(self.est_gap, np.where(air, np.linalg.norm(f.est_p - f.p, axis=1), 0))
        for i in np.flatnonzero(f.tumbled):
            self.t_tumble.setdefault(int(i), now)

    def least_between(self, edges: list[float]) -> list[float]:
        """The least separation of the ticks in each [edges[k], edges[k + 1]) (inf: none)."""
        out = []
        for a, b in zip(edges[:-1], edges[1:]):
            ds = [d for t, d in self.ticks if a <= t < b]
            out.append(min(ds) if ds else float("inf"))
        return out
