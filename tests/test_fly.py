"""`crazyflock fly --dry-run`: whole flights through the CLI, cflib and the mock radio.

The policy here is a hand-built linear DroneStep ONNX graph (u = X_i W: neighbour and obstacle
repulsion, damping, pull to the leader), so these tests need no trained model; it goes through
the same PolicyRunner as the shipped STGNN. Most flights run with --lockstep (simulated clock:
faster than real time, no timing flakes), most of those through crazyflock.cli.main in this
process (fly_here: no interpreter start per flight; the same-seed flights stay separate
processes, as an operator would run them); two stay in real time to keep exercising real timing:
the completed flight (module fixture: completion, the log, the .rrd) and the SIGTERM before
takeoff. The signal tests send real signals to real processes; mid-flight and the second SIGINT
fly in lockstep, each signal sent on what the flight printed or wrote, not after a wall-clock
wait. tests/test_fault_campaign.py has the seeded fault scenarios.
"""

from __future__ import annotations

import csv
import json
import re
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("onnx")     # the linear test policy is built with it

# the flights other test files import from here (crazyflock/radio/testflights.py builds them)
from crazyflock.radio.testflights import (  # noqa: E402
    PARAMS,
    SIX,
    SLOW_AT_S,
    lighthouse_dropout_flight,
    linear_policy,
    slow_link_flight,
)
from crazyflock.radio.testflights import short_flight as test_flight  # noqa: E402
from groundtruth import judge, settle_on_the_ground, touched  # noqa: E402 -- tests/ is on sys.path (conftest)

ROOT = Path(__file__).resolve().parents[1]


test_flight.__test__ = False  # a helper, not a test


def env(cache: Path) -> dict:
    e = dict(os.environ, OMP_NUM_THREADS="1", CRAZYFLOCK_TOC_CACHE=str(cache), PYTHONUNBUFFERED="1")
    return e


def _fly_args(args, lockstep: bool) -> list[str]:
    args = [*map(str, args)]
    return args + (["--lockstep"] if lockstep and "--dry-run" in args else [])


def fly(args, cache, timeout=150, lockstep=True):
    """`crazyflock fly ARGS` in a subprocess; a dry run in lockstep unless lockstep=False."""
    args = _fly_args(args, lockstep)
    return subprocess.run([sys.executable, "-m", "crazyflock.cli", "fly", *args],
                          capture_output=True, text=True, timeout=timeout, env=env(cache), cwd=ROOT)


@pytest.fixture
def fly_here(monkeypatch, capsys):
    """`crazyflock fly ARGS` in this process (crazyflock.cli.main), as fly() returns it: the same
    exit code and output, without an interpreter start, the imports and the policy's and numba's
    loading per flight. Puts back the process's signal handlers and root log level."""
    from crazyflock.cli import main
    from crazyflock.commands import fly as fly_cmd

    made = []
    mock_radio = fly_cmd._mock_radio

    def keep_radio(args, flight):
        radio = mock_radio(args, flight)
        made.append((radio, flight))
        return radio
    monkeypatch.setattr(fly_cmd, "_mock_radio", keep_radio)

    def run(args, cache, lockstep=True):
        args = _fly_args(args, lockstep)
        made.clear()
        monkeypatch.setenv("CRAZYFLOCK_TOC_CACHE", str(cache))
        from crazyflock.station.operator import SIGNALS

        handlers = {s: signal.getsignal(s) for s in SIGNALS}
        level = logging.getLogger().level
        try:
            code = main(["fly", *args])
        except SystemExit as exc:          # argparse's own errors exit like the command would
            code = exc.code
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
            logging.getLogger().setLevel(level)
        out, err = capsys.readouterr()
        r = subprocess.CompletedProcess(["crazyflock", "fly", *args], code, out, err)
        r.truth = r.labels = None          # a lockstep dry run: the mock's ground truth, settled
        if made and made[0][0] is not None and made[0][0].lockstep:
            radio, flight = made[0]
            r.truth, r.labels = settle_on_the_ground(radio, flight.uris, early=False), flight.labels
        return r
    return run


def rows(log_dir: Path) -> list[dict]:
    with open(log_dir / "ticks.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def tmp_mod(tmp_path_factory):
    return tmp_path_factory.mktemp("fly")


@pytest.fixture(scope="module")
def model(tmp_mod):
    return linear_policy(tmp_mod / "linear.onnx")


@pytest.fixture(scope="module")
def cache(tmp_mod):
    return tmp_mod / "toc"


@pytest.fixture(scope="module")
def completed(tmp_mod, model, cache):
    path = test_flight(tmp_mod, model, name="complete", hover_s=4.0)
    log = tmp_mod / "log_complete"
    r = fly([path, "--dry-run", "--log-dir", log], cache, lockstep=False)    # real time
    return r, log


def test_dry_run_takes_off_passes_the_obstacle_and_lands(completed):
    r, log = completed
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    s = json.loads((log / "summary.json").read_text())
    for key in ("drones", "completed", "landed", "collisions", "dmin", "tick_p50_ms",
                "tick_p99_ms", "missed_deadlines", "ticks_skipped", "packets_sent", "packets_lost",
                "metrics"):
        assert key in s, key
    assert 0 <= s["ticks_skipped"] <= s["missed_deadlines"]     # a skipped period is a late tick
    assert "station ticks late:" in r.stdout and "missed deadlines" not in r.stdout
    assert s["drones"] == 6 and s["completed"] is True and s["landed"] == 6
    assert s["collisions"] == 0 and s["dmin"] >= s["min_separation_limit"]
    assert s["min_obstacle_clearance"] > 0
    assert s["packets_sent"] > 6 * 100 and s["tick_p99_ms"] > 0
    assert set(s["metrics"]) >= {"completion", "mae", "v", "tau", "dmin"}
    ticks = rows(log)
    flock = [row for row in ticks if row["phase"] == "flock"]
    assert {row["drone"] for row in flock} == {f"cf0{i}" for i in range(1, 7)}
    # every drone started left of the post (x = 0) and was past it when the landing began
    first = {row["drone"]: float(row["x"]) for row in reversed(flock)}
    last = {row["drone"]: float(row["x"]) for row in ticks if row["phase"] in ("flock", "hover")}
    assert all(first[d] < -1.0 for d in first) and all(last[d] > 0.0 for d in last), (first, last)
    assert np.mean(list(last.values())) > 0.8, last
    alt = [float(row["z"]) for row in flock]
    assert min(alt) > 0.4 and max(alt) < 0.8
    # the last rows: on the ground
    final = {row["drone"]: float(row["z"]) for row in ticks}
    assert all(z < 0.1 for z in final.values()), final


def test_dry_run_rrd_holds_the_flight(completed):
    from crazyflock.viz import rrd_entities

    r, log = completed
    ents = rrd_entities(log / "flight.rrd")
    for e in ("/world/arena", "/world/obstacles", "/world/leader", "/world/drones",
              "/world/trails", "/world/links", "/world/setpoints", "/events",
              "/drones/speed", "/drones/nearest", "/drones/link_quality", "/drones/battery"):
        assert e in ents, (e, sorted(ents))


def spawn_lockstep(path, log, cache) -> subprocess.Popen:
    """`crazyflock fly PATH --dry-run --lockstep` as its own process (signals, pipes, exit codes),
    stdout and stderr piped as text."""
    return subprocess.Popen([sys.executable, "-m", "crazyflock.cli", "fly", str(path), "--dry-run",
                             "--lockstep", "--no-rerun-save", "--log-dir", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(cache), cwd=ROOT)


def test_sigint_mid_flight_lands_everyone(tmp_mod, model, cache):
    """A real SIGINT to a real process, in lockstep: the leader is slow (a ~16 s flock phase, cut
    short by the signal, so it costs nothing), and the signal goes once the flock rows are on disk,
    so neither a loaded machine nor a fast one can move it out of the flock phase."""
    path = test_flight(tmp_mod, model, name="sigint", leader={"speed": 0.2})
    log = tmp_mod / "log_sigint"
    p = spawn_lockstep(path, log, cache)
    out = []
    deadline = time.monotonic() + 120
    for line in p.stdout:
        out.append(line)
        if "flocking behind the leader" in line:
            break
        assert time.monotonic() < deadline, "".join(out)
    # written as it goes: rows of the flight under way reach the disk (flushed each second)
    while not any(row["phase"] == "flock" for row in rows(log)):
        assert p.poll() is None and time.monotonic() < deadline, "no flock row on disk mid-flight"
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=60)
    assert p.returncode == 130, "".join(out) + rest + err
    assert "Traceback" not in err and "SIGINT" in err
    s = json.loads((log / "summary.json").read_text())
    assert s["landed"] == 6 and "SIGINT" in s["reason"] and s["completed"] is False
    landing = [e for e in s["events"] if e["text"].startswith("landing all drones")]
    over = [e for e in s["events"] if e["text"].startswith("flight over")]
    assert landing and "SIGINT" in landing[0]["text"]
    assert over and over[0]["t"] - landing[0]["t"] <= 8.0  # landing_timeout_s
    assert not any(e["text"].startswith("leader trajectory done") for e in s["events"])   # mid-flock
    # what the flight recorded, not how long the test waited: the landing cut the flock phase
    # short (no policy tick after it) and the log ends with every drone landing
    ticks = rows(log)
    flock_t = [float(r["t"]) for r in ticks if r["phase"] == "flock"]
    assert flock_t and max(flock_t) <= landing[0]["t"] + 0.011
    assert not any(r["phase"] in ("flock", "hover", "settle") and float(r["t"]) > landing[0]["t"] + 0.011
                   for r in ticks)
    assert ticks[-1]["phase"] == "land"


@pytest.mark.parametrize("sig", ["SIGHUP", pytest.param("SIGQUIT", marks=pytest.mark.slow),
                                 pytest.param("SIGTERM", marks=pytest.mark.slow)])
def test_every_stop_signal_mid_flight_lands_everyone(tmp_mod, model, cache, sig):
    """SIGHUP (the terminal closed: stdout and stderr go first), SIGQUIT and SIGTERM to a real
    process mid-flock: every drone lands as on Ctrl-C, exit 130, summary.json says so."""
    path = test_flight(tmp_mod, model, name=f"sig{sig.lower()}", leader={"speed": 0.2})
    log = tmp_mod / f"log_{sig.lower()}"
    p = spawn_lockstep(path, log, cache)
    deadline = time.monotonic() + 120
    for line in p.stdout:
        if "flocking behind the leader" in line:
            break
        assert time.monotonic() < deadline
    if sig == "SIGHUP":                         # a closed terminal: nobody reads any more
        p.stdout.close()
        p.stderr.close()
    p.send_signal(getattr(signal, sig))
    if sig == "SIGHUP":
        assert p.wait(timeout=90) == 130
    else:
        rest, err = p.communicate(timeout=90)
        assert p.returncode == 130 and "Traceback" not in err, err
    s = json.loads((log / "summary.json").read_text())
    assert s["reason"] == f"{sig} received" and s["landed"] == 6 and s["exit_code"] == 130
    assert s["incomplete"] is False and not s["not_disarmed"]


def test_a_killed_flight_leaves_an_incomplete_summary(tmp_mod, model, cache):
    """SIGKILL (nothing can land then): summary.json, rewritten at each phase, says the flight was
    under way and never finished."""
    path = test_flight(tmp_mod, model, name="killed", leader={"speed": 0.2})
    log = tmp_mod / "log_killed"
    p = spawn_lockstep(path, log, cache)
    for line in p.stdout:
        if "flocking behind the leader" in line:
            break
    deadline = time.monotonic() + 60            # the phase's summary.json follows its event
    while json.loads((log / "summary.json").read_text()).get("phase") != "flock":
        assert p.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    p.kill()
    p.communicate(timeout=30)
    s = json.loads((log / "summary.json").read_text())
    assert s["incomplete"] is True and s["phase"] == "flock" and s["took_off"] is True
    assert s["exit_code"] is None and s["completed"] is False


def test_a_signal_during_validation_stops_it_at_once(tmp_mod, model, cache, monkeypatch, fly_here):
    """A validation step that would run for a minute is cut by SIGTERM: exit 130, nothing
    opened (the handler raises while validation runs)."""
    import threading

    from crazyflock.station import config

    path = test_flight(tmp_mod, model, name="slowcheck")
    finished = []

    def slow(*a, **kw):
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        end = time.monotonic() + 60
        while time.monotonic() < end:       # pure Python: the handler runs between bytecodes
            pass
        finished.append(True)
    monkeypatch.setattr(config, "load_flight", slow)
    r = fly_here([path, "--dry-run", "--log-dir", tmp_mod / "log_slowcheck"], cache)
    assert r.returncode == 130 and not finished, r.stderr
    assert "SIGTERM before takeoff: nothing flew" in r.stderr
    assert not (tmp_mod / "log_slowcheck").exists()


def test_log_folder_without_room_is_refused_before_connecting(tmp_mod, model, cache, monkeypatch,
                                                              fly_here):
    import shutil
    from collections import namedtuple

    from crazyflock.station import flightlog

    path = test_flight(tmp_mod, model, name="noroom")
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(flightlog.shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 10**5, 10**5))
    r = fly_here([path, "--dry-run", "--log-dir", tmp_mod / "log_noroom"], cache)
    assert r.returncode == 2 and "MB free, the flight's log needs about" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "connected" not in r.stdout
    monkeypatch.setattr(flightlog.shutil, "disk_usage", shutil.disk_usage)

    def refuse(fd):
        raise OSError(30, "Read-only file system")
    monkeypatch.setattr(flightlog.os, "fsync", refuse)
    r = fly_here([path, "--dry-run", "--log-dir", tmp_mod / "log_ro"], cache)
    assert r.returncode == 2 and "not writable (Read-only file system)" in r.stderr, r.stderr
    assert "connected" not in r.stdout


def test_sigint_before_takeoff_stops_cleanly(tmp_mod, model, cache):
    path = test_flight(tmp_mod, model, name="early")
    log = tmp_mod / "log_early"
    p = subprocess.Popen([sys.executable, "-m", "crazyflock.cli", "fly", str(path), "--dry-run",
                          "--no-rerun-save", "--log-dir", str(log)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env(cache), cwd=ROOT)
    for line in p.stdout:
        if "preflight: resetting estimators" in line:
            break
    p.send_signal(signal.SIGTERM)
    rest, err = p.communicate(timeout=30)
    assert p.returncode == 130, rest + err
    assert "Traceback" not in err
    s = json.loads((log / "summary.json").read_text())
    assert s["took_off"] is False and s["reason"] == "SIGTERM before takeoff: nothing flew"
    # what the flight recorded: it stopped during preflight, before it passed, armed or took off
    texts = [e["text"] for e in s["events"]]
    assert any(t.startswith("preflight: resetting estimators") for t in texts), texts
    assert not any(t.startswith(("preflight passed", "armed", "takeoff")) for t in texts), texts
    assert "SIGTERM before takeoff: nothing flew" in texts and s["exit_code"] == 130
    assert not rows(log)                       # no tick of the flight loop was logged


def test_a_closed_stdout_never_ends_the_flight(tmp_mod, model, cache):
    """`crazyflock fly ... | head`: the reader leaves at takeoff; the flight flies on, lands every
    drone and exits 0 without a traceback (the echo was lost, the flight log has it all)."""
    path = test_flight(tmp_mod, model, name="pipe")
    log = tmp_mod / "log_pipe"
    p = spawn_lockstep(path, log, cache)
    for line in p.stdout:
        if "takeoff to" in line:
            break
    p.stdout.close()                           # the reader is gone: every later write is EPIPE
    err = p.stderr.read()
    assert p.wait(timeout=120) == 0, err[-2000:]
    assert "Traceback" not in err and "Broken pipe" not in err
    s = json.loads((log / "summary.json").read_text())
    assert s["completed"] and s["landed"] == s["drones"] and s["reason"] == "flight complete"


def test_sigint_at_process_start_aborts(tmp_mod, model, cache):
    """A Ctrl-C 0.3 s after launch, while the imports still run, is not lost: nothing flies."""
    path = test_flight(tmp_mod, model, name="atstart")
    log = tmp_mod / "log_atstart"
    p = spawn_lockstep(path, log, cache)
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, out + err
    assert "Traceback" not in err and "takeoff to" not in out and "armed" not in out
    assert "SIGINT before takeoff: nothing flew" in out + err


def _figures(log: Path) -> dict:
    """summary.json without what wall time decides (tick cost, connect time)."""
    s = json.loads((log / "summary.json").read_text())
    for k in ("tick_p50_ms", "tick_p99_ms", "tick_max_ms", "wall_s", "viz_frames_dropped"):
        s.pop(k)
    s["events"] = [e for e in s["events"] if not e["text"].startswith(("connected", "flight "))]
    return s


def test_lockstep_same_seed_same_flight(tmp_mod, model, cache, fly_here):
    """Seed 0 twice as an operator runs it (two processes), seed 1 in this process; a short
    flight (as the fault campaign's: every phase, a short leader path)."""
    logs = []
    for k, seed in enumerate((0, 0, 1)):
        path = test_flight(tmp_mod, model, name=f"lockstep{k}", dry_run={"seed": seed}, takeoff_s=1.5,
                           hover_s=1.0, land_s=1.5, leader={"speed": 0.85, "waypoints": [[-0.2, 0.0]]})
        logs.append(tmp_mod / f"log_lockstep{k}")
        args = [path, "--dry-run", "--no-rerun-save", "--log-dir", logs[-1]]
        r = fly(args, cache) if k < 2 else fly_here(args, cache)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    a, b, c = (_figures(log) for log in logs)
    assert a["clock"] == "lockstep" and a["completed"] and a["landed"] == 6
    assert a["lockstep_late_handoffs"] == 0 and a["missed_deadlines"] == 0
    a.pop("flight"), b.pop("flight"), c.pop("flight")
    assert a == b
    assert (logs[0] / "ticks.csv").read_bytes() == (logs[1] / "ticks.csv").read_bytes()
    assert (logs[0] / "ticks.csv").read_bytes() != (logs[2] / "ticks.csv").read_bytes()   # seed 1


def test_lockstep_needs_dry_run(tmp_mod, model, cache, fly_here):
    path = test_flight(tmp_mod, model, name="lsreal")
    r = fly_here([path, "--lockstep", "--yes"], cache)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "crazyflock fly: error: --lockstep: only with --dry-run (a simulated " \
                               "clock needs the mock radio)"


def test_dropped_link_the_others_land(tmp_mod, model, cache, monkeypatch):
    """In process, so the mock radio's ground truth can be checked: the others really are down
    with their motors off; the dropped drone's firmware watchdog stopped its motors."""
    import cflib.crtp

    from crazyflock.radio import FaultConfig, MockRadio
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.config import load_flight
    from crazyflock.station.flight import EXIT_SAFETY, FlightRunner

    monkeypatch.setenv("CRAZYFLOCK_TOC_CACHE", str(cache))
    # fault times count from the drone's first connect: preflight ~6 s, takeoff 2 s -> mid-flight
    lost = "radio://0/80/2M/E7E7E7E703"
    path = test_flight(tmp_mod, model, name="linkdrop",
                       dry_run={"drones": {lost: {"link_drop_at_s": 12.5}}})
    flight = load_flight(path)
    cflib.crtp.init_drivers()
    radio = MockRadio(seed=0, lockstep=True)
    for d in flight.spec.drones:
        radio.add_drone(d.uri, position=(*d.start, 0.0),
                        faults=FaultConfig.from_dict(flight.faults_for(d.uri)))
    radio.install()
    try:
        runner = FlightRunner(flight, tmp_mod / "log_linkdrop", dry_run=True, out=lambda s: None,
                              clock=LockstepClock(radio))
        code = runner.run()
        for _ in range(250):                     # 2.5 simulated s: past the firmware's 2 s watchdog
            radio.step()
        truth = {u: radio.true_state(u) for u in flight.uris}
    finally:
        radio.uninstall()
        radio.close()
    s = runner.summary
    assert code == EXIT_SAFETY, s["reason"]
    assert s["dropped_drones"] == ["cf03"] and "cf03" in s["reason"]
    assert s["collisions"] == 0 and s["landed"] >= 5 and not touched(list(truth.values()))
    for uri, st in truth.items():
        assert not st["motors_on"] and st["pos"][2] < 0.05, (uri, st)
        if uri != lost:
            assert not st["crashed"], (uri, st)


def test_low_battery_in_flight_lands(tmp_mod, model, cache, fly_here):
    path = test_flight(tmp_mod, model, name="lowbattfly",
                       dry_run={"drones": {"radio://0/80/2M/E7E7E7E702": {"low_battery_at_s": 11.5}}})
    log = tmp_mod / "log_lowbattfly"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((log / "summary.json").read_text())
    assert s["reason"].startswith("cf02: battery") and s["landed"] == 6 and not s["completed"]


def test_geofence_breach_lands(tmp_mod, model, cache, fly_here):
    # the leader heads for the y = 0.5 fence: the flock around it crosses the fence
    path = test_flight(tmp_mod, model, name="fence", arena={"max": [2.5, 0.5, 1.6]},
                       leader={"waypoints": [[1.6, 0.45]]})
    log = tmp_mod / "log_fence"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((log / "summary.json").read_text())
    assert "geofence breach" in s["reason"] and s["landed"] == 6 and s["completed"] is False


def test_preflight_low_battery_stops_before_arming(tmp_mod, model, cache, fly_here):
    path = test_flight(tmp_mod, model, name="lowbatt", dry_run={"battery_v": 3.5})
    log = tmp_mod / "log_lowbatt"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 3, r.stdout + r.stderr
    assert "cf01: battery 3.50 V on the ground, need >= 3.70 V (safety.min_battery_v + 0.3)" in r.stdout
    assert "Waiting for estimator" not in r.stdout     # cflib's progress prints are filtered
    s = json.loads((log / "summary.json").read_text())
    assert s["took_off"] is False and s["reason"].startswith("preflight failed")
    assert s["landed"] == 0 and s["collisions"] == 0 and "packets_sent" in s


def test_a_slow_link_is_refused_before_takeoff(tmp_mod, model, cache, fly_here):
    """40 ms of one-way latency on every link (the learned flocks breach the separation limit
    there, docs/flying.md): preflight measures it by the echoes' round trip and nothing flies;
    on the mock's ground truth no motor ever ran."""
    path = test_flight(tmp_mod, model, name="slowlink", dry_run={"all": {"latency_ms": 40.0}})
    log = tmp_mod / "log_slowlink"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 3, r.stdout + r.stderr
    found = re.findall(r"(cf0\d): one-way link delay (\d+) ms \(half the least echo round trip\) "
                       r"above safety.max_link_delay_ms 30", r.stdout)
    assert [lab for lab, _ in found] == [f"cf0{i}" for i in range(1, 7)], r.stdout
    assert all(40 <= int(ms) <= 60 for _, ms in found), found
    s = json.loads((log / "summary.json").read_text())
    assert s["took_off"] is False and s["reason"].startswith("preflight failed")
    assert all(not st["motors_on"] and not st["armed"] and st["pos"][2] < 0.05 for st in r.truth)


ONE_DONGLE = "radio://0/80/2M/E7E7E7E7"


@pytest.mark.parametrize("case", ["one dongle", "one dongle, unlimited", "two dongles"])
def test_a_crazyradio_over_its_budget_does_not_fly(tmp_mod, model, cache, fly_here, monkeypatch, case):
    """Airtime on by default in a dry run (dry_run.crazyradio_tps 500, the station's limit too):
    six drones on ONE Crazyradio at 100 Hz (660 transactions/s) get the budget warning before
    anything connects, their log data comes late on the twin and they do not fly (exit 3, the
    reason names the radio; on the mock's ground truth no motor ever ran); the same six with
    `dry_run.crazyradio_tps: 0` (every link its own radio, the old dry run) fly; split over two
    Crazyradios (the shipped files' URIs, 330/s each) they fly with the model on, no warning."""
    from crazyflock.commands import fly as fly_cmd

    seen = {"motors": False, "radio": None}
    runner_of = fly_cmd._runner

    def watched(args, flight, log_dir, viz, radio, operator):
        runner = runner_of(args, flight, log_dir, viz, radio, operator)
        seen["radio"] = radio

        def motors(now):
            seen["motors"] = seen["motors"] or bool(radio.f.motors.any())
        runner.clock.hooks.append(motors)
        return runner
    monkeypatch.setattr(fly_cmd, "_runner", watched)
    over = {"name": "budget_" + case.replace(" ", "_").replace(",", "")}
    if case.startswith("one dongle"):
        spec = yaml.safe_load(SIX.read_text())
        over["drones"] = [dict(d, uri=ONE_DONGLE + d["uri"][-2:]) for d in spec["drones"]]
    if case == "one dongle":
        over["safety"] = {"estimator_timeout_s": 4.0}       # (quicker to give up)
    if case.endswith("unlimited"):
        over["dry_run"] = {"crazyradio_tps": 0}
    path = test_flight(tmp_mod, model, **over)
    log = tmp_mod / f"log_{over['name']}"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    s = json.loads((log / "summary.json").read_text())
    air = seen["radio"].transport.airtime
    warning = ("Crazyradio 0: 6 drones on channel(s) 80: about 660 packets/s (safe limit 500): "
               "ABOVE the safe rate")
    if case == "two dongles":
        assert air.per_tick == 5.0                         # on: 500/s in 10 ms ticks
        assert "ABOVE the safe rate" not in r.stdout
        assert [b["drones"] for b in s["radio_budget"]] == [3, 3]
    else:
        assert r.stdout.index(warning) < r.stdout.index("connected 6 drones"), r.stdout[:3000]
    if case == "one dongle":
        assert r.returncode == 3, r.stdout[-3000:] + r.stderr[-3000:]
        assert s["took_off"] is False and s["reason"].startswith("preflight failed")
        assert "Crazyradio 0 660 > 500 packets/s: over the radio budget" in s["reason"]
        assert "Crazyradio 0 660 > 500 packets/s: over the radio budget" in s["reason"]
        assert air.late_down > 0                           # the twin's log data came late
        assert not seen["motors"]                          # ground truth: no motor ever ran
        assert all(not st["motors_on"] and not st["armed"] and st["pos"][2] < 0.05 for st in r.truth)
        return
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert s["completed"] is True and s["landed"] == 6
    if case.endswith("unlimited"):
        assert air.per_tick == 0 and air.refused == [0, 0] and air.late == 0
    judge(s, r.truth, r.labels, None, s["reason"])          # all down, motors off, no contact




@pytest.mark.parametrize("who", ["all", "cf03"])
def test_a_link_that_slows_in_the_air_lands_all(tmp_mod, model, cache, fly_here, who):
    """60 ms of one-way latency from SLOW_AT_S on (dry_run latency_at_s: preflight saw a fast link,
    passed and armed), on every link or on cf03's alone: the station finds the slow link in the
    air by its echoes' round trips and lands every drone (safety.link_too_slow; one slow drone
    lands the flock too: its states and setpoints are 60 ms late), exit 1 (a safety landing), the
    reason naming the delay and the slow drones. Ground truth: every drone on the floor, motors
    off, intact, no contact, although the landing's own commands travel 60 ms late. Without the
    in-flight check the flock breaches the separation limit 0.77 s after the latency starts
    (all) or completes its flight on the slow link (cf03)."""
    from crazyflock.station.flight import EXIT_SAFETY

    path = slow_link_flight(tmp_mod, model, who)          # tools/flight_truth.py --case slowlink
    log = tmp_mod / f"log_slowair_{who}"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    s = json.loads((log / "summary.json").read_text())
    why = f"exit {r.returncode}: {s['reason']!r}"
    named = ", ".join(f"cf0{i}" for i in range(1, 7)) if who == "all" else "cf03"
    assert r.returncode == EXIT_SAFETY == s["exit_code"], why
    assert re.fullmatch(rf"link delay (\d+) ms on {named} above safety.max_link_delay_ms 30",
                        s["reason"]), why
    assert 55 <= int(re.search(r"(\d+) ms", s["reason"]).group(1)) <= 65, why
    slowed = range(6) if who == "all" else [2]
    assert [55 <= ms <= 65 for ms in s["link_delay_recent_ms"]] == [i in slowed for i in range(6)], s
    assert s["took_off"] is True and s["completed"] is False and s["landed"] == 6, why
    (found,) = [e for e in s["events"] if e["text"].startswith("landing all drones:")]
    assert found["level"] == "error" and s["reason"] in found["text"], found
    # found in the air, after it began: within two echoes (PROBE_RECENT, one every 0.2 s) and a
    # round trip of the first probe sent after it (simulated time: the same on every run);
    # the window's least alone found it 3.2 s after, when the flock had breached (all: cf02-cf06)
    assert SLOW_AT_S < found["t"] <= SLOW_AT_S + 2 * 0.2 + 0.12 + 0.02, found
    judge(s, r.truth, r.labels, None, why)        # all down, motors off, intact, no contact
    assert all(not st["crashed"] for st in r.truth), why


def test_real_flight_asks_for_confirmation(tmp_mod, model, cache):
    path = test_flight(tmp_mod, model, name="real")
    r = subprocess.run([sys.executable, "-m", "crazyflock.cli", "fly", str(path)],
                       capture_output=True, text=True, stdin=subprocess.DEVNULL, env=env(cache),
                       cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert "pass --yes" in r.stderr and "Traceback" not in r.stderr


def test_simulation_only_flight_needs_dry_run(tmp_mod, model, cache, fly_here):
    path = test_flight(tmp_mod, model, name="simonly", simulation_only=True)
    r = fly_here([path, "--yes"], cache)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"crazyflock fly: error: {path}:simulation_only: this flight is "
                                "for the mock radio only; run it with --dry-run")


def test_bad_firmware_param_stops_before_arming(tmp_mod, model, cache, fly_here):
    pf = tmp_mod / "bad_params.yaml"
    pf.write_text("all:\n  stabilizer.estimator: 2\n  stabilizer.notAParam: 1\n")
    path = test_flight(tmp_mod, model, name="badparam", firmware_params=str(pf))
    for d in yaml.safe_load(path.read_text())["drones"]:
        d.pop("type", None)
    spec = yaml.safe_load(path.read_text())
    for d in spec["drones"]:
        d.pop("type", None)
    path.write_text(yaml.safe_dump(spec))
    log = tmp_mod / "log_badparam"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 3, r.stdout + r.stderr
    assert "stabilizer.notAParam: unknown parameter (not in this drone's firmware TOC)" in r.stdout
    s = json.loads((log / "summary.json").read_text())
    assert s["took_off"] is False and "firmware parameters" in s["reason"]


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "models" / "stgnn_l3_general.onnx").exists(),
                    reason="models/stgnn_l3_general.onnx not built yet")
def test_six_obstacle_dry_run_with_the_shipped_policy(tmp_path, fly_here):
    """The README's flight with the shipped policy, in lockstep and in this process (what it
    flies, not its timing: the real-time flights above keep the wall clock's deadlines exercised)."""
    log = tmp_path / "log"
    r = fly_here([SIX, "--dry-run", "--log-dir", log], tmp_path / "toc")
    s = json.loads((log / "summary.json").read_text())
    assert r.returncode == 0, (s.get("reason"), r.stdout[-2000:])
    assert s["completed"] and s["landed"] == 6 and s["collisions"] == 0
    assert s["dmin"] >= s["min_separation_limit"]
    judge(s, r.truth, r.labels, None, s["reason"])       # and on the mock's ground truth


def test_position_setpoint_mode_completes(tmp_mod, model, cache, fly_here):
    path = test_flight(tmp_mod, model, name="posmode", control={"setpoint": "position"})
    log = tmp_mod / "log_posmode"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((log / "summary.json").read_text())
    assert s["completed"] and s["landed"] == 6 and s["collisions"] == 0
    judge(s, r.truth, r.labels, None, s["reason"])
    flock = [row for row in rows(log) if row["phase"] == "flock"]
    assert all(row["sp_x"] != "" and row["sp_z"] == "0.6000" for row in flock)


@pytest.mark.parametrize("action", ["stop", pytest.param("land", marks=pytest.mark.slow)])
def test_lighthouse_dropout_drops_that_drone(tmp_mod, model, cache, action, fly_here):
    """cf05's Lighthouse is lost mid-flock: its estimate freezes and its true position drifts (~1 m
    on the twin). With `land` its keep-out (grown from its last trusted state, station/keepout.py)
    holds its neighbours at once, so a blind landing cannot be kept clear of them: its motors stop
    as with `stop`. Before the keep-out, cf04 flew into the blind cf05 (t = 13.32 s, both fell)
    while the summary, counted from estimates, said collisions 0: judged on ground truth here."""
    path = lighthouse_dropout_flight(tmp_mod, model, action)   # tools/flight_truth.py --case lhdrop-land
    log = tmp_mod / f"log_lhdrop_{action}"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], cache)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((log / "summary.json").read_text())
    assert s["dropped_drones"] == ["cf05"] and "position variance" in s["reason"]
    assert s["landed"] == 5 and s["collisions"] == 0     # the others land; cf05 cannot tell
    judge(s, r.truth, r.labels, None, s["reason"], fell_ok=True)   # no contact, all down, motors off
    assert [lab for lab, st in zip(r.labels, r.truth) if st["crashed"]] in ([], ["cf05"])
    assert s["motors_stopped_in_air"] == ["cf05"] and s["stopped_by_time"] == []
    if action == "land":
        assert any("cf05: flying blind for" in e["text"] and "motors stopped" in e["text"]
                   for e in s["events"]), s["events"]
    assert not any("landing timeout" in e["text"] for e in s["events"])


@pytest.mark.slow
def test_second_sigint_is_an_emergency_stop(tmp_mod, model, cache):
    """Real signals to a real process, in lockstep: the first once flocking begins, the second once
    the flight says the landing began (a 20 s landing, cut by the emergency stop), each on the
    line the flight prints, so the pace of the flight cannot move either out of its phase."""
    path = test_flight(tmp_mod, model, name="estop", land_s=20.0, safety={"landing_timeout_s": 30.0})
    log = tmp_mod / "log_estop"
    p = spawn_lockstep(path, log, cache)
    out = []
    for line in p.stdout:
        out.append(line)
        if "flocking behind the leader" in line:
            p.send_signal(signal.SIGINT)
        if "landing all drones" in line:
            break
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=60)
    assert p.returncode == 4, "".join(out) + rest + err
    assert "EMERGENCY STOP" in err and "Traceback" not in err
    s = json.loads((log / "summary.json").read_text())
    landing = [e for e in s["events"] if e["text"].startswith("landing all drones")]
    estop = [e for e in s["events"] if "EMERGENCY STOP sent" in e["text"]]
    assert landing and "SIGINT" in landing[0]["text"], s["events"]
    assert estop and estop[0]["t"] >= landing[0]["t"], s["events"]    # the second one, while landing


def _separation_landing(tmp_path, apart_s=None, seed=None, horizon_s=None) -> Path:
    """six_obstacle with models/stgnn_l3.onnx and 20 ms more one-way latency on every link: in
    lockstep one pair breaches min_separation, still closing (the repro of
    tools/flight_dmin.py --latency-ms 20 --set model=../models/stgnn_l3.onnx)."""
    spec = yaml.safe_load(SIX.read_text())
    spec["model"], spec["firmware_params"] = str(ROOT / "models" / "stgnn_l3.onnx"), str(PARAMS)
    dry = spec.setdefault("dry_run", {}).setdefault("all", {})
    dry["latency_ms"] = float(dry.get("latency_ms", 0.0)) + 20.0
    if apart_s is not None:
        spec["safety"]["separation_apart_s"] = apart_s
    if seed is not None:
        spec["dry_run"]["seed"] = seed
    if horizon_s is not None:
        spec["safety"]["separation_horizon_s"] = horizon_s
    path = tmp_path / f"seplanding-{seed}-{horizon_s}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def test_separation_horizon_finds_the_closing_pair_earlier(tmp_path, fly_here):
    """Seed 3 of the separation-landing flight: on distance alone cf01-cf05 is found at 0.143 m
    still closing and touches (ground truth) during its landing, and two more drones after it.
    With safety.separation_horizon_s 0.1 a pair is found earlier, by its closing speed, while
    more than min_separation_m apart; that landing holds it apart and no drone touches."""
    found = {}
    for horizon in (None, 0.1):
        log = tmp_path / f"log-{horizon}"
        r = fly_here([_separation_landing(tmp_path, seed=3, horizon_s=horizon), "--dry-run",
                      "--no-rerun-save", "--log-dir", log], tmp_path / "toc")
        s = json.loads((log / "summary.json").read_text())
        landing = [e for e in s["events"] if e["text"].startswith("landing all drones")]
        assert r.returncode == 1 and landing, (s["reason"], r.stdout[-2000:])
        found[horizon] = landing[0]["t"]
        hit = [r.labels[i] for i in touched(r.truth)]                  # ground truth: who touched
        if horizon is None:
            assert re.match(r"cf01-cf05: separation 0\.1\d+ m below 0\.15", s["reason"]), s["reason"]
            assert {"cf01", "cf05"} <= set(hit), hit
            # the summary says what ground truth says: the drones that touched fell, none of them
            # "landed" (with the airtime model the pair's log data once stopped for 0.5 s in
            # the landing burst and both read as landed: downlink past the share was dropped)
            assert s["collisions"] >= 1 and set(hit) <= set(s["fallen"]), (hit, s["fallen"])
            assert s["landed"] == 6 - len(hit), (s["landed"], hit)
        else:
            m = re.match(r"(cf\d\d-cf\d\d): closing at ([\d.]+) m/s, ([\d.]+) m apart", s["reason"])
            assert m and float(m.group(2)) > 0 and float(m.group(3)) >= 0.15, s["reason"]
            assert hit == [] and s["collisions"] == 0 and s["landed"] == 6, (hit, s["fallen"])
            judge(s, r.truth, r.labels, None, s["reason"])
    assert found[0.1] < found[None], found


@pytest.mark.parametrize("apart_s", [None, pytest.param(0.0, marks=pytest.mark.slow)])
def test_separation_landing_is_counted_through_the_landing(tmp_path, fly_here, apart_s):
    """A pair found too close lands with every contact counted while motors run, on the mock's
    ground truth as in summary.json. The default holds the pair apart before its land: no contact
    (ground truth), everyone landed. `separation_apart_s: 0` (the straight land it replaced): the
    pair the finding names touches below the collision distance during the landing and both
    fall; the summary says so (collision, the landing's closest pair, fallen, never 'landed')."""
    log = tmp_path / "log"
    r = fly_here([_separation_landing(tmp_path, apart_s), "--dry-run", "--no-rerun-save",
                  "--log-dir", log], tmp_path / "toc")
    s = json.loads((log / "summary.json").read_text())
    found = re.match(r"(cf\d\d)-(cf\d\d): separation", s["reason"])
    assert r.returncode == 1 and found, (s["reason"], r.stdout[-2000:])
    pair = list(found.groups())                                     # the pair found too close
    assert s["dmin"] >= s["collision_distance"] and s["dmin_landing_pair"] == pair
    hit = [r.labels[i] for i in touched(r.truth)]                  # ground truth: who touched
    assert hit == sorted(s["fallen"]) == (pair if apart_s == 0 else []), (hit, s["fallen"])
    if apart_s == 0:
        assert s["collisions"] == 1 and s["landing_collision_pairs"] == [pair]
        assert s["dmin_landing"] < s["collision_distance"] and s["landed"] == 4
        assert "landed (4): " in r.stdout and f"{pair[0]} on the floor after a fall" in r.stdout
        assert not any(e["text"] in (f"{pair[0]} landed", f"{pair[1]} landed") for e in s["events"])
        intact = [lab for lab, st in zip(r.labels, r.truth) if not st["crashed"]]
        assert s["landed"] <= len(intact) and all(not st["motors_on"] for st in r.truth)
    else:
        assert s["collisions"] == 0 and s["landing_collision_pairs"] == [] and s["landed"] == 6
        assert s["dmin_landing"] > s["collision_distance"]
        judge(s, r.truth, r.labels, None, s["reason"])
