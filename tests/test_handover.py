"""Commands as hand-overs (station/handover.py): the mission driven with hand-made snapshots in
which packets were lost -- a land or a motors-off is re-sent until the drone's own telemetry
confirms it, given up after its bound, and only confirmed drones count as down."""

from __future__ import annotations

import numpy as np

from crazyflock.station import handover as ho
from crazyflock.station import mission as mi
from crazyflock.station import safety as sf
from test_mission import ALT, flying, snap, texts  # noqa: E402 -- tests/ is on sys.path

HL = ho.HL_ACTIVE | ho.IS_ARMED | ho.IS_FLYING
STREAM = ho.IS_ARMED | ho.IS_FLYING        # flying on streamed setpoints: the planner not in charge
MOTORS = 4 * 36000.0


def tele(z, sup, motors=MOTORS, age=0.005, status_age=0.05, **kw):
    """A snapshot with telemetry: supervisor bits per drone (fresh as the state, `age` s old) and
    the motors' sum (from a status sample `status_age` s old)."""
    n = 3
    return snap(z, sup=np.asarray(sup, dtype=np.int64), sup_age=np.full(n, age),
                motors=np.broadcast_to(np.asarray(motors, float), (n,)).copy(),
                status_age=np.full(n, status_age), age=np.full(n, age), **kw)


def landing(m, t):
    """Interrupt at t: the land goes out to every drone; returns the commands."""
    c = m.step(tele(ALT, [STREAM] * 3), sf.operator_findings("SIGINT", False), t)
    assert c.land == [0, 1, 2]
    return c


def test_a_lost_land_is_resent_until_the_planner_takes_over():
    m, t = flying()
    landing(m, t)
    # 0.1 s later: a and c report the planner in charge; b's land was lost
    c = m.step(tele(ALT - 0.01, [HL, STREAM, HL]), [], t + 0.1)
    assert c.land == [] and m.ho_land.confirmed.tolist() == [True, False, True]
    c = m.step(tele(ALT - 0.02, [HL, STREAM, HL]), [], t + 0.2)
    assert c.land == []                                   # not yet retry_s
    c = m.step(tele(ALT - 0.03, [HL, STREAM, HL]), [], t + mi.LAND_RETRY_S)
    assert c.land == [1] and "b: landing not confirmed by its telemetry: land re-sent" in texts(c)
    c = m.step(tele(ALT - 0.04, [HL, STREAM, HL]), [], t + 2 * mi.LAND_RETRY_S)
    assert c.land == [1] and "re-sent" not in texts(c)    # the event once, the re-sends go on
    c = m.step(tele(ALT - 0.05, [HL, HL, HL]), [], t + 2 * mi.LAND_RETRY_S + 0.01)
    assert m.ho_land.confirmed.all() and m.ho_land.resent == 2
    c = m.step(tele(ALT - 0.06, [HL, HL, HL]), [], t + 5 * mi.LAND_RETRY_S)
    assert c.land == []


def test_telemetry_older_than_the_send_confirms_nothing():
    m, t = flying()
    landing(m, t)
    # the last bits and states arrived 0.1 s before the land was sent (a downlink gap)
    c = m.step(tele(ALT - 0.2, [HL] * 3, age=0.2), [], t + 0.1)
    assert not m.ho_land.confirmed.any()
    c = m.step(tele(ALT - 0.2, [HL] * 3, age=0.1 + mi.LAND_RETRY_S), [], t + mi.LAND_RETRY_S)
    assert c.land == [0, 1, 2]


def test_a_land_never_confirmed_is_given_up_and_the_timeout_stops_it():
    m, t = flying()
    landing(m, t)
    k, tt = 0, t
    while tt < t + m.plan.landing_timeout_s - 0.05:
        tt = t + 0.05 * (k + 1)
        k += 1
        z = np.array([0.0, ALT, 0.0])                # b hovers on: its land never arrives
        s = tele(0.0, [ho.IS_ARMED, STREAM, ho.IS_ARMED], motors=[0.0, MOTORS, 0.0])
        s.pos[:, 2] = z
        c = m.step(s, [], tt)
    assert m.ho_land.tries.tolist()[1] >= 10 and not m.ho_land.given_up.any()   # re-sent all along
    c = m.step(s, [], t + m.plan.landing_timeout_s + 0.01)
    assert m.ho_land.given_up.tolist() == [False, True, False]
    assert c.estop == [1] and "landing never confirmed" in texts(c) and "landing timeout" in texts(c)
    assert m.stopped_in_air == [1] and m.stopped_in_air_at[1][2] == ALT
    assert m.down.tolist() == [True, False, True]


def test_motors_off_is_resent_until_the_motors_report_zero():
    m, t = flying()
    landing(m, t)
    m.step(tele(ALT - 0.1, [HL] * 3), [], t + 0.05)
    ground = [ho.IS_ARMED] * 3
    m.step(tele(0.0, ground), [], t + 0.3)             # at rest from here: REST_HOLD_S later, down
    m.step(tele(0.0, ground), [], t + 0.5)
    assert m.landed.all()
    c = m.step(tele(0.0, ground), [], t + m.land_wait + 0.01)     # land_s later: motors off
    assert c.stop == [0, 1, 2] and not c.done
    ts = t + m.land_wait + 0.01
    # a and b report motors 0 in status samples after the stop; c's stop was lost
    c = m.step(tele(0.0, ground, motors=[0.0, 0.0, MOTORS], status_age=0.01), [], ts + 0.1)
    assert not c.done and m.ho_off.confirmed.tolist() == [True, True, False]
    c = m.step(tele(0.0, ground, motors=[0.0, 0.0, MOTORS], status_age=0.01), [], ts + mi.OFF_RETRY_S)
    assert c.stop == [2] and "c: motors off not confirmed" in texts(c)
    m.step(tele(0.0, ground, motors=0.0, status_age=0.01), [], ts + mi.OFF_RETRY_S + 0.1)
    c = m.step(tele(0.0, ground, motors=0.0, status_age=0.01), [], ts + mi.OFF_RETRY_S + 0.11)
    assert c.done and m.down.all()


def test_motors_off_never_confirmed_is_given_up_and_not_counted_down():
    m, t = flying()
    landing(m, t)
    m.step(tele(ALT - 0.1, [HL] * 3), [], t + 0.05)
    m.step(tele(0.0, [ho.IS_ARMED] * 3), [], t + 0.5)
    ts = t + m.land_wait + 0.01
    m.step(tele(0.0, [ho.IS_ARMED] * 3), [], ts)
    spin = [0.0, 0.0, MOTORS]
    tt, c = ts, None
    while tt < ts + mi.OFF_GIVE_UP_S + 0.1 and not (c and c.done):
        tt += 0.05
        c = m.step(tele(0.0, [ho.IS_ARMED] * 3, motors=spin, status_age=0.01), [], tt)
    assert c.done and m.ho_off.given_up.tolist() == [False, False, True]
    assert m.down.tolist() == [True, True, False]


def test_a_fall_is_not_a_landing():
    m, t = flying()
    landing(m, t)
    m.step(tele(ALT - 0.1, [HL] * 3), [], t + 0.05)
    falling = tele(0.3, [HL] * 3)
    falling.vel[1, 2] = -2.9                        # b drops (as a drone whose motors were cut)
    m.step(falling, [], t + 0.2)
    assert list(m.fell) == [1]
    m.step(tele(0.0, [ho.IS_ARMED] * 3, motors=0.0), [], t + 0.6)
    m.step(tele(0.0, [ho.IS_ARMED] * 3, motors=0.0), [], t + m.land_wait + 0.01)
    m.step(tele(0.0, [ho.IS_ARMED] * 3, motors=0.0, status_age=0.001), [], t + m.land_wait + 0.1)
    c = m.step(tele(0.0, [ho.IS_ARMED] * 3, motors=0.0, status_age=0.001), [], t + m.land_wait + 0.11)
    assert c.done and m.landed.all() and m.down.tolist() == [True, False, True]


def _gap_then(m, t, z_back):
    """In the landing, b's log data stops for 0.4 s (lost on a congested radio: its last state
    only ages) while a and c come down at a landing's pace; then b's states resume at z_back."""
    m.step(tele(ALT - 0.05, [HL] * 3), [], t + 0.05)         # b's last sample before the gap
    for k in range(1, 9):
        g = tele(ALT - 0.05 - 0.02 * k, [HL] * 3)
        g.pos[1, 2], g.age[1] = ALT - 0.05, 0.005 + 0.05 * k
        m.step(g, [], t + 0.05 + 0.05 * k)
    back = tele(ALT - 0.25, [HL] * 3)
    back.pos[1, 2] = z_back
    m.step(back, [], t + 0.5)


def test_a_fall_hidden_in_a_telemetry_gap_is_not_a_landing():
    """No sample shows b falling, but it came down 0.45 m in the 0.4 s its states were missing,
    faster than any planned landing (2.5 x altitude / land_s): it fell in the gap, and on the
    floor it is fallen, never landed (airtime at e24c6a4 read such a pair as landed)."""
    m, t = flying()
    landing(m, t)
    _gap_then(m, t, 0.0)
    assert list(m.fell) == [1] and m.fell[1][2] == ALT - 0.05     # where it was last seen
    for dt in (0.6, m.land_wait + 0.01, m.land_wait + 0.1, m.land_wait + 0.11):
        c = m.step(tele(0.0, [ho.IS_ARMED] * 3, motors=0.0, status_age=0.001), [], t + dt)
    assert c.done and m.landed.all() and m.down.tolist() == [True, False, True]


def test_a_telemetry_gap_in_a_landing_at_its_pace_is_no_fall():
    """The same gap, b back 0.2 m lower: a landing's pace (0.5 m/s, below its 0.625 m/s bound): no
    fall; and a gap that ends a landing's last cut (from below 0.15 m to the floor) is none."""
    m, t = flying()
    landing(m, t)
    _gap_then(m, t, ALT - 0.25)
    assert m.fell == {}
    m, t = flying()
    landing(m, t)
    m.step(tele(0.12, [HL] * 3), [], t + 1.5)
    g = tele(0.0, [HL] * 3)
    m.step(g, [], t + 1.6)                                     # 0.12 m in 0.1 s, from below 0.15 m
    assert m.fell == {}


def test_a_drone_the_planner_already_flies_confirms_by_descending():
    """Interrupted during a takeoff trajectory, the planner flies it already: bit 8 says nothing
    about the land, the descent does."""
    m = mi.Mission(3, ["a", "b", "c"], flying()[0].plan)
    m.start(0.0)
    m.step(tele(0.0, [HL] * 3), [], 0.01)
    c = m.step(tele(0.3, [HL] * 3), sf.operator_findings("SIGTERM", False), 0.5)
    assert c.land == [0, 1, 2]
    s = tele(0.3, [HL] * 3)
    s.pos[0, 2] = 0.25                              # a comes down; b and c climb on (land lost)
    m.step(s, [], 0.6)
    assert m.ho_land.confirmed.tolist() == [True, False, False]
    c = m.step(s, [], 0.5 + mi.LAND_RETRY_S)
    assert c.land == []                 # the planner flies them on: re-sent after land_s / 2
    c = m.step(s, [], 0.5 + m.plan.land_s / 2)
    assert c.land == [1, 2] and c.hold == []


def test_ticks_without_telemetry_keep_the_old_behaviour():
    """A firmware that logs no supervisor bits nor motors (hand-made snapshots): the land is
    confirmed by the descent, the stop is trusted."""
    m, t = flying()
    m.step(snap(ALT), sf.operator_findings("SIGINT", False), t)
    c = m.step(snap(ALT), [], t + mi.LAND_RETRY_S)
    assert c.land == [0, 1, 2]                       # no descent yet: re-sent
    m.step(snap(0.0), [], t + 0.6)
    c = m.step(snap(0.0), [], t + m.land_wait + 0.01)
    assert c.stop == []                              # land_s after its last (re-sent) land, not the first
    c = m.step(snap(0.0), [], t + mi.LAND_RETRY_S + m.land_wait)
    assert c.stop == [0, 1, 2] and c.done and m.down.all()


def test_handover_bookkeeping():
    h = ho.Handover(2, "x", retry_s=0.25, give_up_s=1.0)
    h.send([0, 1], 0.0)
    again, late = h.update(np.array([True, False]), 0.1)
    assert again.tolist() == [] and late.tolist() == []
    again, late = h.update(np.array([False, False]), 0.25)
    assert again.tolist() == [1] and h.tries.tolist() == [1, 2]
    again, late = h.update(np.array([False, False]), 1.0)
    assert late.tolist() == [1] and h.given_up.tolist() == [False, True] and not h.pending.any()


def test_a_lost_takeoff_trajectory_start_is_resent_for_a_bounded_time():
    from crazyflock.station.mission import Choreo

    m = mi.Mission(3, ["a", "b", "c"], flying()[0].plan)
    m.plan = mi.Plan(**{**m.plan.__dict__, "takeoff_traj": Choreo("up", 1, 2.0)})
    c = m.start(0.0)
    assert c.takeoff_traj == [0, 1, 2]
    ground = [ho.IS_ARMED] * 3
    m.step(tele(0.0, [HL, ho.IS_ARMED, HL]), [], 0.1)          # b's start was lost
    c = m.step(tele(0.0, [HL, ho.IS_ARMED, HL]), [], mi.LAND_RETRY_S)
    assert c.takeoff_traj == [1] and "b: takeoff trajectory not confirmed" in texts(c)
    for k in range(2, 8):                                     # never confirms: bounded
        c = m.step(tele(0.0, [HL] + ground[1:2] + [HL]), [], k * mi.LAND_RETRY_S)
    assert c.takeoff_traj == [] and m.ho_up.given_up.tolist() == [False, True, False]
    assert m.ho_up.tries[1] == 1 + round(mi.TAKEOFF_GIVE_UP_S_HO / mi.LAND_RETRY_S) - 1
