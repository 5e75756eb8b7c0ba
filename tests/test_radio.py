"""Mock radio, in process: everything goes through cflib's public API (true_state only checks
where a drone really went)."""

from __future__ import annotations

import math
import struct
import threading
import time
from contextlib import contextmanager

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.swarm import CachedCfFactory, Swarm
from cflib.crtp.exceptions import WrongUriType
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crazyflie.syncLogger import SyncLogger
from cflib.crtp.crtpstack import CRTPPacket, CRTPPort
from cflib.utils.reset_estimator import reset_estimator

from crazyflock.errors import UserError
from crazyflock.radio import FaultConfig, MockRadio

if not cflib.crtp.CLASSES:
    cflib.crtp.init_drivers()


def uri(k: int) -> str:
    return f"radio://0/80/2M/E7E7E7E7{k:02X}"


@pytest.fixture
def radio():
    r = MockRadio(seed=1)
    yield r
    r.close()


@pytest.fixture
def sim():
    """A lockstep radio: firmware time advances only in run(), so a test of what the firmware
    does (watchdog, commanders, estimator, faults) sees it to the tick however loaded the machine."""
    r = MockRadio(seed=1, lockstep=True)
    yield r
    r.close()


def run(r: MockRadio, seconds: float, send=None) -> None:
    """Lockstep: `seconds` of firmware time, tick by tick; send() before each tick (a 100 Hz
    setpoint stream in simulated time); each tick's packets handled by cflib before the next."""
    for _ in range(round(seconds / r.tick_s)):
        if send is not None:
            send()
        r.step()
        r.wait_quiet()


@contextmanager
def ticking(r: MockRadio, wall_per_tick: float = 0.001):
    """Lockstep, for cflib code that waits on its own (reset_estimator's SyncLogger, a log block
    being set up): a thread steps the firmware meanwhile, at most one tick per `wall_per_tick`
    of wall time (10x real time), each tick's packets handled by cflib before the next."""
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            r.step()
            r.wait_quiet()
            time.sleep(wall_per_tick)
    th = threading.Thread(target=loop, name="ticking", daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join()


def fresh(cf):
    """cf.supervisor, read afresh: cflib answers from its last state bitfield for 0.1 s of wall
    time, and a lockstep test can run seconds of firmware time in less."""
    time.sleep(0.11)
    return cf.supervisor


@pytest.fixture(scope="module")
def toc_cache(tmp_path_factory):
    """A TOC cache filled from a clean drone: every simulated drone has the same TOC CRCs, so
    lossy / slow links in the fault tests skip the ~350 TOC round trips, as cached hardware does."""
    path = tmp_path_factory.mktemp("toc")
    r = MockRadio(seed=0)
    r.add_drone(uri(0x77))
    r.install()
    with SyncCrazyflie(uri(0x77), cf=Crazyflie(rw_cache=str(path))):
        pass
    r.close()
    return str(path)


def start(r: MockRadio, n=1, **kw):
    uris = []
    for k in range(n):
        r.add_drone(uri(k + 1), position=(0.5 * k, 0.2, 0.0), **kw)
        uris.append(uri(k + 1))
    r.install()
    return uris


def log_block(scf, names, period_ms=10, count=20):
    lc = LogConfig("t", period_ms)
    for n in names:
        lc.add_variable(n)
    out = []
    with SyncLogger(scf, lc) as lg:
        for ts, data, _ in lg:
            out.append((ts, data))
            if len(out) >= count:
                break
    return out


def param_value(cf, name, want, timeout=2.0):
    """cflib's copy of a parameter once it reads `want` (its reply handled), or after `timeout`
    of wall time: a reply waited for, not a fixed sleep a loaded machine can outlast."""
    deadline = time.monotonic() + timeout
    while cf.param.get_value(name) != want and time.monotonic() < deadline:
        time.sleep(0.01)
    return cf.param.get_value(name)


def arm(cf):
    cf.supervisor.send_arming_request(True)
    deadline = time.time() + 1.0
    while time.time() < deadline:
        if cf.supervisor.is_armed:
            return
        time.sleep(0.02)
    raise AssertionError("drone did not arm")


def stream(cf, seconds, fn, rate=100.0):
    """Send fn(cf) at `rate` Hz for `seconds` against the wall clock."""
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        fn(cf)
        k += 1
        time.sleep(max(0.0, t0 + k / rate - time.monotonic()))


def takeoff_by_velocity(cf, z=0.4):
    stream(cf, z / 0.5 + 0.5, lambda c: c.commander.send_velocity_world_setpoint(0, 0, 0.5, 0))
    stream(cf, 0.3, lambda c: c.commander.send_velocity_world_setpoint(0, 0, 0, 0))


def takeoff_by_velocity_sim(r, cf, z=0.4):
    """takeoff_by_velocity in lockstep (see run)."""
    run(r, z / 0.5 + 0.5, lambda: cf.commander.send_velocity_world_setpoint(0, 0, 0.5, 0))
    run(r, 0.3, lambda: cf.commander.send_velocity_world_setpoint(0, 0, 0, 0))


# --------------------------------------------------------------------------- connect
def test_connect_downloads_tocs_then_hits_cache(radio, tmp_path):
    (u,) = start(radio)
    toc_requests = []

    def count(pk):
        if pk.port in (CRTPPort.LOGGING, CRTPPort.PARAM) and pk.channel == 0 and pk.data[0] == 2:
            toc_requests.append(pk.port)

    for attempt in range(2):
        cf = Crazyflie(rw_cache=str(tmp_path))
        cf.packet_sent.add_callback(count)
        toc_requests.clear()
        with SyncCrazyflie(u, cf=cf) as scf:
            scf.wait_for_params()
            assert cf.platform.get_protocol_version() >= 12
            assert cf.log.toc.get_element_by_complete_name("stateEstimate.vz").ctype == "float"
            assert cf.log.toc.get_element_by_complete_name("kalman.varPX") is not None
            assert cf.param.get_value("deck.bcLighthouse4") == "1"
            n_log = sum(len(g) for g in cf.log.toc.toc.values())
        if attempt == 0:
            assert toc_requests.count(CRTPPort.LOGGING) == n_log   # one item request each
            assert len(list(tmp_path.glob("*.json"))) == 2          # log + param TOC cached by CRC
        else:
            assert toc_requests == []                               # second open: cache hit


def test_resending_as_the_crazyradio_driver_sets_it(radio, toc_cache):
    """cflib's Crazyradio driver turns `needs_resending` off once the firmware's safelink is up
    (cflib then starts no resend timer per request); the mock's link is a safelink, except for a
    drone with a loss fault, whose lost requests cflib must resend. Both connects complete."""
    radio.add_drone(uri(1))
    radio.add_drone(uri(2), faults=FaultConfig(uplink_loss=0.02))
    radio.install()
    seen = {}
    for k in (1, 2):
        with SyncCrazyflie(uri(k), cf=Crazyflie(rw_cache=toc_cache)) as scf:
            seen[k] = scf.cf.link.needs_resending
            assert scf.cf.param.toc.get_element_by_complete_name("deck.bcLighthouse4") is not None
    assert seen == {1: False, 2: True}


def test_unknown_uri_is_not_served(radio):
    start(radio)
    drivers = cflib.crtp.CLASSES
    assert drivers[0].__name__ == "MockRadioDriver"
    found = [x[0] for x in cflib.crtp.scan_interfaces()]
    assert found[:1] == [uri(1)]
    with pytest.raises(WrongUriType):
        drivers[0]().connect(uri(9), None, None)
    radio.uninstall()
    assert all(c.__name__ != "MockRadioDriver" for c in cflib.crtp.CLASSES)


# ------------------------------------------------------------------------------- log
def test_synclogger_streams_state_estimate_at_10ms(sim):
    """In lockstep (firmware time ticked by a thread): the period the firmware stamps, which a
    starved wall-clock simulation thread stretches."""
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf, ticking(sim):
        names = [f"stateEstimate.{a}" for a in ("x", "y", "z", "vx", "vy", "vz")]
        rows = log_block(scf, names, 10, count=60)
    stamps = [ts for ts, _ in rows]
    steps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    assert steps[len(steps) // 2] == 10                   # median period: 10 ms of firmware time
    assert sum(s == 10 for s in steps) >= 0.9 * len(steps)
    last = rows[-1][1]
    assert last["stateEstimate.x"] == pytest.approx(0.0, abs=0.02)
    assert last["stateEstimate.y"] == pytest.approx(0.2, abs=0.02)
    assert abs(last["stateEstimate.vx"]) < 0.05


def test_log_block_limits_follow_firmware(radio):
    (u,) = start(radio)
    with SyncCrazyflie(u) as scf:
        lc = LogConfig("big", 10)
        for a in ("x", "y", "z", "vx", "vy", "vz", "ax"):
            lc.add_variable(f"stateEstimate.{a}", "float")     # 28 bytes > 26
        with pytest.raises(AttributeError):
            scf.cf.log.add_config(lc)
        errors = []
        blocks = []
        for k in range(16):                                     # the firmware's 16 blocks
            b = LogConfig(f"b{k}", 100)
            b.add_variable("pm.vbat", "float")
            b.error_cb.add_callback(lambda blk, msg: errors.append(msg))
            scf.cf.log.add_config(b)
            blocks.append(b)
        for b in blocks:
            b.start()
        time.sleep(0.3)
        assert not errors and all(b.started for b in blocks)


# ----------------------------------------------------------------------------- param
def test_param_set_get_roundtrip_and_access(radio):
    (u,) = start(radio)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        scf.wait_for_params()
        got = threading.Event()
        cf.param.add_update_callback(group="posCtlPid", name="xVelMax", cb=lambda n, v: got.set())
        cf.param.set_value("posCtlPid.xVelMax", 0.7)
        assert got.wait(1.0)
        assert float(cf.param.get_value("posCtlPid.xVelMax")) == pytest.approx(0.7)
        cf.param.set_value("led.bitmask", 5)
        assert param_value(cf, "led.bitmask", "5") == "5"
        with pytest.raises(AttributeError):                     # read-only in the TOC
            cf.param.set_value("deck.bcLighthouse4", 0)
        with pytest.raises(KeyError):
            cf.param.set_value("nosuch.param", 1)
        assert cf.param.get_value("stabilizer.estimator") == "2"
    # the value lives in the drone, not in the client: a new connection reads it back
    with SyncCrazyflie(u) as scf:
        scf.wait_for_params()
        assert float(scf.cf.param.get_value("posCtlPid.xVelMax")) == pytest.approx(0.7)


def test_reset_estimator_returns_and_variance_settles(sim):
    """cflib's reset_estimator waits for ten 500 ms variance samples within its threshold: in
    lockstep (firmware time ticked by a thread, faster than real time), within 12 s of it."""
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf, ticking(sim):
        t0 = sim.now()
        reset_estimator(scf)
        assert sim.now() - t0 < 12.0
        rows = log_block(scf, ["kalman.varPX", "kalman.varPY", "kalman.varPZ"], 100, count=3)
        assert all(v < 1e-3 for v in rows[-1][1].values())


# ------------------------------------------------------------------- arming / flight
def test_arming_and_supervisor_bits(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        sup = scf.cf.supervisor
        assert not sup.is_armed and sup.can_be_armed and not sup.is_locked
        arm(scf.cf)
        assert fresh(scf.cf).can_fly and not sup.is_flying
        # unarmed drones do not take off: disarm, command a climb, stay on the ground
        sup.send_arming_request(False)
        run(sim, 0.15)
        assert not fresh(scf.cf).is_armed
        run(sim, 0.5, lambda: scf.cf.commander.send_velocity_world_setpoint(0, 0, 0.5, 0))
        assert sim.true_state(u)["pos"][2] == 0.0


def test_hl_takeoff_go_to_land(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        arm(cf)
        hl = cf.high_level_commander
        hl.takeoff(0.5, 1.0)
        run(sim, 1.8)                   # the firmware PID trails the planner by ~0.4 s
        s = sim.true_state(u)
        assert s["flying"] and s["pos"][2] == pytest.approx(0.5, abs=0.05)
        assert fresh(cf).hl_control_active
        hl.go_to(0.8, -0.3, 0.6, 0.0, 1.2)
        run(sim, 1.6)
        x, y, z = sim.true_state(u)["pos"]
        assert (x, y, z) == pytest.approx((0.8, -0.3, 0.6), abs=0.06)
        hl.go_to(-0.3, 0.0, 0.0, 0.0, 0.8, relative=True)
        run(sim, 1.1)
        assert sim.true_state(u)["pos"][0] == pytest.approx(0.5, abs=0.06)
        hl.land(0.0, 1.0)
        run(sim, 1.5)
        s = sim.true_state(u)
        assert s["pos"][2] < 0.02 and not s["flying"] and not s["motors_on"]
        assert s["pos"][:2] == pytest.approx((0.5, -0.3), abs=0.08)
        assert not s["crashed"] and not s["locked"]


def test_velocity_world_setpoints_at_100hz():
    """In lockstep (simulated time: one setpoint per 10 ms tick), so a loaded machine cannot
    stretch the streaming against the flight model."""
    r = MockRadio(seed=1, lockstep=True)
    try:
        (u,) = start(r)
        with SyncCrazyflie(u) as scf:
            cf = scf.cf
            arm(cf)

            def fly(seconds, vx, vy, vz):
                for _ in range(round(seconds / r.tick_s)):
                    cf.commander.send_velocity_world_setpoint(vx, vy, vz, 0)
                    r.step()
            fly(0.4 / 0.5 + 0.5, 0, 0, 0.5)               # takeoff_by_velocity's profile
            fly(0.3, 0, 0, 0)
            assert r.true_state(u)["pos"][2] == pytest.approx(0.4 + 0.1, abs=0.12)
            fly(1.0, 0.5, -0.2, 0)
            x0 = r.true_state(u)["pos"]
            fly(0.5, 0.5, -0.2, 0)
            s = r.true_state(u)
            assert s["vel"][:2] == pytest.approx((0.5, -0.2), abs=0.05)
            assert (s["pos"][0] - x0[0]) == pytest.approx(0.25, abs=0.04)
            # and the estimate the station logs agrees with the truth
            got = []
            lc = LogConfig("t", 10)
            for n in ("stateEstimate.vx", "stateEstimate.x"):
                lc.add_variable(n)
            lc.data_received_cb.add_callback(lambda ts, d, _: got.append(d))
            cf.log.add_config(lc)
            lc.start()
            for _ in range(200):                          # at most 2 s of simulated time
                cf.commander.send_velocity_world_setpoint(0.5, -0.2, 0, 0)
                r.step()
                r.wait_quiet()                            # cflib has handled what this tick sent
                if got:
                    break
            assert got, "no log packet in 2 s of simulated time"
            assert got[0]["stateEstimate.vx"] == pytest.approx(0.5, abs=0.1)
            # a yaw rate (hover setpoint, as MotionCommander.turn_left sends it): 72 deg/s, 1.25 s
            z = r.true_state(u)["pos"][2]
            for _ in range(125):
                cf.commander.send_hover_setpoint(0, 0, 72.0, z)
                r.step()
            for _ in range(30):
                cf.commander.send_hover_setpoint(0, 0, 0.0, z)
                r.step()
            assert r.true_state(u)["yaw"] == pytest.approx(90.0, abs=5.0)
    finally:
        r.close()


def test_watchdog_levels_then_stops_and_locks(sim):
    """In lockstep: the watchdog's levels at 0.3 / 1.2 / 2.4 s of firmware time without a
    setpoint, however long the machine takes to get there."""
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        arm(cf)
        takeoff_by_velocity_sim(sim, cf, 0.5)
        run(sim, 0.6, lambda: cf.commander.send_velocity_world_setpoint(0.4, 0, 0, 0))
        # setpoints stop: the last one holds for 500 ms ...
        run(sim, 0.3)
        s = sim.true_state(u)
        assert s["vel"][0] == pytest.approx(0.4, abs=0.06) and s["motors_on"]
        v_held = s["vel"][0]
        # ... then it levels out (no more tilt: it drifts, slowing down) but keeps flying
        run(sim, 0.9)
        s = sim.true_state(u)
        assert s["motors_on"] and s["pos"][2] > 0.3 and s["vel"][0] < 0.4
        assert s["vel"][0] < v_held - 0.02       # slower than while the setpoint held
        assert not fresh(cf).is_locked
        # after 2 s without setpoints the motors stop and it locks until reboot
        run(sim, 1.2)
        s = sim.true_state(u)
        assert not s["motors_on"] and s["locked"]
        run(sim, 0.4)
        assert sim.true_state(u)["pos"][2] == 0.0
        assert fresh(cf).is_locked and not cf.supervisor.can_fly
        cf.supervisor.send_arming_request(True)
        run(sim, 0.15)
        assert not fresh(cf).is_armed
    sim.reboot(u)
    assert not sim.true_state(u)["locked"]


def test_hl_commander_resting_drone_has_no_watchdog(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        arm(scf.cf)
        scf.cf.high_level_commander.takeoff(0.3, 0.5)
        run(sim, 2.7)                         # no low-level setpoints at all: HL keeps it up
        s = sim.true_state(u)
        assert s["motors_on"] and not s["locked"] and s["pos"][2] == pytest.approx(0.3, abs=0.05)
        scf.cf.high_level_commander.stop()
        run(sim, 0.1)
        assert not sim.true_state(u)["motors_on"]


def test_low_level_setpoints_override_hl_until_notify_stop(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        arm(cf)
        takeoff_by_velocity_sim(sim, cf, 0.4)
        z0 = sim.true_state(u)["pos"][2]
        cf.high_level_commander.go_to(0.0, 0.2, 1.2, 0.0, 0.5)       # ignored: low-level holds priority
        run(sim, 0.6, lambda: cf.commander.send_velocity_world_setpoint(0, 0, 0, 0))
        assert sim.true_state(u)["pos"][2] == pytest.approx(z0, abs=0.05)
        cf.commander.send_notify_setpoint_stop()
        cf.high_level_commander.land(0.0, 0.8)
        run(sim, 1.2)
        s = sim.true_state(u)
        assert s["pos"][2] < 0.02 and not s["motors_on"] and not s["locked"]


def test_emergency_stop_cuts_motors_and_locks(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        arm(cf)
        cf.high_level_commander.takeoff(0.4, 0.6)
        run(sim, 0.8)
        assert sim.true_state(u)["flying"]
        cf.supervisor.send_emergency_stop()
        run(sim, 0.5)
        s = sim.true_state(u)
        assert not s["motors_on"] and s["locked"] and s["pos"][2] == 0.0
        assert fresh(cf).is_locked


def test_position_setpoints_and_close_link_stops_motors(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        arm(cf)
        run(sim, 2.0, lambda: cf.commander.send_position_setpoint(0.3, 0.5, 0.5, 90.0))
        s = sim.true_state(u)
        assert s["pos"] == pytest.approx((0.3, 0.5, 0.5), abs=0.06)
        assert s["yaw"] == pytest.approx(90.0, abs=5.0)
    # cflib's close_link sends a zero-thrust RPYT setpoint: a real Crazyflie drops
    run(sim, 0.6)
    assert not sim.true_state(u)["motors_on"]


def test_swarm_parallel_safe_with_six_drones(radio, tmp_path):
    uris = start(radio, n=6)
    factory = CachedCfFactory(rw_cache=str(tmp_path))
    with Swarm(uris, factory=factory) as swarm:
        positions = swarm.get_estimated_positions()
        for k, u in enumerate(uris):
            assert (positions[u].x, positions[u].y) == pytest.approx((0.5 * k, 0.2), abs=0.02)
        swarm.parallel_safe(lambda scf: arm(scf.cf))
        swarm.parallel_safe(lambda scf: scf.cf.high_level_commander.takeoff(0.4, 0.8))
        time.sleep(1.6)                 # the firmware PID trails the planner by ~0.4 s
        assert all(radio.true_state(u)["pos"][2] == pytest.approx(0.4, abs=0.05) for u in uris)
        swarm.parallel_safe(lambda scf: scf.cf.high_level_commander.land(0.0, 0.8))
        time.sleep(1.1)
        assert all(not radio.true_state(u)["flying"] for u in uris)


# -------------------------------------------------------------------------- faults
def test_fault_link_drop_reports_connection_lost(sim, toc_cache):
    """In lockstep: the drop comes 0.6 s of firmware time after the connect, however long the
    connect and arming took on the machine."""
    (u,) = start(sim, faults=FaultConfig(link_drop_at_s=0.6))
    lost = threading.Event()
    with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:
        scf.cf.connection_lost.add_callback(lambda uri, msg: lost.set())
        arm(scf.cf)
        scf.cf.high_level_commander.takeoff(0.4, 0.5)
        run(sim, 0.5)
        assert not lost.is_set()
        run(sim, 0.5)
        assert lost.wait(2.0)
    # the drone keeps flying its last HL plan (no setpoints needed) but is unreachable
    assert sim.true_state(u)["flying"]
    cf = Crazyflie()
    failed = threading.Event()
    cf.connection_failed.add_callback(lambda uri, msg: failed.set())
    cf.open_link(u)
    run(sim, 0.3)
    assert failed.wait(2.0)
    cf.close_link()


def test_fault_downlink_loss_drops_log_packets(toc_cache):
    """Loss is measured against the packets' own firmware timestamps (one per 10 ms period), in
    lockstep (simulated time, 300 ticks): a loaded machine once starved the wall-clock simulation
    of log periods (the lossless drone got 82 % of them) and cannot now."""
    r = MockRadio(seed=1, lockstep=True)
    try:
        r.add_drone(uri(1), position=(0, 0, 0), faults=FaultConfig(downlink_loss=0.3))
        r.add_drone(uri(2), position=(1, 0, 0))
        r.install()
        received = {}
        for u in (uri(1), uri(2)):
            with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:
                lc = LogConfig("v", 10)
                lc.add_variable("pm.vbat", "float")
                stamps = []
                lc.data_received_cb.add_callback(lambda ts, d, lc, s=stamps: s.append(ts))
                scf.cf.log.add_config(lc)
                lc.start()
                for _ in range(500):       # create/start may need cflib's resends (a wall-clock
                    r.step()               # timer): tick slowly until the stream is there
                    r.wait_quiet()
                    if stamps:
                        break
                    time.sleep(0.01)
                assert stamps, f"{u}: no log packet within 500 ticks of lc.start()"
                for _ in range(300):       # counted from the first packet's own timestamp
                    r.step()
                    r.wait_quiet()
                lc.stop()
            periods = (stamps[-1] - stamps[0]) // 10 + 1          # packets the firmware sent
            assert periods >= 150, f"{u}: only {periods} log periods"
            received[u] = len(stamps) / periods
        assert received[uri(2)] >= 0.95
        # 0.7 expected; +-0.15 is > 4 standard deviations of a binomial over >= 150 packets
        assert 0.55 < received[uri(1)] / received[uri(2)] < 0.85
    finally:
        r.close()


def test_heavy_loss_or_latency_never_hangs_the_connect(toc_cache):
    """cflib sends the protocol-version handshake (link service, platform) once, without a
    resend timer: a loss fault that dropped it left SyncCrazyflie waiting forever (found by
    running the suite under CPU load; each of seeds 0..5 hung before the fix). Over a Crazyradio
    the link layer retries it until acked; the mock spares it. Seeds 0..2 at 60 % loss each way,
    and a 40 ms (+ 5 ms jitter) latency link, each its own radio and drone, connect side by side:
    each waits ~10-15 s (cflib's 0.2 s resend timers; ~170 round trips at 80 ms) on ~1 CPU s, so
    together they take the wall time of one. The bound only tells a hang (forever, before the
    fix) from a slow connect: 60 s, as side by side on a loaded machine one took 27 s."""
    lossy = FaultConfig(uplink_loss=0.6, downlink_loss=0.6)
    links = {f"loss seed {seed}": (seed, lossy) for seed in range(3)}
    links["latency 40 ms"] = (3, FaultConfig(latency_ms=40.0, jitter_ms=5.0))
    radios = []
    try:
        done = {name: threading.Event() for name in links}
        for k, (seed, faults) in enumerate(links.values()):
            radios.append(MockRadio(seed=seed))
            radios[-1].add_drone(uri(k + 1), faults=faults)
            radios[-1].install()

        def connect(k, name):
            with SyncCrazyflie(uri(k + 1), cf=Crazyflie(rw_cache=toc_cache)):
                done[name].set()
        for k, name in enumerate(links):
            threading.Thread(target=connect, args=(k, name), daemon=True).start()
        deadline = time.monotonic() + 60.0
        pending = [name for name in links if not done[name].wait(max(0.0, deadline - time.monotonic()))]
        assert not pending, f"{pending}: connect still pending after 60 s"
    finally:
        for r in radios:
            r.close()


def test_fault_uplink_loss_seen_in_crtp_rx_rate(toc_cache):
    """In lockstep, one setpoint per simulated 10 ms tick, cflib's wall-clock ping stopped: the
    firmware's 1 s rxRate window then holds exactly 100 sent setpoints, about half of which arrive
    at 50 % uplink loss. (Streamed against the wall clock, a starved sender caught up in bursts and
    a loaded CI machine counted 191 in one window.)"""
    r = MockRadio(seed=1, lockstep=True)
    try:
        (u,) = start(r, faults=FaultConfig(uplink_loss=0.5))
        with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:  # cflib resends lost requests
            cf = scf.cf
            cf.link_statistics.latency.stop()
            lc = LogConfig("rx", 100)
            lc.add_variable("crtp.rxRate")
            cf.log.add_config(lc)
            got = []
            lc.data_received_cb.add_callback(lambda ts, d, lc: got.append(d["crtp.rxRate"]))
            lc.start()

            def tick():
                cf.commander.send_setpoint(0, 0, 0, 0)
                r.step()
                r.wait_quiet()
            for _ in range(500):           # create/start may need cflib's resends (a wall-clock
                tick()                     # timer): tick slowly until the stream is there
                if got:
                    break
                time.sleep(0.01)
            assert got, "no crtp.rxRate log packet within 500 ticks of lc.start()"
            for _ in range(250):           # rxRate is a 1 s window: let two fill with setpoints
                tick()
    finally:
        r.close()
    # 100 setpoints per window, each lost with p = 0.5: 50 +- 5 (1 sigma)
    assert 30 <= got[-1] <= 70, got[-5:]


def test_fault_latency_shows_in_cflib_ping(radio, toc_cache):
    """The fault is set once connected (as the fault campaign sets its loss bursts): a connect
    at 40 ms is ~170 round trips, ~14 s of waiting, and test_heavy_loss_or_latency_never_hangs_
    the_connect makes one. Real time: cflib's ping is stamped with wall time."""
    (u,) = start(radio)
    with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:
        radio.drones[0].faults = FaultConfig(latency_ms=40.0, jitter_ms=5.0)
        t0 = time.monotonic()
        rows = log_block(scf, ["pm.vbat"], 10, count=5)
        assert rows
        time.sleep(1.2)
        assert scf.cf.link_statistics.latency.latency >= 75.0     # round trip, ms
        assert time.monotonic() - t0 > 0.08


def collect(r, scf, names, seconds, period_ms=10):
    """Lockstep: log `names` for `seconds` of firmware time; returns [(firmware ms, data)]."""
    lc = LogConfig("c", period_ms)
    for n in names:
        lc.add_variable(n)
    rows = []
    lc.data_received_cb.add_callback(lambda ts, d, c: rows.append((ts, d)))
    scf.cf.log.add_config(lc)
    lc.start()
    run(r, seconds)
    lc.stop()
    return rows


def test_fault_latency_starts_at_latency_at_s(sim, toc_cache):
    """latency_at_s: the latency fault starts that long after the link first opened; before it
    log packets arrive in the tick they are stamped, after it latency_ms later (lockstep: to the
    tick, the same on every run)."""
    (u,) = start(sim, faults=FaultConfig(latency_ms=50.0, latency_at_s=1.0))
    with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:
        t_open = sim.drones[0].first_open
        lc = LogConfig("lag", 20)
        lc.add_variable("pm.vbat")
        lags = []          # (firmware stamp s since the link opened, arrival - stamp s)
        lc.data_received_cb.add_callback(
            lambda ts, d, c: lags.append((ts / 1000.0 - t_open, sim.now() - ts / 1000.0)))
        scf.cf.log.add_config(lc)
        lc.start()
        run(sim, 2.0)
        lc.stop()
    before = [lag for t, lag in lags if t < 0.95]
    after = [lag for t, lag in lags if t > 1.05]
    assert len(before) > 10 and len(after) > 10, lags
    assert max(before) < 0.011, before                     # within the tick it was sent
    assert all(0.049 <= lag < 0.061 for lag in after), after
    with pytest.raises(UserError, match="latency_at_s"):
        FaultConfig(latency_ms=10.0, latency_at_s=-1.0)


def test_fault_lighthouse_dropout_freezes_estimate(sim, toc_cache):
    (u,) = start(sim, faults=FaultConfig(lighthouse_dropout_at_s=1.2, lighthouse_dropout_s=1.0))
    with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:
        rows = collect(sim, scf, ["stateEstimate.x", "kalman.varPX", "lighthouse.bsReceive"], 3.0, 20)
    rx = [d["lighthouse.bsReceive"] for _, d in rows]
    assert rx[0] > 0 and 0 in rx and rx[-1] > 0          # before, during, after the dropout
    out = [d for _, d in rows if d["lighthouse.bsReceive"] == 0]
    first_out = rx.index(0)
    before = rows[first_out - 1][1]
    assert len({d["stateEstimate.x"] for d in out}) == 1   # the estimate is frozen
    assert out[-1]["kalman.varPX"] > 100 * before["kalman.varPX"]   # and its variance grows
    after = [d for _, d in rows[first_out + len(out):]]
    assert len({d["stateEstimate.x"] for d in after}) > 1 and after[-1]["kalman.varPX"] < 1e-3


def test_fault_low_battery(sim, toc_cache):
    (u,) = start(sim, faults=FaultConfig(low_battery_at_s=1.2))
    with SyncCrazyflie(u, cf=Crazyflie(rw_cache=toc_cache)) as scf:
        rows = collect(sim, scf, ["pm.vbat", "pm.state", "pm.batteryLevel"], 2.0, 50)
    states = [d["pm.state"] for _, d in rows]
    assert states[0] == 0 and rows[0][1]["pm.vbat"] > 4.0
    assert states[-1] == 3 and rows[-1][1]["pm.vbat"] < 3.2 and rows[-1][1]["pm.batteryLevel"] < 10


def test_battery_drains_with_flight(sim):
    (u,) = start(sim)
    v0 = sim.true_state(u)["battery_v"]
    with SyncCrazyflie(u) as scf:
        arm(scf.cf)
        scf.cf.high_level_commander.takeoff(0.3, 0.5)
        run(sim, 1.0)
        flying_v = sim.true_state(u)["battery_v"]
        scf.cf.high_level_commander.land(0.0, 0.5)
        run(sim, 0.8)
    rest_v = sim.true_state(u)["battery_v"]
    assert flying_v < v0 - 0.1              # sag under load
    assert rest_v < v0                      # and a little charge is gone


def test_fault_config_validation():
    with pytest.raises(UserError, match="uplink_loss"):
        FaultConfig(uplink_loss=1.5)
    with pytest.raises(UserError, match="latency_ms"):
        FaultConfig.from_dict({"latency_ms": -1})
    with pytest.raises(UserError, match="bogus"):
        FaultConfig.from_dict({"bogus": 1})
    assert FaultConfig.from_dict({"link_drop_at_s": 2}).link_drop_at_s == 2
    assert math.isinf(FaultConfig().lighthouse_dropout_s)


def test_hover_and_full_state_setpoints(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        arm(cf)
        run(sim, 1.5, lambda: cf.commander.send_position_setpoint(0.0, 0.2, 0.5, 90.0))
        # hover: body-frame velocity; with yaw 90 deg, body +x is world +y
        run(sim, 1.2, lambda: cf.commander.send_hover_setpoint(0.3, 0.0, 0.0, 0.6))
        s = sim.true_state(u)
        assert s["vel"][1] == pytest.approx(0.3, abs=0.05) and abs(s["vel"][0]) < 0.05
        assert s["pos"][2] == pytest.approx(0.6, abs=0.05)
        # full state: position + velocity feedforward (yaw from the quaternion, here 0)
        run(sim, 2.0, lambda: cf.commander.send_full_state_setpoint(
            (0.4, 0.4, 0.7), (0, 0, 0), (0, 0, 0), (0, 0, 0, 1), 0, 0, 0))
        s = sim.true_state(u)
        assert s["pos"] == pytest.approx((0.4, 0.4, 0.7), abs=0.06)
        assert abs(s["yaw"]) < 10.0
        cf.commander.send_stop_setpoint()              # motors off: it drops
        run(sim, 0.6)
        s = sim.true_state(u)
        assert not s["motors_on"] and s["pos"][2] == 0.0


def test_disarm_in_flight_crash_and_recovery(sim):
    (u,) = start(sim)
    with SyncCrazyflie(u) as scf:
        sup = scf.cf.supervisor
        arm(scf.cf)
        scf.cf.high_level_commander.takeoff(0.9, 0.9)
        run(sim, 1.2)
        sup.send_arming_request(False)                 # motors stop in the air
        run(sim, 0.7)
        s = sim.true_state(u)
        assert s["pos"][2] == 0.0 and s["crashed"]     # ~4.2 m/s impact
        assert fresh(scf.cf).is_crashed and not sup.can_be_armed and not sup.is_locked
        sup.send_crash_recovery_request()
        run(sim, 0.15)
        assert not fresh(scf.cf).is_crashed and sup.can_be_armed
        arm(scf.cf)


def test_emergency_stop_watchdog_and_localization_estop(sim):
    uris = start(sim, n=2)
    with SyncCrazyflie(uris[0]) as scf:
        scf.cf.supervisor.send_emergency_stop_watchdog()
        run(sim, 0.5)
        assert not fresh(scf.cf).is_locked            # still within its 1 s
        run(sim, 0.8)
        assert fresh(scf.cf).is_locked                # not refreshed: stopped
    with SyncCrazyflie(uris[1]) as scf:
        pk = CRTPPacket()                              # cflib's legacy localization e-stop packet
        pk.set_header(CRTPPort.LOCALIZATION, 1)
        pk.data = struct.pack("<B", 3)
        scf.cf.send_packet(pk)
        run(sim, 0.2)
        assert fresh(scf.cf).is_locked


def test_param_set_by_name_and_estimator_reset(radio):
    (u,) = start(radio)
    with SyncCrazyflie(u) as scf:
        cf = scf.cf
        scf.wait_for_params()
        cf.param.set_value_raw("led.bitmask", 0x08, 7)      # MISC set-by-name, uint8
        time.sleep(0.1)
        read = threading.Event()
        cf.param.add_update_callback(group="led", name="bitmask", cb=lambda n, v: read.set())
        cf.param.request_param_update("led.bitmask")        # read back from the drone
        assert read.wait(2.0) and cf.param.get_value("led.bitmask") == "7"
        before = log_block(scf, ["kalman.varPX"], 10, count=1)[0][1]["kalman.varPX"]
        cf.param.set_value("kalman.resetEstimation", 1)
        time.sleep(0.05)
        after = log_block(scf, ["kalman.varPX"], 10, count=1)[0][1]["kalman.varPX"]
        assert before < 1e-3 < after                     # the reset re-opens the variances


def test_cflib_position_hl_commander(radio):
    from cflib.positioning.position_hl_commander import PositionHlCommander
    (u,) = start(radio)
    with SyncCrazyflie(u) as scf:
        arm(scf.cf)
        with PositionHlCommander(scf, default_height=0.5, default_velocity=0.8,
                                 controller=PositionHlCommander.CONTROLLER_PID) as pc:
            pc.go_to(0.8, 0.8)
            time.sleep(1.5)             # the firmware PID trails a go_to by ~v/2 m, then settles
            assert radio.true_state(u)["pos"] == pytest.approx((0.8, 0.8, 0.5), abs=0.06)
        time.sleep(0.3)
        s = radio.true_state(u)
        assert not s["flying"] and not s["crashed"] and s["pos"][:2] == pytest.approx((0.8, 0.8), abs=0.06)


@pytest.mark.slow
def test_cflib_motion_commander(radio):
    from cflib.positioning.motion_commander import MotionCommander
    (u,) = start(radio)
    with SyncCrazyflie(u) as scf:
        arm(scf.cf)
        mc = MotionCommander(scf, default_height=0.4)
        mc.take_off(velocity=0.5)                    # (its default 0.2 m/s: 2 s up, 2 s down)
        try:
            mc.forward(0.5, velocity=0.5)
            x = radio.true_state(u)["pos"][0]
            assert 0.3 < x < 0.6                     # velocity-loop lag: a little short, as real
            mc.turn_left(90)
            # MotionCommander times the turn on its own wall-clock thread: on a loaded machine the
            # wall-clock simulation lost up to ~20 deg of it (69, 83 deg seen); the exact yaw-rate
            # integration is checked in lockstep in test_velocity_world_setpoints_at_100hz
            assert 60.0 < radio.true_state(u)["yaw"] < 100.0
        finally:
            mc.land(velocity=0.5)
        time.sleep(0.5)
        assert not radio.true_state(u)["flying"]


def test_closing_the_radio_is_a_lost_link_for_open_clients():
    r = MockRadio(seed=0)
    r.add_drone(uri(1))
    r.install()
    lost = threading.Event()
    scf = SyncCrazyflie(uri(1))
    scf.open_link()
    scf.wait_for_params()                      # (cflib's param thread races a mid-download loss)
    scf.cf.connection_lost.add_callback(lambda u, msg: lost.set())
    r.close()                                  # like powering the drone off
    assert lost.wait(2.0)
    assert all(c.__name__ != "MockRadioDriver" for c in cflib.crtp.CLASSES)
    scf.close_link()
