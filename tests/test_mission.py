"""The station's decisions without a radio: mission, shaping, fleet and recorder on hand-made
snapshots and a hand-advanced time (no clock, no sleeps, no cflib)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from crazyflock.station import mission as mi
from crazyflock.station import safety as sf
from crazyflock.station.config import Control, Safety
from crazyflock.station.fleet import Fleet
from crazyflock.station.frames import FrameMap
from crazyflock.station.leader import LeaderPath
from crazyflock.station.link import Snapshot
from crazyflock.station.recorder import Recorder
from crazyflock.station.shaping import MAX_VEL_LEAD, Shaper, climb

LABELS = ["a", "b", "c"]
ALT = 0.5


def plan(**kw) -> mi.Plan:
    base = dict(altitude=ALT, takeoff_s=2.0, hover_s=1.0, land_s=2.0,
                leader=LeaderPath((0.0, 0.0), 1.0, [(1.0, 0.0)]), landing_timeout_s=6.0,
                on_position_lost="stop", obstacle_radius=0.2)
    base.update(kw)
    return mi.Plan(**base)


def snap(z=0.0, **kw) -> Snapshot:
    pos = np.array([[0.0, 0.0, z], [0.5, 0.0, z], [-0.5, 0.0, z]])
    base = dict(pos=pos, vel=np.zeros((3, 3)), age=np.full(3, 0.01), vbat=np.full(3, 4.0),
                var=np.full(3, 1e-5), bs_active=np.full(3, 2), lq=np.full(3, 100.0),
                lost=np.zeros(3, bool))
    base.update(kw)
    return Snapshot(**base)


def texts(c: mi.Commands) -> str:
    return " | ".join(t for t, _ in c.events)


def flying(**kw) -> tuple[mi.Mission, float]:
    """A mission that has taken off and started flocking; returns it and the time."""
    m = mi.Mission(3, LABELS, plan(**kw))
    assert "takeoff to 0.5 m in 2 s" in texts(m.start(0.0))
    m.step(snap(0.0), [], 0.01)                    # z0 from the ground
    c = m.step(snap(ALT), [], 2.3)
    assert m.phase == mi.FLOCK and c.reset_policy and c.fly and c.climb is None
    return m, 2.3


def test_takeoff_waits_for_the_altitude_then_flocks():
    m = mi.Mission(3, LABELS, plan())
    m.start(0.0)
    c = m.step(snap(0.0), [], 0.01)
    assert c.climb == pytest.approx(0.01) and not c.fly        # the climb streams from the start
    np.testing.assert_allclose(m.xy0, snap(0.0).pos[:, :2])
    c = m.step(snap(ALT), [], 2.2)
    assert not c.fly and c.climb == pytest.approx(2.2) and m.phase == mi.TAKEOFF   # < takeoff_s + 0.3
    c = m.step(snap(ALT), [], 2.3)
    assert m.phase == mi.FLOCK and c.fly and "flocking behind the leader" in texts(c)
    np.testing.assert_allclose(c.leader[0], [0.0, 0.0])


def test_takeoff_that_never_reaches_the_altitude_lands():
    m = mi.Mission(3, LABELS, plan())
    m.start(0.0)
    m.step(snap(0.0), [], 0.01)
    low = snap(ALT)
    low.pos[1, 2] = 0.2
    assert m.step(low, [], 4.9).land == []
    c = m.step(low, [], 5.1)                       # takeoff_s + 3 s
    assert m.phase == mi.LAND and c.land == [0, 1, 2] and m.code == mi.EXIT_SAFETY and c.climb is None
    assert m.reason == "takeoff did not reach 0.5 m: b"


def test_complete_flight_hovers_lands_and_stops_the_motors():
    m, t = flying()
    c = m.step(snap(ALT), [], t + 1.0)             # leader path is 1 s long
    assert m.phase == mi.HOVER and "hovering" in texts(c)
    c = m.step(snap(ALT), [], t + 2.0)             # hover_s later: the last setpoints, then land
    assert c.fly and c.land == [0, 1, 2] and m.reason == "flight complete"
    c = m.step(snap(0.0), [], t + 2.1)             # down, but < 0.2 s after the land command
    assert not m.landed.any()
    c = m.step(snap(0.0), [], t + 2.3)
    assert m.landed.all() and c.stop == [] and "a landed" in texts(c)
    c = m.step(snap(0.0), [], t + 4.0)             # land_s after the command: motors off, done
    assert c.stop == [0, 1, 2] and c.done and m.code == mi.EXIT_OK


def test_a_flight_with_a_collision_is_not_complete():
    """Every phase flown and every drone confirmed down, but two came closer than the collision
    distance (the recorder's pair): not 'flight complete', exit 1, the reason naming the pair;
    without it: complete, exit 0. (A README dry run once printed 'COMPLETE, exit 0' beside its
    report's failing collision row: cf02-cf03 0.098 m apart in the landing, both landed.)"""
    from crazyflock.station import outcome

    m, t = flying()
    for dt, z in ((1.0, ALT), (2.0, ALT), (2.1, 0.0), (2.3, 0.0)):
        m.step(snap(z), [], t + dt)
    assert m.step(snap(0.0), [], t + 4.0).done
    final = snap(0.0).pos
    completed, on_ground, code, reason = outcome.verdict(m, final, 3)
    assert completed and code == mi.EXIT_OK and reason == "flight complete"
    completed, on_ground, code, reason = outcome.verdict(m, final, 3, ("a-b",))
    assert not completed and on_ground.all() and code == mi.EXIT_SAFETY
    assert reason == "flight flown, but 1 collision(s) (closer than the collision distance): a-b"


def test_interrupt_lands_and_a_second_one_is_an_emergency_stop():
    m, t = flying()
    c = m.step(snap(ALT), sf.operator_findings("SIGINT", False), t + 0.1)
    assert c.land == [0, 1, 2] and not c.fly and m.code == mi.EXIT_INTERRUPTED
    assert m.reason == "SIGINT received"
    c = m.step(snap(0.3), sf.operator_findings("SIGINT", False), t + 0.2)
    assert c.land == []                             # already landing: no second land command
    c = m.step(snap(0.3), sf.operator_findings("SIGINT", True), t + 0.3)
    assert c.estop == [0, 1, 2] and c.done and m.code == mi.EXIT_EMERGENCY
    assert "EMERGENCY STOP sent to all drones (second SIGINT)" in texts(c)


def test_interrupt_during_takeoff_lands():
    m = mi.Mission(3, LABELS, plan())
    m.start(0.0)
    c = m.step(snap(0.2), sf.operator_findings("SIGTERM", False), 0.5)
    assert c.land == [0, 1, 2] and m.code == mi.EXIT_INTERRUPTED


def test_geofence_breach_lands_all_with_exit_1():
    m, t = flying()
    c = m.step(snap(ALT), [sf.Finding(sf.LAND_ALL, "a: geofence breach", [0])], t + 0.1)
    assert c.land == [0, 1, 2] and m.code == mi.EXIT_SAFETY and m.reason == "a: geofence breach"


def test_lost_drone_settles_then_lands_the_others():
    m, t = flying(on_position_lost="land")
    c = m.step(snap(ALT), [sf.Finding(sf.DROP, "b: link lost", [1])], t + 0.1)
    assert m.phase == mi.SETTLE and c.land == [1] and not m.active[1]
    np.testing.assert_allclose(m.lost_obstacles, [[0.5, 0.0, 0.2]])   # its last position
    assert m.code == mi.EXIT_SAFETY and "others settle" in texts(c)
    c = m.step(snap(ALT), [], t + 0.1 + mi.SETTLE_S - 0.01)
    assert c.fly and c.land == [1]                  # the others keep flocking around it; b's land
    #                                                 is re-sent: these snapshots show no descent
    np.testing.assert_allclose(c.leader[1], [0.0, 0.0])   # the leader stops where it was
    c = m.step(snap(ALT), [], t + 0.1 + mi.SETTLE_S)
    assert c.land == [0, 1, 2] and m.reason == "b: link lost"
    # b is blind: its motors stop land_s + 1 s after its own land command
    c = m.step(snap(0.3), [], t + 0.1 + 3.0 - 0.01)
    assert 1 not in c.stop
    c = m.step(snap(0.3), [], t + 0.1 + 3.0)
    assert c.stop == [1] and m.blind == [1] and "not trusted" in texts(c)


def test_position_lost_stops_that_drones_motors():
    m, t = flying()
    fd = sf.Finding(sf.DROP, "c: position variance", [2], position_lost=True)
    c = m.step(snap(ALT), [fd], t + 0.1)
    assert c.estop == [2] and c.land == [] and m.stopped_in_air == [2] and m.stopped[2]
    assert not m.watched[2]


def test_landing_timeout_stops_the_late_drones():
    m, t = flying()
    m.step(snap(ALT), sf.operator_findings("SIGINT", False), t)
    stuck = snap(0.0)
    stuck.pos[0, 2] = 0.4                           # a never comes down
    m.step(stuck, [], t + 2.3)                      # b, c at rest from here: REST_HOLD_S later, down
    c = m.step(stuck, [], t + 2.5)
    assert c.stop == [1, 2] and not c.done
    c = m.step(stuck, [], t + 6.01)
    assert c.estop == [0] and c.done and "landing timeout: motors stopped on a" in texts(c)
    assert m.code == mi.EXIT_INTERRUPTED            # the interrupt's code stays


def test_motors_stop_only_on_a_drone_at_rest_on_the_floor():
    """A drone a few cm up and still sinking (the PID trailing the planner's landing) is not
    landed: its motors stop only after REST_HOLD_S of telemetry at rest on the floor, measured on
    the states' arrival times (a stale sample repeated is no hold)."""
    m, t = flying()
    m.step(snap(ALT), sf.operator_findings("SIGINT", False), t)
    sinking = snap(0.04, vel=np.tile([0.0, 0.0, -0.3], (3, 1)))
    for k in range(30):                             # well past land_s: low, but still sinking
        c = m.step(sinking, [], t + 2.0 + 0.02 * k)
        assert c.stop == [] and not m.landed.any(), k
    t1 = t + 2.6
    m.step(snap(0.0), [], t1)                       # on the floor, still
    stale = snap(0.0, age=np.array([0.01, 0.01, 0.01 + mi.REST_HOLD_S]))   # c: no new state
    c = m.step(stale, [], t1 + mi.REST_HOLD_S)
    assert c.stop == [0, 1] and not m.landed[2]
    c = m.step(snap(0.0), [], t1 + mi.REST_HOLD_S + 0.02)
    assert c.stop == [2]


def test_landing_counts_a_lost_link_as_done():
    m, t = flying()
    m.step(snap(ALT), sf.operator_findings("SIGINT", False), t)
    s = snap(0.0, lost=np.array([False, False, True]))
    s.pos[2] = np.nan
    m.step(s, [], t + 2.3)                          # at rest from here: REST_HOLD_S later, down
    c = m.step(s, [], t + 2.5)
    assert c.stop == [0, 1] and c.done


def test_a_pair_too_close_is_held_apart_then_landed():
    """The separation finding's pair is held at positions pushed apart (along the line between
    them, at their height, apart_m each) for apart_s, then landed; the others land at once. A straight
    land of a pair closing at speed touched on the firmware-calibrated twin (tools/flight_dmin.py)."""
    m, t = flying(apart_s=0.6, apart_m=0.25)
    close = snap(ALT)
    close.pos[1, :2] = [0.1, 0.0]                   # a-b 0.1 m apart
    fd = sf.check_tick(close, m.watched, LABELS, (-5, -5, 0), (5, 5, 5), Safety(min_separation_m=0.15),
                       np.full(3, np.inf), t, True)
    assert [(f.drones, f.apart) for f in fd] == [([0, 1], True)]
    c = m.step(close, fd, t + 0.1)
    assert c.land == [2] and sorted(c.hold) == [0, 1] and m.code == mi.EXIT_SAFETY
    np.testing.assert_allclose(c.hold_pos[[0, 1]], [[-0.25, 0.0, ALT], [0.35, 0.0, ALT]])
    assert "a, b: held apart (0.25 m each) for 0.6 s" in texts(c)
    c = m.step(close, [], t + 0.69)
    assert sorted(c.hold) == [0, 1, 2] and c.land == [2] and not c.fly   # still held; c's land is
    np.testing.assert_allclose(c.hold_pos, [[-0.25, 0.0, ALT], [0.35, 0.0, ALT],   # re-sent from
                                            [-0.5, 0.0, ALT]])                     # where it is
    c = m.step(close, [], t + 0.7)
    assert 0 in c.land and 1 in c.land and 0 not in c.hold and 1 not in c.hold
    m3, t3 = flying(apart_s=0.6, apart_m=0.25)      # c 0.3 m behind a: a's push is cut to a quarter
    crowded = snap(ALT)                             # (0.0625 m) to keep obstacle_radius (0.2) from c
    crowded.pos[1, :2], crowded.pos[2, :2] = [0.1, 0.0], [-0.3, 0.0]
    c = m3.step(crowded, fd, t3 + 0.1)
    np.testing.assert_allclose(c.hold_pos[[0, 1]], [[-0.0625, 0.0, ALT], [0.1625, 0.0, ALT]])
    m2, t2 = flying(apart_s=0.0)                    # 0: no push, the old straight land
    c = m2.step(close, fd, t2 + 0.1)
    assert c.land == [0, 1, 2] and not c.hold


def test_a_drone_that_fell_is_never_called_landed():
    """At rest on the floor after a fall (coming down faster than any planned landing): the
    event says so and it is not confirmed down; the others land as usual."""
    m, t = flying()
    m.step(snap(ALT), sf.operator_findings("SIGINT", False), t)
    falling = snap(0.3, vel=np.zeros((3, 3)))
    falling.vel[1, 2] = -3.0
    m.step(falling, [], t + 0.5)
    assert list(m.fell) == [1]
    m.step(snap(0.0), [], t + 2.3)
    c = m.step(snap(0.0), [], t + 2.5)
    assert "b on the floor after a fall (not landed)" in texts(c) and "b landed" not in texts(c)
    assert "a landed" in texts(c)
    c = m.step(snap(0.0), [], t + 4.0)
    assert m.down.tolist() == [True, False, True]


def test_land_all_is_idempotent_and_keeps_the_first_reason():
    m, t = flying()
    c = m.land_all("non-finite policy output for a", "error", t, mi.EXIT_SAFETY)
    assert c.land == [0, 1, 2]
    c = m.land_all("something else", "error", t + 0.1, mi.EXIT_SAFETY)
    assert c.land == [] and m.reason == "non-finite policy output for a"


# ---------------------------------------------------------------------- shaping
def shaper(mode="velocity", **ctl):
    return Shaper(3, 0.01, Control(setpoint=mode, **ctl), Safety(max_speed_mps=1.0, max_accel_mps2=3.0),
                  FrameMap((0.0, 0.0), 0.5), (-1.0, -1.0, 0.0), (1.0, 1.0, 1.5), ALT)


def test_climb_rises_smoothly_above_the_start_and_holds():
    xy0, z0 = np.array([[1.0, 2.0], [0.0, 0.0]]), np.array([0.0, 0.1])
    sp = climb(xy0, z0, 0.5, 0.0, 2.0)
    np.testing.assert_allclose(sp.pos, [[1.0, 2.0, 0.0], [0.0, 0.0, 0.1]])
    np.testing.assert_allclose(sp.vel[:, 2], 0.0)
    mid = climb(xy0, z0, 0.5, 1.0, 2.0)
    np.testing.assert_allclose(mid.pos[:, 2], [0.25, 0.3])             # half way at half time
    np.testing.assert_allclose(mid.vel[:, 2], [0.5 * 1.5 / 2.0, 0.4 * 1.5 / 2.0])   # peak speed
    late = climb(xy0, z0, 0.5, 5.0, 2.0)
    np.testing.assert_allclose(late.pos[:, 2], 0.5) and np.testing.assert_allclose(late.vel[:, 2], 0.0)
    assert late.mode == "position"


def test_shaping_clamps_the_acceleration_and_feeds_it_forward():
    sh = shaper(velocity_lead_s=0.25)
    sh.reset(snap(ALT).pos)
    u = np.array([[100.0, 0.0], [0.0, 1.0], [0.0, 0.0]])   # policy frame; world = 0.5 u
    sp = sh.step(u, snap(ALT).pos, np.zeros((3, 3)), np.ones(3, bool))
    np.testing.assert_allclose(sp.vel[0, :2], [3.0 * 0.01 + 0.25 * 3.0, 0.0])   # |a| clamped to 3
    np.testing.assert_allclose(sp.vel[1, :2], [0.0, 0.5 * 0.01 + 0.25 * 0.5])
    assert np.isnan(sp.pos).all() and sp.mode == "velocity"


def test_shaping_altitude_hold_and_inactive_drones():
    sh = shaper(altitude_gain=2.0)
    s = snap(ALT)
    s.pos[0, 2] = 0.3
    s.pos[1, 2] = np.nan
    sp = sh.step(np.ones((3, 2)), s.pos, np.zeros((3, 3)), np.array([True, True, False]))
    assert sp.vel[0, 2] == pytest.approx(0.3)        # 2 * 0.2 clipped to 0.3 m/s
    assert sp.vel[1, 2] == 0.0 and (sp.vel[2, :2] == 0.0).all()


def test_shaping_anti_windup_and_speed_limit():
    sh = shaper(velocity_lead_s=0.0)
    sh.reset(snap(ALT).pos)
    for _ in range(500):                              # the drone does not move at all
        sp = sh.step(np.array([[10.0, 0.0]] * 3), snap(ALT).pos, np.zeros((3, 3)), np.ones(3, bool))
    assert sp.vel[0, 0] == pytest.approx(MAX_VEL_LEAD)
    vel = np.zeros((3, 3))
    vel[:, 0] = 0.9
    for _ in range(500):                              # it follows: the command stops at max speed
        sp = sh.step(np.array([[10.0, 0.0]] * 3), snap(ALT).pos, vel, np.ones(3, bool))
    assert np.linalg.norm(sp.vel[:, :2], axis=1) == pytest.approx(np.full(3, 1.0))


def test_shaping_position_mode_leads_and_stays_inside_the_arena():
    sh = shaper("position", max_position_lead_m=0.3)
    s = snap(ALT)
    s.pos[0, :2] = (0.9, 0.0)
    sh.reset(s.pos)
    for _ in range(400):
        sp = sh.step(np.array([[10.0, 0.0]] * 3), s.pos, np.zeros((3, 3)), np.ones(3, bool))
    assert sp.mode == "position" and (sp.pos[:, 2] == ALT).all()
    assert sp.pos[0, 0] == pytest.approx(0.95)        # arena max 1.0 - 0.05 margin
    assert sp.pos[1, 0] - s.pos[1, 0] == pytest.approx(0.3)   # lead over the measurement


# ---------------------------------------------------------------------- fleet
class _Part:
    def __init__(self, log, name, fail=()):
        self.log, self.name, self.fail = log, name, set(fail)

    def __getattr__(self, method):
        def call(*args):
            if method in self.fail:
                raise RuntimeError(f"{method} refused")
            self.log.append((self.name, method, args))
        return call


class _Cf:
    def __init__(self, i, fail=()):
        self.calls = []
        for part in ("commander", "high_level_commander", "supervisor"):
            setattr(self, part, _Part(self.calls, part, fail))


def test_fleet_logs_each_failure_once_and_keeps_commanding_the_others():
    events = []
    cfs = [_Cf(0), _Cf(1, fail={"send_velocity_world_setpoint", "land"}), _Cf(2)]
    fleet = Fleet(cfs, LABELS, lambda text, level: events.append((text, level)))
    vel = np.ones((3, 3))
    for _ in range(5):
        assert fleet.velocity([0, 1, 2], vel) == [1]
    assert len(cfs[0].calls) == 5 and len(cfs[2].calls) == 5
    assert [e for e in events if "velocity setpoint failed" in e[0]] == [
        ("b: velocity setpoint failed: RuntimeError('send_velocity_world_setpoint refused')", "error")]
    # a land that fails becomes an emergency stop of that drone
    c = mi.Commands(land=[0, 1, 2])
    fleet.apply(c, None, np.ones(3, bool), np.zeros(3), plan(), np.zeros(3))
    assert ("supervisor", "send_emergency_stop", ()) in cfs[1].calls
    assert ("supervisor", "send_emergency_stop", ()) not in cfs[0].calls
    errs = {(e["drone"], e["command"]): e["count"] for e in fleet.error_list()}
    assert errs == {("b", "velocity setpoint"): 5, ("b", "land"): 1}


# ---------------------------------------------------------------------- recorder
class _FakeClock:
    lockstep = True

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t


class _StuckViz:
    """A viz whose drawing hangs until released."""

    def __init__(self):
        self.release = threading.Event()
        self.events = []

    def flight_scene(self, flight, t):
        pass

    def tick(self, *a, **kw):
        self.release.wait(10)

    def event(self, t, text, level):
        self.events.append(text)

    def close(self):
        pass


def test_recorder_viz_hand_off_drops_frames_instead_of_blocking(tmp_path):
    viz = _StuckViz()
    rec = Recorder(tmp_path, _FakeClock(), out=lambda s: None, viz=viz)
    rec.start_viz(None)
    sent = [rec.viz_call("tick", 0.0, k) for k in range(50)]      # returns at once
    rec.event("something happened")
    assert sent.count(True) <= 9 and rec.viz_dropped >= 41
    viz.release.set()
    rec.close()
    assert viz.events == ["something happened"]                  # events are never dropped


def test_recorder_summary_is_written_as_it_goes(tmp_path):
    import json

    clock = _FakeClock()
    rec = Recorder(tmp_path, clock, out=lambda s: None)
    rec.summary["reason"] = None
    clock.t = 1.5
    rec.event("takeoff")
    rec.write_summary()
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["duration_s"] == 1.5 and s["events"][0]["text"] == "takeoff"
    rec.close()


def test_blind_drone_keepout_grows_and_stops_it_when_it_holds_a_neighbour():
    """on_position_lost: land. b's keep-out grows from its last trusted state (at rest at
    (0.5, 0)): the policy's obstacle grows with it, short of the neighbours; once a flying drone is
    inside R + min separation (0.2 m), b's blind landing cannot be kept clear of it: motors stop."""
    m, t = flying(on_position_lost="land")
    m.step(snap(ALT), [], t)                              # trusted (variance 1e-5)
    blind = snap(ALT, var=np.array([1e-5, 0.02, 1e-5]))
    fd = sf.Finding(sf.DROP, "b: position variance", [1], position_lost=True)
    c = m.step(blind, [fd], t + 0.1)
    assert c.land == [1] and not c.estop                  # R(0.1 s) + 0.2 = 0.43 m < 0.5 m
    r1 = m.lost_obstacles[0, 2]
    np.testing.assert_allclose(m.lost_obstacles[0, :2], [0.5, 0.0])
    assert 0.2 < r1 <= 0.3 + 1e-9                         # grown, but 0.2 m short of a and c
    c = m.step(blind, [], t + 0.15)                       # R = 0.2 + 5.05 * 0.16^2 / 2 = 0.26 m
    assert not c.estop and m.lost_obstacles[0, 2] > r1    # (last trusted state: 0.01 s before t)
    c = m.step(blind, [], t + 0.3)                        # R = 0.44 m: a is inside R + 0.2
    assert c.estop == [1] and m.stopped[1] and m.stopped_in_air == [1]
    assert "b: flying blind for 0.31 s" in texts(c) and "holds a:" in texts(c)   # c is 1 m off


def test_keepout_radius_bound():
    from crazyflock.station import keepout as ko

    assert ko.blind_accel() == pytest.approx(9.81 * np.hypot(np.tan(np.radians(20)), np.tan(np.radians(20))))
    k = ko.KeepOut(2, r0=0.1, a_max=5.0, trusted_var=1e-4)
    s = snap(0.6)
    s.vel[:] = [1.0, 0.0, 0.0]
    k.observe(Snapshot(**{**s.__dict__, "pos": s.pos[:2], "vel": s.vel[:2], "age": np.zeros(2),
                          "var": np.array([1e-5, 1e-5])}), 1.0)
    k.go_blind(0, s, 1.2)
    assert np.isnan(k.radius(1.5)[1])                     # not blind
    assert k.radius(1.5)[0] == pytest.approx(0.1 + 0.5 + 0.5 * 5.0 * 0.25)
    k.motors_off([0], 1.5)
    fall = np.sqrt(2 * 0.6 / 9.81) * (1.0 + 5.0 * 0.5)
    assert k.radius(9.0)[0] == pytest.approx(0.1 + 0.5 + 0.625 + fall)   # frozen after the fall
    assert not k.flying_blind(1.6).any()


def test_verdict_never_reads_flight_complete_when_it_is_not():
    """Every phase ran but a safety event in the planned landing set exit 1 (a drone fell, the
    landing timeout): the reason says what failed, never 'NOT COMPLETE, exit 1: flight complete'."""
    from crazyflock.station.outcome import verdict

    m, t = flying()
    m.reason, m.code = "flight complete", mi.EXIT_SAFETY
    completed, on_ground, code, reason = verdict(m, np.zeros((3, 3)), 3)
    assert not completed and code == mi.EXIT_SAFETY and not on_ground.any()
    assert reason == "flight flown, but 3/3 drones not confirmed on the ground"
    m.code = mi.EXIT_OK
    assert verdict(m, np.zeros((3, 3)), 3)[2:] == (mi.EXIT_SAFETY, reason)
