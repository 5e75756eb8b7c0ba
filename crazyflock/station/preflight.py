"""Preflight: every drone checked on the ground before arming, and arming itself.

Per drone: CRTP protocol, Lighthouse deck, estimator reset and convergence, fresh states,
battery, base stations, position variance, position (arena, obstacles, its start, the others),
supervisor can arm. Every wait goes through the flight's clock (so a lockstep dry run advances
the mock while it waits); `ground_problems` is pure and unit-tested.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from crazyflock.station import safety as sf

VAR_SAMPLE_S = 0.5       # estimator convergence: variance samples this far apart (as cflib's
VAR_WINDOW = 10          # reset_estimator: 10 samples 0.5 s apart spread by less than
VAR_SPREAD = 0.001       # 0.001 m^2 on x and y)
FRESH_S = 0.3            # after the reset: a few fresh samples before the checks, the link
DELAY_POLL_S = 0.01      # read every DELAY_POLL_S meanwhile: the link delay's echoes (two in
#                          FRESH_S) are answered at tick resolution (lockstep stamps them when read)
ARM_POLL_S = 0.15
ARM_TIMEOUT_S = 3.0


class PreflightError(Exception):
    """Preflight found problems: `.problems`, one line each; nothing flew."""

    def __init__(self, what: str, problems: list[str]):
        super().__init__(what)
        self.problems = list(problems)


def ground_problems(snap, flight, safety) -> list[str]:
    """What is wrong with the swarm on the ground (one line per problem)."""
    s, labels = safety, flight.labels
    problems = []
    lo, hi = np.array(flight.spec.arena.min), np.array(flight.spec.arena.max)
    batt_min = s.min_battery_v + 0.3
    slow, delay = sf.link_too_slow(snap, s), sf.link_delay(snap)
    for i, lab in enumerate(labels):
        p = snap.pos[i]
        if snap.vbat[i] < batt_min:
            problems.append(f"{lab}: battery {snap.vbat[i]:.2f} V on the ground, need >= "
                            f"{batt_min:.2f} V (safety.min_battery_v + 0.3)")
        if snap.bs_active[i] >= 0 and snap.bs_active[i] < s.min_base_stations:
            problems.append(f"{lab}: sees {snap.bs_active[i]} Lighthouse base stations, need "
                            f">= {s.min_base_stations}")
        if snap.var[i] > s.max_position_variance:
            problems.append(f"{lab}: position variance {snap.var[i]:.3g} m^2 above "
                            f"{s.max_position_variance:g}")
        if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]):
            problems.append(f"{lab}: at ({p[0]:.2f}, {p[1]:.2f}), outside the arena")
        for k, o in enumerate(flight.obstacles):
            if math.dist(p[:2], o[:2]) < o[2] + s.min_separation_m / 2:
                problems.append(f"{lab}: at ({p[0]:.2f}, {p[1]:.2f}), too close to obstacles[{k}]")
        if slow[i]:
            problems.append(f"{lab}: one-way link delay {delay[i] * 1000.0:.0f} ms (half the "
                            f"least echo round trip) above safety.max_link_delay_ms "
                            f"{s.max_link_delay_ms:g}")
        dstart = math.dist(p[:2], flight.starts[i])
        if dstart > s.start_tolerance_m:
            problems.append(f"{lab}: at ({p[0]:.2f}, {p[1]:.2f}), {dstart:.2f} m from its start "
                            f"({flight.starts[i][0]:g}, {flight.starts[i][1]:g}); wrong drone "
                            f"or wrong place? (safety.start_tolerance_m {s.start_tolerance_m:g})")
    d = sf.pair_distances(snap.pos)
    for i in range(len(labels)):
        for j in range(i):
            if d[i, j] < s.min_separation_m:
                problems.append(f"{labels[i]}-{labels[j]}: {d[i, j]:.3f} m apart, "
                                f"below safety.min_separation_m {s.min_separation_m:g}")
    return problems


def supervisor_problems(link, labels) -> list[str]:
    problems = []
    for i, lab in enumerate(labels):
        bits = link.supervisor_bits(i)
        if bits < 0:
            problems.append(f"{lab}: no supervisor state (neither the supervisor port nor "
                            "supervisor.info answered)")
            continue
        states = link.scf[link.uris[i]].cf.supervisor.decode_bitfield(bits)
        bad = [st for st in ("Is locked", "Is tumbled", "Is crashed", "Is armed") if st in states]
        if bad or "Can be armed" not in states:
            problems.append(f"{lab}: supervisor says it cannot be armed (state: "
                            f"{', '.join(states) or 'none'}); restart the drone")
    return problems


def check_firmware(scf, i) -> None:
    """One drone (in link.parallel): protocol version and Lighthouse deck."""
    cf = scf.cf
    proto = cf.platform.get_protocol_version()
    if proto < 7:
        raise RuntimeError(f"firmware too old: CRTP protocol {proto}, need >= 7 "
                           "(supervisor state); update the Crazyflie firmware")
    el = cf.param.toc.get_element_by_complete_name("deck.bcLighthouse4")
    if el is None or str(cf.param.get_value("deck.bcLighthouse4")) not in ("1",):
        raise RuntimeError("no Lighthouse deck detected (deck.bcLighthouse4 != 1)")


def set_param_acked(cf, name: str, value, timeout: float = 3.0) -> None:
    """cflib's Param.set_value, waiting for the firmware's acknowledgement."""
    group, pname = name.split(".")
    done = threading.Event()

    def cb(_name, _value):
        done.set()
    cf.param.add_update_callback(group=group, name=pname, cb=cb)
    try:
        cf.param.set_value(name, value)
        if not done.wait(timeout):
            raise TimeoutError(f"{name} write not acknowledged within {timeout:g} s")
    finally:
        cf.param.remove_update_callback(group=group, name=pname, cb=cb)


def reset_estimators(link, clock, timeout_s: float, stop) -> list[int]:
    """Reset every Kalman estimator, then wait (on the clock) until each has converged: the last
    VAR_WINDOW position-variance samples, VAR_SAMPLE_S apart, spread by < VAR_SPREAD (cflib's
    reset_estimator criterion, from the status log block). Returns the drones that did not."""
    errs = link.parallel(lambda scf, i: set_param_acked(scf.cf, "kalman.resetEstimation", "1"))
    if errs:
        return [link.idx[u] for u in errs]
    clock.sleep(0.1)
    errs = link.parallel(lambda scf, i: set_param_acked(scf.cf, "kalman.resetEstimation", "0"))
    if errs:
        return [link.idx[u] for u in errs]
    hist = np.full((VAR_WINDOW, link.n), 1000.0)
    end = clock.now() + timeout_s
    while clock.now() < end and not stop():
        clock.sleep(VAR_SAMPLE_S)
        hist = np.vstack([hist[1:], link.snapshot().var[None, :]])
        spread = hist.max(0) - hist.min(0)        # NaN (no sample yet) never converges
        if (np.isfinite(hist).all(0) & (spread < VAR_SPREAD)).all():
            return []
    spread = hist.max(0) - hist.min(0)
    return [int(i) for i in np.flatnonzero(~(np.isfinite(hist).all(0) & (spread < VAR_SPREAD)))]


def measure_delay(link, clock, stop) -> None:
    """Read the link every DELAY_POLL_S for FRESH_S: the round-trip probes each snapshot sends
    are answered and timed as in flight, so the ground checks see the one-way delay the flight
    will (`ground_problems`, max_link_delay_ms)."""
    end = clock.now() + FRESH_S
    while clock.now() < end and not stop():
        link.snapshot()
        clock.sleep(DELAY_POLL_S)


def wait_states(link, clock, timeout: float, stop) -> bool:
    """Until every drone has sent a state and a status packet (on the clock)."""
    end = clock.now() + timeout
    while clock.now() < end and not stop():
        s = link.snapshot()
        if np.isfinite(s.age).all() and np.isfinite(s.vbat).all():
            return True
        clock.sleep(0.02)
    return False


def arm(link, fleet, clock, stop) -> list[int]:
    """Arming request to every drone until its supervisor says armed and can fly. Returns the
    drones that did not within ARM_TIMEOUT_S."""
    from cflib.crazyflie.supervisor import BIT_CAN_FLY, BIT_IS_ARMED

    todo = list(range(link.n))
    fleet.arm(todo)
    end = clock.now() + ARM_TIMEOUT_S
    while todo and not stop():
        clock.sleep(ARM_POLL_S)
        bits = link.supervisor_states(todo, fresh=True)
        todo = [i for i, b in zip(todo, bits)
                if not (b > 0 and b >> BIT_IS_ARMED & 1 and b >> BIT_CAN_FLY & 1)]
        if not todo or clock.now() > end:
            break
        fleet.arm(todo)
    return todo


def disarm(link, fleet, clock, idx) -> list[int]:
    """Disarming request to drones idx until each supervisor says not armed (re-sent every
    ARM_POLL_S, at most ARM_TIMEOUT_S): a confirmed hand-over, as arming is. Returns those whose
    supervisor never said so (or never answered)."""
    from cflib.crazyflie.supervisor import BIT_IS_ARMED

    todo = [int(i) for i in idx]
    if not todo:
        return []
    fleet.disarm(todo)
    end = clock.now() + ARM_TIMEOUT_S
    while todo:
        clock.sleep(ARM_POLL_S)
        bits = link.supervisor_states(todo, fresh=True)
        todo = [i for i, b in zip(todo, bits) if not (b > 0 and not b >> BIT_IS_ARMED & 1)]
        if not todo or clock.now() > end:
            break
        fleet.disarm(todo)
    return todo


def upload_trajectories(link, fleet, flight) -> dict:
    """The flight's takeoff / landing trajectories into every drone's trajectory memory (in
    parallel, one thread per drone); {uri: exception} for those that failed."""
    if not flight.uploads:
        return {}
    return link.parallel(lambda scf, i: fleet.upload(i, flight.uploads), timeout=30.0)


def base_stations(cf, timeout: float = 3.0) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The valid Lighthouse base-station geometries a drone holds, read through cflib's
    LighthouseMemHelper (read-only): [(channel, origin (3,), rotation (3, 3))]. For the preflight
    view only (the estimator already uses them); raises if the drone has no Lighthouse memory or
    the read does not finish within `timeout` s (wall clock: a memory read, as a param write)."""
    from cflib.crazyflie.mem import LighthouseMemHelper

    done, got = threading.Event(), {}

    def cb(geos):
        got.update(geos)
        done.set()
    LighthouseMemHelper(cf).read_all_geos(cb)
    if not done.wait(timeout):
        raise TimeoutError(f"Lighthouse geometry read not finished within {timeout:g} s")
    return [(int(ch), np.array(g.origin, float), np.array(g.rotation_matrix, float))
            for ch, g in sorted(got.items()) if g.valid]
