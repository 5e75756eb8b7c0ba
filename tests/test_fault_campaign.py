"""The fault campaign: seeded random scenarios, each a whole lockstep flight through cflib and the
mock radio, each checked against what the operator is promised.

Scenarios (drawn from one seeded generator, so the list is the same on every run): Ctrl-C and a
second Ctrl-C in every phase (connect, parameters, preflight, arming, takeoff, flock, hover,
landing), link loss of one or several drones, Lighthouse loss, low battery, a geofence breach,
packet-loss bursts and a policy that outputs NaN. Every scenario asserts:
- every drone is on the ground with its motors off once the firmware's own watchdog had its 2 s
  (checked on the mock's ground truth), and before takeoff: nothing ever left the ground, nothing
  stays armed;
- the exit code, and summary.json written with what happened (reason, events, exit code);
- no traceback (run() returns, no traceback.txt, no 'internal error');
- on ground truth no drone crashed and no two touched (the mock's contacts), and summary.json's
  `landed` counts exactly the drones confirmed down.
Beyond the drawn list: every landing (planned, operator, safety) with 30 % uplink loss on every
drone from takeoff on, loss bursts during the landing, latency with jitter (also reproducible:
same seed, same ticks.csv), a disk that fills in flight, and SIGTERM / SIGHUP / SIGQUIT.
The faults are injected at simulated moments (clock hooks), the interrupts as the signal handler
does (FlightRunner.request_stop), so each scenario is the same flight on every run.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from groundtruth import judge, settle_on_the_ground  # noqa: E402 -- tests/ is on sys.path (conftest)
from crazyflock.radio.testflights import (CAMPAIGN_DRONES as DRONES, JITTER_DELAY_LIMIT_MS,  # noqa: E402
                                          JITTER_LINK, JITTER_SEED, campaign_flight, linear_policy)

EARLY = ("connect", "params", "preflight", "arm")
AIRBORNE = ("takeoff", "flock", "hover", "land")
# simulated seconds from the first connect (lockstep: connect and parameters take no simulated
# time): preflight ~5.9 s, arming 0.15 s, takeoff 1.5 + 0.3 s from 6.05 s, flock 1.7 s, hover 1 s
T_AIR = (6.3, 9.3)               # takeoff and flock


@dataclass
class Scenario:
    kind: str
    seed: int
    phase: str = ""
    t: float = 0.0                    # simulated s (faults) or delay after the phase began (Ctrl-C)
    t2: float = 0.0                   # second Ctrl-C: after the first
    drones: list = field(default_factory=list)
    p: float = 0.0                    # loss probability / geofence side
    dur: float = 0.0
    action: str = "stop"

    def __str__(self):
        bits = [self.kind, self.phase, f"t{self.t:.2f}" if self.t else "",
                "d" + "".join(map(str, self.drones)) if self.drones else "", f"s{self.seed}"]
        return "-".join(b for b in bits if b)


def scenarios(seed: int = 12) -> list[Scenario]:
    rng = np.random.default_rng(seed)
    out = []
    u = lambda a, b: round(float(rng.uniform(a, b)), 2)  # noqa: E731
    delay = {"takeoff": (0.05, 1.7), "flock": (0.1, 1.6), "hover": (0.05, 0.9), "land": (0.05, 0.6)}
    for phase in EARLY + AIRBORNE:
        t = u(0.1, 5.5) if phase == "preflight" else (u(*delay[phase]) if phase in delay else 0.0)
        out.append(Scenario("sigint", len(out), phase, t))
        t = u(0.1, 5.5) if phase == "preflight" else (u(*delay[phase]) if phase in delay else 0.0)
        out.append(Scenario("sigint2", len(out), phase, t, t2=u(0.05, 0.5)))
    for _ in range(6):
        k = int(rng.choice([1, 1, 2, 4]))
        out.append(Scenario("linkdrop", len(out), t=u(*T_AIR),
                            drones=sorted(rng.choice(len(DRONES), k, replace=False).tolist())))
        out.append(Scenario("lighthouse", len(out), t=u(*T_AIR), drones=[int(rng.integers(len(DRONES)))],
                            action=str(rng.choice(["stop", "land"]))))
        out.append(Scenario("lowbatt", len(out), t=u(6.3, 8.3), drones=[int(rng.integers(len(DRONES)))]))
        out.append(Scenario("geofence", len(out), p=float(rng.choice([-1.0, 1.0]))))
        out.append(Scenario("lossburst", len(out), t=u(6.3, 10.0), p=u(0.5, 1.0), dur=u(0.1, 1.0),
                            drones=sorted(rng.choice(len(DRONES), int(rng.integers(1, 3)),
                                                     replace=False).tolist())))
        out.append(Scenario("nan", len(out), t=float(rng.integers(1, 250)),
                            drones=[int(rng.integers(len(DRONES)))]))
    return out


SCENARIOS = scenarios()


class NaNPolicy:
    """The flight's policy, but drone i's output turns NaN from call k on."""

    def __init__(self, inner, i: int, k: int):
        self.inner, self.i, self.k, self.calls = inner, i, k, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, *a, **kw):
        u = np.array(self.inner.step(*a, **kw))
        self.calls += 1
        if self.calls >= self.k:
            u[self.i] = np.nan
        return u


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The campaign's flight (short: the faults matter, not the path) and its policy, loaded once
    (every flight resets it when flocking starts)."""
    import yaml

    from crazyflock.station.config import load_flight

    d = tmp_path_factory.mktemp("campaign")
    path = campaign_flight(d, linear_policy(d / "linear.onnx"))   # DRONES of six_obstacle
    return d, yaml.safe_load(path.read_text()), load_flight(path).runner


def _flight_file(d: Path, spec: dict, sc: Scenario) -> Path:
    import copy

    import yaml

    spec = copy.deepcopy(spec)
    uris = [dr["uri"] for dr in spec["drones"]]
    faults = {}
    if sc.kind == "linkdrop":
        faults = {uris[i]: {"link_drop_at_s": sc.t} for i in sc.drones}
    elif sc.kind == "lighthouse":
        faults = {uris[i]: {"lighthouse_dropout_at_s": sc.t, "lighthouse_dropout_s": 30.0}
                  for i in sc.drones}
        spec["safety"]["on_position_lost"] = sc.action
    elif sc.kind == "lowbatt":
        faults = {uris[i]: {"low_battery_at_s": sc.t} for i in sc.drones}
    elif sc.kind == "geofence":       # the leader heads for the fence: the flock crosses it
        spec["arena"]["max" if sc.p > 0 else "min"][1] = 0.5 * sc.p
        spec["leader"]["waypoints"] = [[1.6, 0.45 * sc.p]]
    spec["dry_run"]["drones"] = faults
    spec["dry_run"]["seed"] = sc.seed
    path = d / f"{sc}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


class Harness:
    """Injects the scenario's interrupts and bursts at their moments; tracks the highest drone."""

    MARKS = {"params": "connected ", "arm": "arming ", "takeoff": "takeoff to ",
             "flock": "flocking behind", "hover": "hovering", "land": "landing all drones"}

    def __init__(self, sc: Scenario, radio, clock):
        self.sc, self.radio, self.clock = sc, radio, clock
        self.runner = None
        self.fire_at: list[float] = []        # simulated times of pending interrupts
        self.max_z = 0.0
        self.marked = False
        self.contact = False                  # two drones touched (ground truth)
        self.cut: dict[int, tuple[float, float]] = {}   # drone -> true (z, vz) as its motors last
        #                                                   stopped (a caught drone's restart)
        self._was = None                      # last tick's (motors on, z, vz)
        self.signame = "SIGINT"               # what the interrupts are
        self.uplink_from_takeoff = 0.0        # uplink loss on every drone once takeoff begins
        self.landing_loss = 0.0               # uplink loss on every drone once the landing begins
        if sc.kind.startswith("sigint") and sc.phase == "preflight":
            self.fire_at = [sc.t] + ([sc.t + sc.t2] if sc.kind == "sigint2" else [])
        clock.hooks.append(self.on_tick)

    def interrupts(self) -> int:
        return 2 if self.sc.kind == "sigint2" else 1

    def out(self, line: str) -> None:
        if self.uplink_from_takeoff and "takeoff to " in line:
            for dr in self.radio.drones:
                dr.faults.uplink_loss = self.uplink_from_takeoff
        if self.landing_loss and "landing all drones" in line:
            for dr in self.radio.drones:
                dr.faults.uplink_loss = self.landing_loss
        sc = self.sc
        mark = self.MARKS.get(sc.phase)
        if not sc.kind.startswith("sigint") or self.marked or mark is None or mark not in line:
            return
        self.marked = True
        if sc.phase in EARLY:                  # setup stages take no simulated time: at once
            for _ in range(self.interrupts()):
                self.runner.request_stop(self.signame)
        else:
            now = self.clock.now()
            self.fire_at = [now + sc.t] + ([now + sc.t + sc.t2] if sc.kind == "sigint2" else [])

    def on_tick(self, now: float) -> None:
        f = self.radio.f
        self.max_z = max(self.max_z, float(f.p[:, 2].max()))
        if not self.contact and f.p[:, 2].max() > 0.0:
            self.contact = bool(f.contacts(f.p, f.motors).any())
        on = np.asarray(f.motors, dtype=bool)
        if self._was is not None:
            for i in np.flatnonzero(self._was[0] & ~on):     # the last tick with its motors on
                self.cut[int(i)] = (float(self._was[1][i]), float(self._was[2][i]))   # the last stop
        self._was = (on.copy(), f.p[:, 2].copy(), f.v[:, 2].copy())
        while self.fire_at and now >= self.fire_at[0] - 1e-9:
            self.fire_at.pop(0)
            self.runner.request_stop(self.signame)
        sc = self.sc
        if sc.kind == "lossburst":
            on = sc.t <= now < sc.t + sc.dur
            for i in sc.drones:
                self.radio.drones[i].faults.downlink_loss = sc.p if on else 0.0

    def interrupt_mid_connect(self) -> threading.Thread:
        """A watcher thread: SIGINT once the first drone's firmware has handled some packets."""
        def watch():
            end = time.monotonic() + 30
            while self.radio.drones[0].rx_total < 5 + self.sc.seed * 3 and time.monotonic() < end:
                time.sleep(0.001)
            for _ in range(self.interrupts()):
                self.runner.request_stop(self.signame)
        th = threading.Thread(target=watch, daemon=True)
        th.start()
        return th


def fly_scenario(d: Path, spec: dict, policy, sc: Scenario, monkeypatch, setup=None, faults=None,
                 tag="", signame="SIGINT"):
    import cflib.crtp

    from crazyflock.radio import FaultConfig, MockRadio
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.config import load_flight
    from crazyflock.station.flight import FlightRunner

    monkeypatch.setenv("CRAZYFLOCK_TOC_CACHE", str(d / "toc"))
    path = _flight_file(d, spec, sc)
    if faults:                               # faults of every drone, from the flight file
        import yaml

        sp = yaml.safe_load(path.read_text())
        sp["dry_run"]["all"] = dict(faults)
        path = d / f"{sc}{tag}.yaml"
        path.write_text(yaml.safe_dump(sp, sort_keys=False))
    flight = load_flight(path, load_model=False)
    cflib.crtp.init_drivers()
    radio = MockRadio(seed=sc.seed, lockstep=True)
    for dr in flight.spec.drones:
        radio.add_drone(dr.uri, position=(*dr.start, 0.0), battery_v=flight.spec.dry_run.battery_v,
                        faults=FaultConfig.from_dict(flight.faults_for(dr.uri)))
    radio.install()
    clock = LockstepClock(radio)
    h = Harness(sc, radio, clock)
    h.signame = signame
    if setup is not None:
        setup(h)
    policy = NaNPolicy(policy, sc.drones[0], int(sc.t)) if sc.kind == "nan" else policy
    log = d / f"log_{sc}{tag}"
    try:
        runner = FlightRunner(flight, log, dry_run=True, out=h.out, clock=clock, policy=policy)
        h.runner = runner
        if sc.kind.startswith("sigint") and sc.phase == "connect":
            h.interrupt_mid_connect()
        code = runner.run()
        clock.hooks.clear()
        truth = settle_on_the_ground(radio, flight.uris, early=sc.kind.startswith("sigint")
                                     and sc.phase in EARLY)
    finally:
        radio.uninstall()
        radio.close()
    return code, runner, truth, h, log, flight.labels


def expected(sc: Scenario, labels) -> tuple[set, str | None]:
    """(allowed exit codes, a text the reason must contain)."""
    lab = [labels[i] for i in sc.drones]
    if sc.kind.startswith("sigint"):
        if sc.phase in EARLY:
            return {130}, "SIGINT before takeoff: nothing flew"
        if sc.phase == "land":
            return ({4} if sc.kind == "sigint2" else {0}), "flight complete"
        return ({4} if sc.kind == "sigint2" else {130}), "SIGINT received"
    return {
        "linkdrop": ({1}, lab[0] if len(lab) == 1 else None),
        "lighthouse": ({1}, f"{lab[0] if lab else ''}: position variance"),
        "lowbatt": ({1}, f"{lab[0] if lab else ''}: battery"),
        "geofence": ({1}, "geofence breach"),
        "lossburst": ({0, 1}, None),
        "nan": ({1}, f"non-finite policy output for {lab[0] if lab else ''}"),
    }[sc.kind]


def test_campaign_has_every_kind_and_phase():
    assert len(SCENARIOS) >= 50
    kinds = {sc.kind for sc in SCENARIOS}
    assert kinds == {"sigint", "sigint2", "linkdrop", "lighthouse", "lowbatt", "geofence",
                     "lossburst", "nan"}
    for kind in ("sigint", "sigint2"):
        assert {sc.phase for sc in SCENARIOS if sc.kind == kind} == set(EARLY + AIRBORNE)
    assert any(len(sc.drones) > 1 for sc in SCENARIOS if sc.kind == "linkdrop")
    assert len({str(sc) for sc in SCENARIOS}) == len(SCENARIOS)


@pytest.mark.parametrize("sc", SCENARIOS, ids=str)
def test_scenario_keeps_the_operators_promise(base, sc, monkeypatch):
    d, spec, policy = base
    code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch)
    s = json.loads((log / "summary.json").read_text())
    why = f"{sc}: code {code}, reason {s.get('reason')!r}, events {[e['text'] for e in s['events']][-8:]}"
    # no traceback, summary written with what happened
    assert not (log / "traceback.txt").exists(), (log / "traceback.txt").read_text()
    assert not str(s["reason"]).startswith(("internal error", "exception")), why
    assert s["exit_code"] == code and s["events"] and s["reason"], why
    codes, text = expected(sc, labels)
    assert code in codes, why
    if text is not None:
        assert text in s["reason"], why
    # the promise: every drone on the ground, motors off; none crashed but those stopped in the
    # air on purpose (emergency stop, position lost: stop) or whose link died (the watchdog)
    judge(s, truth, labels, h, why, fell_ok=code == 4 or sc.kind in ("linkdrop", "lighthouse"))
    if code == 4:
        assert any(e["text"].startswith("EMERGENCY STOP sent") for e in s["events"]), why
        n = len(labels)       # confirmed on each drone's motor telemetry before the flight ends
        assert any(e["text"] == f"emergency stop: motors off confirmed by telemetry on {n}/{n} drones"
                   for e in s["events"]) and s["motors_off_unconfirmed"] == [], why
        if sc.phase in ("flock", "hover"):         # stopped at altitude: listed, with positions
            assert set(s["motors_stopped_in_air"]) == set(labels), why
            assert set(s["motors_stopped_in_air_at"]) == set(labels) and s["landed"] == 0, why
    if sc.kind.startswith("sigint") and sc.phase in EARLY:
        assert s["took_off"] is False and h.max_z < 0.05, why
        assert not any(st["armed"] for st in truth), why
    else:
        assert s["took_off"] is True, why
    if sc.kind == "linkdrop":
        assert set(s["dropped_drones"]) == {labels[i] for i in sc.drones}, why
    if sc.kind == "lighthouse":
        assert s["dropped_drones"] == [labels[sc.drones[0]]], why
        # land: blind, by time, unless its keep-out (station/keepout.py) held a flying neighbour
        blind_stop = any(e["text"].startswith(f"{labels[sc.drones[0]]}: flying blind for")
                         for e in s["events"])
        key = "motors_stopped_in_air" if sc.action == "stop" or blind_stop else "stopped_by_time"
        assert s[key] == [labels[sc.drones[0]]], why
    if sc.kind == "lossburst":
        assert s["packets_lost"] > 0, why
    if sc.kind.startswith("sigint") and sc.phase == "land":
        assert any("received while landing" in e["text"] for e in s["events"]), why


class BuggyPolicy(NaNPolicy):
    """The flight's policy, but it raises from call k on (a bug in the tick)."""

    def step(self, *a, **kw):
        self.calls += 1
        if self.calls >= self.k:
            raise RuntimeError("policy bug")
        return self.inner.step(*a, **kw)


@pytest.mark.parametrize("second", [False, True], ids=["bug", "bug-then-second-sigint"])
def test_exception_in_the_loop_lands_and_is_recorded(base, monkeypatch, second):
    """A bug in the tick: every drone still lands (the emergency landing), summary.json says what
    happened, traceback.txt holds the trace; a second interrupt during that landing is an
    emergency stop, recorded."""
    d, spec, policy = base
    sc = Scenario("bug2" if second else "bug", 90 + second)
    buggy = BuggyPolicy(policy, 0, 60)
    harness = []
    if second:                                    # two interrupts 0.3 s after the bug
        orig = buggy.step

        def step(*a, **kw):
            try:
                return orig(*a, **kw)
            except RuntimeError:
                now = harness[0].clock.now()
                harness[0].fire_at = [now + 0.3, now + 0.35]
                raise
        buggy.step = step
    code, runner, truth, _, log, labels = fly_scenario(d, spec, buggy, sc, monkeypatch, harness.append)
    s = json.loads((log / "summary.json").read_text())
    assert "policy bug" in (log / "traceback.txt").read_text()
    assert s["exception"] == "RuntimeError('policy bug')" and s["reason"].startswith("exception")
    assert any(e["text"].startswith("exception in the flight loop") for e in s["events"])
    for lab, st in zip(labels, truth):
        assert not st["motors_on"] and st["pos"][2] < 0.05, (lab, st)
    if second:
        assert code == 4 and s["exit_code"] == 4
        assert any("EMERGENCY STOP sent to all drones (second interrupt during the emergency landing)"
                   in e["text"] for e in s["events"])
    else:
        assert code == 1 and s["exit_code"] == 1


# ---------------------------------------------------------------------- beyond the drawn list
LANDINGS = ("planned", "operator", "safety")


def _lossy_landing(base, monkeypatch, how: str, seed: int, loss: float = 0.3):
    """A whole flight with `loss` uplink loss on every drone from takeoff on, ended by the planned
    landing, a SIGINT while flocking, or a low battery (a safety landing)."""
    d, spec, policy = base
    kind = {"planned": "lossplanned", "operator": "losssigint", "safety": "lowbatt"}[how]
    sc = Scenario(kind, 200 + seed, t=7.0 if how == "safety" else 0.0, drones=[seed % len(DRONES)]
                  if how == "safety" else [])

    def setup(h):
        h.uplink_from_takeoff = loss
        if how == "operator":
            h.fire_at = [7.0 + 0.05 * seed]
    code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch, setup)
    s = json.loads((log / "summary.json").read_text())
    why = f"{how} s{seed}: code {code}, {s.get('reason')!r}, {[e['text'] for e in s['events']][-6:]}"
    assert code == {"planned": 0, "operator": 130, "safety": 1}[how], why
    judge(s, truth, labels, h, why)
    assert s["landed"] == len(DRONES) and not s["fallen"] and not s["not_disarmed"], why
    assert s["completed"] is (how == "planned"), why
    return s


@pytest.mark.parametrize("how", LANDINGS)
def test_every_landing_under_uplink_loss(base, monkeypatch, how):
    """30 % uplink loss on every drone: the land is re-sent until each drone's telemetry confirms
    it (one seed each here; test_every_landing_under_uplink_loss_10_seeds has ten)."""
    _lossy_landing(base, monkeypatch, how, 0)


@pytest.mark.slow
@pytest.mark.parametrize("how", LANDINGS)
@pytest.mark.parametrize("seed", range(1, 11))
def test_every_landing_under_uplink_loss_10_seeds(base, monkeypatch, how, seed):
    _lossy_landing(base, monkeypatch, how, seed)


def test_loss_during_the_landing(base, monkeypatch):
    """Heavy uplink loss (60 %) from the moment the landing begins: still every drone down."""
    d, spec, policy = base
    sc = Scenario("losslanding", 300)
    code, runner, truth, h, log, labels = fly_scenario(
        d, spec, policy, sc, monkeypatch, lambda h: setattr(h, "landing_loss", 0.6))
    s = json.loads((log / "summary.json").read_text())
    why = f"code {code}, {s.get('reason')!r}"
    assert code == 0 and s["landed"] == len(DRONES), why
    judge(s, truth, labels, h, why)


def test_latency_with_jitter_lands_and_is_reproducible(base, monkeypatch):
    """latency 150 ms + jitter 50 ms on every drone (both ways): the station measures the one-way
    delay (link.RoundTrip: echoes, RTT / 2), counts it in every state's age and leads the policy's
    inputs by it; judged on ground truth (no contact, every drone down, motors off), and the same
    seed flies the same flight (identical ticks.csv). Before the round trip: cf01 and cf04 touched
    (t = 11.01 s) while the summary said collisions 0. The default safety.max_link_delay_ms
    (30) refuses such a link at preflight (nothing flies); this flight raises it to 250 ms, as an
    operator who accepts the delay would."""
    import copy

    d, spec, policy = base
    sc = Scenario("jitter", JITTER_SEED)           # tools/flight_truth.py --case jitter flies it
    lat = dict(JITTER_LINK)
    code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch,
                                                       faults=lat, tag="-default")
    s = json.loads((log / "summary.json").read_text())
    assert code == 3 and s["took_off"] is False, s["reason"]
    assert all(not st["motors_on"] and st["pos"][2] < 0.05 for st in truth)
    spec = copy.deepcopy(spec)
    spec["safety"]["max_link_delay_ms"] = JITTER_DELAY_LIMIT_MS
    logs = []
    for tag in ("-a", "-b"):
        code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch,
                                                           faults=lat, tag=tag)
        s = json.loads((log / "summary.json").read_text())
        judge(s, truth, labels, h, s["reason"])
        assert code == 0 and s["landed"] == len(DRONES), s["reason"]
        assert all(150.0 <= ms <= 200.0 for ms in s["link_delay_ms"]), s["link_delay_ms"]
        logs.append((log / "ticks.csv").read_text())
    assert logs[0] == logs[1]


def test_emergency_stop_is_confirmed_on_telemetry(base, monkeypatch):
    """A second interrupt mid-flock, and from that moment the first drone's telemetry is lost
    (downlink 100 %): the others' emergency stops are confirmed by their motors reading 0; the
    first one's is re-sent every OFF_RETRY_S, never confirmed, given up after OFF_GIVE_UP_S and
    listed. Ground truth: every drone on the floor, motors off (the stop itself got through)."""
    from crazyflock.station.desk import OFF_GIVE_UP_S

    d, spec, policy = base
    sc = Scenario("sigint2", 320, "flock", 0.5, t2=0.2)

    def setup(h):
        def deaf(now):
            if h.runner is not None and h.runner.operator.emergency:
                h.radio.drones[0].faults.downlink_loss = 1.0
        h.clock.hooks.append(deaf)
    code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch, setup)
    s = json.loads((log / "summary.json").read_text())
    why = f"code {code}, {s.get('reason')!r}, {[e['text'] for e in s['events']][-6:]}"
    assert code == 4 and s["motors_off_unconfirmed"] == [labels[0]], why
    texts = [e["text"] for e in s["events"]]
    assert f"{labels[0]}: motors off not confirmed by its telemetry: re-sent" in texts, why
    assert (f"emergency stop: motors off confirmed by telemetry on {len(labels) - 1}/{len(labels)} "
            f"drones; never confirmed: {labels[0]}") in texts, why
    t_stop = next(e["t"] for e in s["events"] if e["text"].startswith("EMERGENCY STOP sent"))
    t_end = next(e["t"] for e in s["events"] if e["text"].startswith("emergency stop: motors off"))
    assert OFF_GIVE_UP_S - 0.05 <= t_end - t_stop <= OFF_GIVE_UP_S + 0.1, why   # simulated s
    assert s["handover_resends"]["motors_off"] >= 4, why
    judge(s, truth, labels, h, why, fell_ok=True)


def test_disk_full_in_flight_lands_and_says_why(base, monkeypatch):
    """ticks.csv's writes fail (ENOSPC) mid-flock: a safety landing, the flight goes on without the
    log, summary.json says why, nothing is disarmed in the air, every drone down."""
    import errno

    from crazyflock.station import flightlog

    class Full:
        def __init__(self, inner, after):
            self.inner, self.after = inner, after

        def write(self, text):
            self.after -= 1
            if self.after < 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.inner.write(text)

        def __getattr__(self, name):
            return getattr(self.inner, name)

    orig = flightlog.FlightLog.__init__

    def init(self, *a, **kw):
        orig(self, *a, **kw)
        self._f = Full(self._f, 300)            # 3 s of ticks after takeoff: mid-flock
    monkeypatch.setattr(flightlog.FlightLog, "__init__", init)
    d, spec, policy = base
    sc = Scenario("diskfull", 320)
    code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch)
    s = json.loads((log / "summary.json").read_text())
    why = f"code {code}, {s.get('reason')!r}, {[e['text'] for e in s['events']][-6:]}"
    assert code == 1 and "flight log write failed (No space left on device)" in s["reason"], why
    assert s["log_error"].startswith("No space left on device") and s["took_off"], why
    assert s["landed"] == len(DRONES) and not s["not_disarmed"], why
    judge(s, truth, labels, h, why)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGQUIT"])
def test_every_stop_signal_lands_as_sigint_does(base, monkeypatch, sig):
    """The operator's handler records SIGTERM, SIGHUP and SIGQUIT as it does SIGINT: a landing
    (test_fly sends the real signals to a real process)."""
    d, spec, policy = base
    sc = Scenario(sig.lower(), 330)

    def setup(h):
        h.fire_at = [7.5]
    code, runner, truth, h, log, labels = fly_scenario(d, spec, policy, sc, monkeypatch, setup,
                                                       signame=sig)
    s = json.loads((log / "summary.json").read_text())
    assert code == 130 and s["reason"] == f"{sig} received", s["reason"]
    judge(s, truth, labels, h, s["reason"])
