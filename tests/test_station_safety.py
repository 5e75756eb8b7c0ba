"""The per-tick safety checks (pure numpy): what each finding is and which action it asks for."""

from __future__ import annotations

import numpy as np
import pytest

from crazyflock.station import safety as sf
from crazyflock.station.config import Safety
from crazyflock.station.link import Snapshot, radio_budget

LABELS = ["a", "b", "c"]
LO, HI = (-1.0, -1.0, 0.0), (1.0, 1.0, 1.5)


def snap(pos=None, **kw):
    pos = np.array([[0.0, 0.0, 0.5], [0.5, 0.0, 0.5], [-0.5, 0.0, 0.5]]) if pos is None else pos
    base = dict(pos=pos, vel=np.zeros((3, 3)), age=np.full(3, 0.01), vbat=np.full(3, 4.0),
                var=np.full(3, 1e-5), bs_active=np.full(3, 2), lq=np.full(3, 100.0),
                lost=np.zeros(3, bool))
    base.update(kw)
    return Snapshot(**base)


def check(s, active=None, since=None, now=0.0, airborne=True, **safety):
    return sf.check_tick(s, np.ones(3, bool) if active is None else active, LABELS, LO, HI,
                         Safety(**safety), np.full(3, np.inf) if since is None else since, now,
                         airborne)


def test_all_good():
    assert check(snap()) == []


def test_geofence_breach_lands_all():
    s = snap()
    s.pos[1, 0] = 1.2
    (f,) = check(s)
    assert f.action == sf.LAND_ALL and f.drones == [1] and "geofence breach" in f.reason
    s = snap()
    s.pos[2, 2] = 1.6                      # above the ceiling
    assert check(s)[0].action == sf.LAND_ALL


def test_separation_below_limit_lands_all():
    s = snap()
    s.pos[1, :2] = [0.1, 0.0]
    (f,) = check(s, min_separation_m=0.15)
    assert f.action == sf.LAND_ALL and sorted(f.drones) == [0, 1] and "separation 0.1000" in f.reason


def _closing_pair(speed):
    """a and b 0.30 m apart on x, each moving at speed / 2 towards the other (speed < 0: apart);
    c far off."""
    pos = np.array([[0.0, 0.0, 0.5], [0.3, 0.0, 0.5], [-0.8, 0.0, 0.5]])
    vel = np.zeros((3, 3))
    vel[0, 0], vel[1, 0] = speed / 2, -speed / 2
    return pos, vel


def test_separation_horizon_finds_a_closing_pair_before_the_limit():
    pos, vel = _closing_pair(2.0)
    s = snap(pos, vel=vel, delay=np.full(3, 0.02))
    assert check(s, min_separation_m=0.15) == []            # distance only: 0.30 m is no finding
    (f,) = check(s, min_separation_m=0.15, separation_horizon_s=0.1)   # 0.30 - 2 * 0.12 = 0.06
    assert f.action == sf.LAND_ALL and f.apart and f.drones == [0, 1]
    assert "a-b: closing at 2.00 m/s, 0.3000 m apart: 0.0600 m in 0.120 s" in f.reason
    # the same pair one tick later at the plain limit: that finding, not the horizon's twice
    pos[1, 0] = 0.1
    s = snap(pos, vel=vel)
    (f,) = check(s, min_separation_m=0.15, separation_horizon_s=0.1)
    assert "separation 0.1000 m below 0.15" in f.reason


def test_separation_horizon_ignores_a_pair_moving_apart_or_too_slow():
    pos, vel = _closing_pair(-2.0)                           # same distance, moving apart
    assert check(snap(pos, vel=vel, delay=np.full(3, 0.02)), min_separation_m=0.15,
                 separation_horizon_s=0.1) == []
    pos, vel = _closing_pair(1.0)                            # 0.30 - 1.0 * 0.12 = 0.18 > 0.15
    assert check(snap(pos, vel=vel, delay=np.full(3, 0.02)), min_separation_m=0.15,
                 separation_horizon_s=0.1) == []
    pos, vel = _closing_pair(2.0)                            # no link delay measured: h = 0.1 s
    (f,) = check(snap(pos, vel=vel), min_separation_m=0.15, separation_horizon_s=0.1)
    assert "0.1000 m in 0.100 s" in f.reason


def test_separation_horizon_is_validated():
    with pytest.raises(ValueError):
        Safety(separation_horizon_s=-0.1)
    assert Safety().separation_horizon_s == 0.0


def test_stale_lost_and_untrusted_drones_are_dropped():
    s = snap(age=np.array([0.01, 0.5, 0.01]))
    (f,) = check(s, link_timeout_s=0.3)
    assert f.action == sf.DROP and f.drones == [1] and "no state for 500 ms" in f.reason
    s = snap(lost=np.array([False, False, True]))
    assert [(f.action, f.drones) for f in check(s)] == [(sf.DROP, [2])]
    s = snap(var=np.array([1e-5, 1e-5, 0.5]))
    assert [(f.action, f.drones) for f in check(s)] == [(sf.DROP, [2])]
    # already dropped drones are not reported again and do not count for separation
    s = snap(lost=np.array([False, False, True]))
    s.pos[2, :2] = [0.05, 0.0]
    assert check(s, active=np.array([True, True, False])) == []


def test_low_battery_must_last_one_second():
    s = snap(vbat=np.array([4.0, 3.2, 4.0]))
    since = np.full(3, np.inf)
    assert check(s, since=since, now=10.0) == []
    assert check(s, since=since, now=10.5) == []
    (f,) = check(s, since=since, now=11.1)
    assert f.action == sf.LAND_ALL and f.drones == [1] and "battery 3.20 V" in f.reason


def test_a_link_slower_than_the_limit_lands_all_in_the_air():
    s = snap(delay=np.array([0.005, 0.045, 0.031]))
    (f,) = check(s, max_link_delay_ms=30.0)
    assert f.action == sf.LAND_ALL and f.drones == [1, 2], f
    assert f.reason == "link delay 45 ms on b, c above safety.max_link_delay_ms 30"
    assert check(s, max_link_delay_ms=50.0) == []
    assert check(s, airborne=False) == []                    # on the ground: preflight's job
    assert check(s, active=np.array([True, False, False])) == []   # dropped: not the flock's
    assert check(snap(), max_link_delay_ms=1.0) == []        # no measurement (delay None)


def test_the_limit_is_checked_on_the_recent_echoes_too():
    """A link that slowed down: the window's least (delay) still says 5 ms, the last
    PROBE_RECENT echoes (delay_recent) 60 ms: the larger is checked and named."""
    s = snap(delay=np.array([0.005, 0.005, 0.005]), delay_recent=np.array([0.005, 0.060, 0.006]))
    (f,) = check(s, max_link_delay_ms=30.0)
    assert f.action == sf.LAND_ALL and f.drones == [1], f
    assert f.reason == "link delay 60 ms on b above safety.max_link_delay_ms 30"
    assert sf.link_delay(s).tolist() == [0.005, 0.060, 0.006]
    assert check(snap(delay=np.full(3, 0.004), delay_recent=None), max_link_delay_ms=30.0) == []


def test_preflight_refuses_a_link_slower_than_the_limit():
    from types import SimpleNamespace

    from crazyflock.station.preflight import ground_problems
    flight = SimpleNamespace(labels=LABELS, starts=[(0.0, 0.0), (0.5, 0.0), (-0.5, 0.0)],
                             obstacles=[], spec=SimpleNamespace(arena=SimpleNamespace(min=LO, max=HI)))
    s = snap(delay=np.array([0.005, 0.040, 0.030]))
    assert ground_problems(s, flight, Safety(max_link_delay_ms=30.0)) == [
        "b: one-way link delay 40 ms (half the least echo round trip) above "
        "safety.max_link_delay_ms 30"]
    assert ground_problems(s, flight, Safety(max_link_delay_ms=45.0)) == []


def test_on_the_ground_only_link_checks():
    s = snap()
    s.pos[1, 0] = 5.0
    assert check(s, airborne=False) == []


def test_clamp_norm():
    x = sf.clamp_norm(np.array([[3.0, 4.0], [0.3, 0.4]]), 1.0)
    assert np.allclose(x, [[0.6, 0.8], [0.3, 0.4]])


def test_radio_budget_per_dongle():
    uris = [f"radio://0/80/2M/E7E7E7E70{i}" for i in range(1, 7)] + ["radio://1/40/2M/E7E7E7E707",
                                                                      "udp://127.0.0.1:19850"]
    b = radio_budget(uris, 100.0)
    assert [(r["radio"], r["drones"], r["packets_per_s"]) for r in b] == [(0, 6, 660.0), (1, 1, 110.0)]


def test_operator_findings():
    assert sf.operator_findings(None, False) == []
    (f,) = sf.operator_findings("SIGINT", False)
    assert f.action == sf.INTERRUPT and f.reason == "SIGINT"
    (f,) = sf.operator_findings("SIGTERM", True)
    assert f.action == sf.ESTOP and f.reason == "second SIGTERM"


def test_recorder_counts_the_landings_contacts_apart(tmp_path):
    """The landing's ticks (motors on) keep their own closest pair, named, and their contacts are
    collisions too: a pair still closing as the landing starts touched below the airborne dmin
    while summary.json said collisions 0."""
    from crazyflock.station.clock import RealClock
    from crazyflock.station.recorder import Recorder

    rec = Recorder(tmp_path, RealClock(), out=lambda s: None)
    far = np.array([[0.0, 0.0, 0.6], [0.3, 0.0, 0.6], [1.0, 0.0, 0.6]])
    rec.proximity(far, np.ones(3, bool), np.zeros((0, 3)), 0.10)
    near = far.copy()
    near[1] = [0.02, 0.0, 0.6]                       # b onto a during the landing
    rec.proximity(near, np.ones(3, bool), np.zeros((0, 3)), 0.10, landing=True)
    assert rec.dmin == pytest.approx(0.3) and rec.dmin_land == pytest.approx(0.02)
    assert rec.dmin_land_pair == (0, 1) and rec.collided_pairs == rec.landing_contacts == {(0, 1)}
    rec.proximity(near, np.array([False, True, True]), np.zeros((0, 3)), 0.10, landing=True)
    assert rec.dmin_land == pytest.approx(0.02)      # a's motors off: not a pair any more
    rec.close()


def test_closest_pair_for_safety_and_recorder(tmp_path):
    """One closest-pair rule (safety.closest_pair) for safety's separation check and the
    recorder's dmin: a drone without a position is inf away from everyone, a masked-out drone
    does not count, a tie goes to the first pair in index order (hand-computed 3-4-5 cases)."""
    from crazyflock.station.clock import RealClock
    from crazyflock.station.recorder import Recorder

    p = np.array([[0.0, 0.0, 1.0], [0.03, 0.04, 1.0], [np.nan, 0.0, 1.0], [0.3, 0.4, 1.0]])
    d = sf.pair_distances(p)
    assert np.isinf(np.diag(d)).all() and np.isinf(d[2]).all() and np.isinf(d[:, 2]).all()
    assert d[0, 1] == pytest.approx(0.05) and d[0, 3] == pytest.approx(0.5) and d[1, 3] == pytest.approx(0.45)
    assert sf.closest_pair(p, np.array([True, True, True, True]))[:2] == (0, 1)
    i, j, dm = sf.closest_pair(p, np.array([False, True, True, True]))     # drone 0 left the flight
    assert (i, j) == (1, 3) and dm == pytest.approx(0.45)
    assert sf.closest_pair(p, np.array([True, False, False, False]))[2] == np.inf
    assert sf.closest_pair(p, np.array([False, False, True, True]))[2] == np.inf   # no position: no pair
    sq = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]])   # four ties
    assert sf.closest_pair(sq, np.ones(4, bool)) == (0, 1, 1.0)
    assert sf.closest_pair(sq, np.array([False, True, True, True])) == (1, 2, 1.0)
    rec = Recorder(tmp_path, RealClock(), out=lambda s: None)
    obstacles = np.array([[0.3, 0.5, 0.2]])                                   # drone 3 is 0.1 m inside
    rec.proximity(p, np.ones(4, bool), obstacles, 0.10)
    assert rec.dmin == pytest.approx(0.05) and rec.collided_pairs == {(0, 1)}
    assert rec.obstacle_hits == {(3, 0)} and rec.min_clear == pytest.approx(-0.1)
    rec2 = Recorder(tmp_path / "b", RealClock(), out=lambda s: None)
    rec2.proximity(p, np.array([False, True, True, True]), obstacles, 0.10)
    assert rec2.dmin == pytest.approx(0.45) and rec2.collided_pairs == set()
    assert rec2.obstacle_hits == {(3, 0)} and rec2.min_clear == pytest.approx(-0.1)
    rec2.proximity(p, np.array([False, True, True, False]), obstacles, 0.10)   # one drone: no pair
    assert rec2.dmin == pytest.approx(0.45) and rec2.min_clear == pytest.approx(-0.1)
    rec.close()
    rec2.close()
    # safety finds the same pair (drone 2 is lost: dropped, not part of the pair test)
    s4 = Snapshot(pos=p, vel=np.zeros((4, 3)), age=np.full(4, 0.01), vbat=np.full(4, 4.0),
                  var=np.full(4, 1e-5), bs_active=np.full(4, 2), lq=np.full(4, 100.0), lost=np.zeros(4, bool))
    found = sf.check_tick(s4, np.ones(4, bool), ["a", "b", "c", "d"], LO, HI, Safety(min_separation_m=0.15),
                          np.full(4, np.inf), 0.0, True)
    assert [(f.action, f.drones) for f in found] == [(sf.DROP, [2]), (sf.LAND_ALL, [0, 1])]
    assert "a-b: separation 0.0500 m" in found[1].reason


def test_ticks_csv_cells(tmp_path):
    """ticks.csv rows, formatted for all drones at once: 4 decimals, nan / inf cells empty, the
    integer columns plain, a drone named like a number cell kept, the leader's cells on each row."""
    import csv
    from types import SimpleNamespace

    from crazyflock.station.flightlog import COLUMNS, FlightLog

    log = FlightLog(tmp_path)
    pos = np.array([[1.0, -2.5, 0.123456], [np.nan, np.inf, -np.inf]])
    snap2 = SimpleNamespace(pos=pos, vel=np.zeros((2, 3)), age=np.array([0.0125, 0.0]),
                            lq=np.array([100.0, np.nan]), vbat=np.array([4.1, 3.9]),
                            var=np.array([1e-6, 0.5]))
    link = SimpleNamespace(packets_sent=np.array([7, 12345678]), packets_received=np.array([3, 0]),
                           state_missed=np.array([0, 2]))
    sp = np.full((2, 3), np.nan)
    log.tick(1.23456, 4, "flock", ["cf1", "nan"], ["radio://0/20/2M/E7E7E7E701", "radio://0/20/2M/E7E7E7E702"],
             np.array([True, False]), snap2, sp, np.ones((2, 3)), np.array([[0.5, -0.25], [0.0, 0.0]]),
             np.array([1, 0]), link, leader=(np.array([2.0, 0.0]), np.array([1.0, np.nan])))
    log.tick(1.24, 5, "land", ["cf1", "nan"], ["u1", "u2"], np.array([True, True]), snap2, sp, sp,
             np.zeros((2, 2)), np.array([0, 0]), link)
    log.close()
    rows = list(csv.DictReader(open(tmp_path / "ticks.csv", newline="")))
    assert list(rows[0]) == COLUMNS and len(rows) == 4
    a, b, c = rows[0], rows[1], rows[3]
    assert (a["t"], a["tick"], a["phase"], a["drone"], a["active"]) == ("1.235", "4", "flock", "cf1", "1")
    assert (a["x"], a["y"], a["z"], a["state_age_ms"], a["sp_x"], a["sp_vx"]) == (
        "1.0000", "-2.5000", "0.1235", "12.5000", "", "1.0000")
    assert (a["u_x"], a["u_y"], a["heard"], a["pos_var"], a["packets_sent"]) == (
        "0.5000", "-0.2500", "1", "0.0000", "7")
    assert (a["leader_x"], a["leader_y"], a["leader_vx"], a["leader_vy"]) == (
        "2.0000", "0.0000", "1.0000", "")
    assert (b["drone"], b["x"], b["y"], b["z"], b["link_quality"], b["active"]) == (
        "nan", "", "", "", "", "0")
    assert (b["packets_sent"], b["state_missed"], b["leader_x"]) == ("12345678", "2", "2.0000")
    assert (c["drone"], c["uri"], c["phase"], c["leader_x"], c["leader_vy"]) == ("nan", "u2", "land", "", "")


def test_shaper_predicts_the_state_the_drone_will_act_on():
    """control.predict_s: the policy's input is each position carried forward at its measured
    velocity by its state age (at most 0.1 s) plus predict_s, whatever was commanded; 0 leaves
    the measurement alone. In the policy frame (here world / 0.5), an unknown state is 0."""
    from crazyflock.station.config import Control
    from crazyflock.station.frames import FrameMap
    from crazyflock.station.shaping import Shaper

    def shaper(predict_s):
        return Shaper(3, 0.01, Control(predict_s=predict_s), Safety(max_accel_mps2=3.0),
                      FrameMap((0.0, 0.0), 0.5), LO, HI, 1.0)

    pos = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 1.0], [0.2, 0.0, 1.0]])
    vel = np.array([[1.0, 0.0, 0.0], [0.0, -0.5, 0.0], [np.nan, np.nan, np.nan]])
    age = np.array([0.01, 0.5, np.nan])          # 0.5 s: carried forward 0.1 s at most
    sh = shaper(0.04)
    expect = np.array([[0.05, 0.0], [0.5, 0.5 - 0.5 * 0.14], [0.2, 0.0]]) / 0.5
    p, v = sh.policy_inputs(pos, vel, age)
    np.testing.assert_allclose(p, expect)
    np.testing.assert_array_equal(v, [[2.0, 0.0], [0.0, -1.0], [0.0, 0.0]])   # unknown: 0
    sh.step(np.array([[20.0, 0.0], [0.0, 2.0], [0.0, 0.0]]), pos, np.zeros((3, 3)), np.ones(3, bool))
    np.testing.assert_allclose(sh.policy_inputs(pos, vel, age)[0], expect)   # the command plays no part
    p0, v0 = shaper(0.0).policy_inputs(pos, vel, age)
    np.testing.assert_array_equal(p0, pos[:, :2] / 0.5)
    np.testing.assert_array_equal(v0, [[2.0, 0.0], [0.0, -1.0], [0.0, 0.0]])
    lost = pos.copy()
    lost[1] = np.nan                             # no position: 0 in the policy's input
    np.testing.assert_array_equal(shaper(0.04).policy_inputs(lost, vel, age)[0][1], [0.0, 0.0])


def test_safety_acts_on_positions_carried_forward_by_their_age():
    """Two drones closing at 1 m/s each, their last states 50 ms old: 0.2 m apart as reported,
    0.1 m apart now -- the separation check sees the second figure."""
    s = snap(np.array([[0.0, 0.0, 0.5], [0.2, 0.0, 0.5], [-0.8, 0.0, 0.5]]),
             age=np.full(3, 0.05))
    s.vel[0, 0], s.vel[1, 0] = 1.0, -1.0
    assert check(s, min_separation_m=0.15) == []                       # as reported: clear
    fwd = sf.carried_forward(s, link_timeout_s=0.5)
    np.testing.assert_allclose(fwd.pos[:2, 0], [0.05, 0.15])
    (f,) = check(fwd, min_separation_m=0.15)
    assert f.action == sf.LAND_ALL and sorted(f.drones) == [0, 1]
    # a geofence breach ahead of the reported position is caught the same way
    s = snap(age=np.array([0.01, 0.3, 0.01]))
    s.pos[1, 0], s.vel[1, 0] = 0.9, 0.5
    assert check(s) == [] and check(sf.carried_forward(s, 0.5))[0].drones == [1]
    # an age past link_timeout_s is not extrapolated further (that drone is lost anyway)
    s = snap(age=np.array([0.01, 5.0, 0.01]))
    s.vel[1, 0] = 0.1
    assert sf.carried_forward(s, 0.5).pos[1, 0] == pytest.approx(0.55)


def test_a_state_delayed_beyond_the_least_delay_is_older():
    """link.SwarmLink (its states.LatestStates) stamps each state with its arrival; a packet
    that took 40 ms longer than the least delay seen (firmware log timestamps) is 40 ms older in
    the snapshot."""
    from crazyflock.station.link import SwarmLink

    class Clock:
        lockstep, t = True, 0.0

        def now(self):
            return self.t

    clock = Clock()
    link = SwarmLink(["radio://0/80/2M/E7E7E7E7E7"], 100.0, lambda *a: None, clock=clock)
    row = {"stateEstimate.x": 0.0, "stateEstimate.y": 0.0, "stateEstimate.z": 0.5,
           "stateEstimate.vx": 0.0, "stateEstimate.vy": 0.0, "stateEstimate.vz": 0.0,
           "supervisor.info": 0x1FA}
    for ts_ms, arrive in [(1000, 1.010), (1010, 1.020), (1020, 1.070)]:
        clock.t = arrive
        link.states.on_state(0, ts_ms, row, 10)
    s = link.snapshot()
    assert s.age[0] == pytest.approx(0.04, abs=1e-4) and s.sup[0] == 0x1FA
    assert s.sup_age[0] == pytest.approx(0.0)


def test_round_trip_is_half_the_least_echo_of_its_window():
    """link.RoundTrip: one echo per live drone every PROBE_S (on the station's clock); an answer's
    round trip / 2 is the one-way delay; cflib's own ping answers (0x00...), another drone's or an
    unknown sequence number are not counted; a window keeps the least of the last answers."""
    from crazyflock.station.link import PROBE_BYTES, PROBE_S, PROBE_WINDOW, RoundTrip

    sent = []
    rt = RoundTrip(2, lambda i, payload: sent.append((i, payload)))
    rt.probe(0.0, np.array([True, False]))
    rt.probe(PROBE_S / 2, np.array([True, True]))          # not due yet
    assert [i for i, _ in sent] == [0] and len(sent[0][1]) == PROBE_BYTES
    rt.answer(0, bytes(PROBE_BYTES), 0.1)                   # cflib's ping payload
    rt.answer(1, sent[0][1], 0.1)                           # not drone 1's echo
    rt.collect(0.4)
    assert (rt.one_way() == 0).all()
    rt.answer(0, sent[0][1], 0.30)
    assert (rt.one_way() == 0).all()                        # counted when read
    rt.collect(0.4)                                         # at its arrival time (real clock)
    assert rt.one_way()[0] == pytest.approx(0.15) and rt.one_way_ms() == [150.0, 0.0]
    rt.answer(0, sent[0][1], 0.50)                          # answered once only
    rt.collect(0.6)
    assert rt.one_way()[0] == pytest.approx(0.15)
    t = 1.0
    for _ in range(PROBE_WINDOW):                            # the delay grows: the window forgets
        rt.probe(t, np.array([True, False]))
        rt.answer(0, sent[-1][1], t + 0.5)
        t += PROBE_S
    rt.collect(t)
    assert rt.one_way()[0] == pytest.approx(0.25)
    assert rt.recent()[0] == pytest.approx(0.25)
    lock = RoundTrip(1, lambda i, payload: sent.append((i, payload)), stamp_on_read=True)
    lock.probe(0.0, np.array([True]))
    lock.answer(0, sent[-1][1], 0.013)                      # got by cflib's thread mid-tick
    lock.probe(0.02, np.array([True]))                      # lockstep: stamped when read
    assert lock.one_way()[0] == pytest.approx(0.01)


def test_round_trip_recent_sees_a_link_that_slowed_down_in_two_answers():
    """RoundTrip.recent(): half the least of the last PROBE_RECENT answers (2). After 5 ms
    echoes the link slows to 60 ms each way: the window's least still says 5 ms (until
    PROBE_WINDOW answers have come), recent() says 60 ms from the second slow answer on; one slow
    answer alone (a hiccup) does not move it; a lost echo (never answered) counts for nothing."""
    from crazyflock.station.link import PROBE_RECENT, PROBE_S, PROBE_WINDOW, RoundTrip

    assert PROBE_RECENT == 2 < PROBE_WINDOW
    sent = []
    rt = RoundTrip(1, lambda i, payload: sent.append(payload))
    t = 0.0

    def echo(rtt):
        nonlocal t
        rt.probe(t, np.array([True]))
        if rtt is not None:
            rt.answer(0, sent[-1], t + rtt)
        t += PROBE_S
        rt.collect(t)
        return rt.one_way()[0], rt.recent()[0]

    assert echo(0.010) == pytest.approx((0.005, 0.005))
    for _ in range(4):
        echo(0.010)
    assert echo(0.120) == pytest.approx((0.005, 0.005))     # one slow answer: a hiccup
    assert echo(0.010) == pytest.approx((0.005, 0.005))
    assert echo(None) == pytest.approx((0.005, 0.005))      # lost: not a late one
    assert echo(0.120) == pytest.approx((0.005, 0.005))
    assert echo(0.120) == pytest.approx((0.005, 0.060))     # two in a row: 60 ms
    for _ in range(PROBE_WINDOW - 3):
        assert echo(0.120) == pytest.approx((0.005, 0.060))
    assert echo(0.120) == pytest.approx((0.060, 0.060))     # the window, PROBE_WINDOW answers on
