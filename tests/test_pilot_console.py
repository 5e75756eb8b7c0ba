"""The pilot's console: the live status line (crazyflock.console.StatusLine, station.status) and
the end-of-flight table (crazyflock.report). Simulated time throughout: no wall-clock waits."""

import io
import json
import math
from types import SimpleNamespace

import numpy as np

from crazyflock.console import StatusLine
from crazyflock.report import last_positions, summary_lines


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_status_line_rewrites_one_line_on_a_terminal_and_keeps_events_above_it():
    tty = _Tty()
    line = StatusLine(stream=tty)
    assert line.tty and line.due(0.0) and not line.due(0.5) and line.due(1.0)
    line.show("FLOCK a")
    line.event("[   1.00s] takeoff")
    line.show("FLOCK b")
    line.close()
    text = tty.getvalue()
    assert text.count("\n") == 2                           # the event and the end: no scroll
    assert "\r\x1b[K[   1.00s] takeoff\nFLOCK a" in text    # event above, status drawn again
    assert text.endswith("\rFLOCK b\x1b[K\n")


def test_status_line_is_plain_periodic_lines_off_a_terminal():
    got = []
    line = StatusLine(out=got.append, plain_period_s=5.0)
    assert not line.tty
    shown = [t for t in np.arange(0.0, 20.0, 0.01) if line.due(t)]
    assert np.allclose(shown, [0.0, 5.0, 10.0, 15.0])
    line.show("status")
    assert got == ["status"]


def test_landed_lines_are_folded_into_one():
    got = []
    line = StatusLine(out=got.append)
    for lab in ("cf01", "cf02", "cf03"):
        line.event(f"[  20.10s] {lab} landed")
    assert got == []
    line.event("[  21.00s] flight over")
    assert got == ["[  20.10s] landed (3): cf01, cf02, cf03", "[  21.00s] flight over"]


def test_a_closed_stdout_never_raises_from_the_status_line():
    class Closed(_Tty):
        def write(self, s):
            raise BrokenPipeError

    line = StatusLine(stream=Closed())
    line.show("x")                   # silences stdout instead of raising
    assert not line.tty


def _flight(n=3, posts=((1.0, 0.0, 0.1),)):
    safety = SimpleNamespace(min_separation_m=0.2, min_battery_v=3.4)
    spec = SimpleNamespace(safety=safety, control=SimpleNamespace(rate_hz=100.0),
                           takeoff_s=2.0, hover_s=1.0, land_s=2.0)
    return SimpleNamespace(spec=spec, labels=[f"cf{i}" for i in range(n)],
                           obstacles=np.array(posts, float), leader=SimpleNamespace(duration=lambda: 5.0))


def test_flight_status_text_names_the_closest_pair_clearance_battery_and_link():
    from crazyflock.station.status import FlightStatus

    st = FlightStatus(_flight(), out=lambda s: None)
    snap = SimpleNamespace(pos=np.array([[0.0, 0.0, 0.5], [0.15, 0.0, 0.5], [0.7, 0.0, 0.5]]),
                           vbat=np.array([3.9, 3.3, np.nan]), lq=np.array([100.0, 90.0, 40.0]))
    mission = SimpleNamespace(phase="flock", active=np.ones(3, bool), landed=np.zeros(3, bool))
    text = st.text(4.0, mission, snap, late=7)
    assert "FLOCK" in text and "t   4.0/10 s (6 s left of the plan)" in text
    assert "closest pair (world) 0.15 m cf0-cf1 (limit 0.2) BELOW" in text
    assert "post clearance 0.20 m cf2" in text
    assert "battery 3.30 V cf1 LOW" in text and "link 40 % cf2" in text
    assert "late ticks 7" in text and "landed 0/3" in text


def test_flight_status_warns_when_deadlines_start_slipping_then_at_most_every_5_s():
    from crazyflock.station.status import FlightStatus

    events = []
    rec = SimpleNamespace(missed=0, tick_ms=[3.0], t=lambda: now[0],
                          event=lambda text, level: events.append((now[0], level, text)))
    st = FlightStatus(_flight(), out=lambda s: None)
    snap = SimpleNamespace(pos=np.zeros((3, 3)) + np.arange(3)[:, None], vbat=np.full(3, 4.0),
                           lq=np.full(3, 100.0))
    mission = SimpleNamespace(phase="flock", active=np.ones(3, bool), landed=np.zeros(3, bool))
    now = [0.0]
    for k in range(1000):                 # 10 s at 100 Hz; a late tick at 2 s, then every tick from 3 s
        now[0] = k * 0.01
        if k == 200 or k >= 300:
            rec.missed += 1
            rec.tick_ms.append(25.0)
        st.tick(rec, mission, snap)
    assert [t for t, _, _ in events] == [2.0, 7.0]
    assert all(level == "warning" for _, level, _ in events)
    assert "1 late tick(s)" in events[0][2] and "25.0 ms against 10 ms" in events[1][2]


def _summary(**kw):
    s = {"flight": "six", "dry_run": True, "took_off": True, "completed": True, "exit_code": 0,
         "reason": "flight complete", "drones": 2, "landed": 1, "collisions": 0, "dmin": 0.279,
         "min_separation_limit": 0.2, "min_obstacle_clearance": 0.05, "ticks": 100,
         "control_rate_hz": 100.0, "missed_deadlines": 3, "tick_p50_ms": 1.0, "tick_p99_ms": 12.0,
         "tick_max_ms": 20.0, "packets_sent": 10, "packets_received": 10, "packets_lost": 0,
         "dropped_drones": ["cf2"],
         "metrics": {"phase": "flock", "completion": True, "mae": 0.4, "v": 0.001, "tau": 0.7,
                     "dmin": 0.492}}
    s.update(kw)
    return s


def _ticks(tmp_path):
    (tmp_path / "ticks.csv").write_text(
        "t,tick,drone,x,y,z,vbat,link_quality\n"
        "0,0,cf1,0,0,0.01,4.1,100\n0,0,cf2,1,0,0.01,4.0,100\n"
        "1,1,cf1,0.5,0.2,0.02,3.9,98\n1,1,cf2,1.5,0.1,0.6,3.8,\n"
        "2,2,cf1,0.5,0.2,0.03,3.9,97\n2,2,cf2,,,,3.8,\n")


def test_summary_table_has_units_limits_pass_fail_and_separate_names(tmp_path):
    _ticks(tmp_path)
    text = "\n".join(summary_lines(_summary(), tmp_path))
    assert "COMPLETE, exit 0" in text and "{" not in text          # no raw JSON line
    assert "cf1      landed" in text and "0.50,  0.20,  0.03" in text
    assert "cf2      lost (dropped)" in text and "1.50,  0.10,  0.60" in text   # last known position
    assert "closest pair (world)" in text and "0.279 m" in text and ">= 0.2 m" in text
    assert "FAIL" not in text        # the flight passed its checks: the station's timing only warns
    late = next(r for r in text.splitlines() if "station ticks late" in r)
    assert "3 of 100 (3.0 %), longest tick 20.0 ms (period 10 ms)" in late and late.split()[0] == "WARN"
    tick = next(r for r in text.splitlines() if "station tick time" in r)
    assert "1.0 / 12.0 / 20.0 ms" in tick and tick.split()[0] == "WARN"   # p99 12 ms >= 10 ms
    assert text.index("station timing (this computer, not the drones") > text.index("post clearance")
    assert "Dmin (paper: mean min, policy m) 0.492" in text and "MAE 0.400" in text


def test_summary_table_fails_a_closest_pair_below_the_limit_and_tolerates_new_fields(tmp_path):
    text = "\n".join(summary_lines(_summary(dmin=0.12, fallen=["cf1"], incomplete=True), tmp_path))
    row = next(r for r in text.splitlines() if "closest pair (world)" in r)
    assert row.rstrip().endswith("FAIL")
    _ticks(tmp_path)
    text = "\n".join(summary_lines(_summary(fallen=["cf1"], clock="lockstep"), tmp_path))
    assert "cf1      fallen" in text
    late = next(r for r in text.splitlines() if "station ticks late" in r)
    assert "WARN" not in late and late.split()[0] == "-"   # lockstep: no deadline to miss


def test_station_timing_rows_say_ok_within_the_period_and_count_skipped_periods_as_due(tmp_path):
    """No late tick and a p99 under the period: ok. A wake a whole period late skips periods
    (counted late): the share is of the ticks due (run + skipped), so it never passes 100 %."""
    text = "\n".join(summary_lines(_summary(missed_deadlines=0, tick_p99_ms=9.0), tmp_path))
    rows = [r for r in text.splitlines() if "station tick" in r]
    assert len(rows) == 2 and all(r.split()[0] == "ok" for r in rows), rows
    text = "\n".join(summary_lines(_summary(missed_deadlines=130, ticks_skipped=100), tmp_path))
    assert "station ticks late: 130 of 200 (65.0 %)" in text


def test_summary_table_before_takeoff_and_from_a_real_summary_json(tmp_path):
    lines = summary_lines({"flight": "x", "took_off": False, "reason": "preflight failed",
                           "exit_code": 3, "metrics": {}})
    assert lines[0] == "flight x: NOT FLOWN, exit 3: preflight failed"
    json.dumps(_summary())               # the fields are what summary.json holds
    assert last_positions(tmp_path / "missing") == {}
    _ticks(tmp_path)
    assert math.isclose(last_positions(tmp_path)["cf2"]["z0"], 0.01)


def test_the_status_line_is_cut_to_the_terminal_width(monkeypatch):
    import os
    import shutil

    monkeypatch.setattr(shutil, "get_terminal_size", lambda fallback=None: os.terminal_size((20, 24)))
    tty = _Tty()
    line = StatusLine(stream=tty)
    line.show("x" * 50)
    assert tty.getvalue() == "\r" + "x" * 16 + "...\x1b[K"      # never wraps, so \r rewrites it


def test_real_flights_record_an_rrd_by_default(tmp_path):
    from crazyflock.commands.fly import rrd_path

    def args(**kw):
        return SimpleNamespace(**{"rerun_save": None, "no_rerun_save": False, "dry_run": False, **kw})

    assert rrd_path(args(), tmp_path) == str(tmp_path / "flight.rrd")             # a real flight
    assert rrd_path(args(dry_run=True), tmp_path) == str(tmp_path / "flight.rrd")
    assert rrd_path(args(no_rerun_save=True), tmp_path) is None
    assert rrd_path(args(rerun_save="x.rrd"), tmp_path) == "x.rrd"


def test_summary_table_shows_the_landings_closest_pair(tmp_path):
    """The landing's closest pair (motors on) is its own row, named, judged against the collision
    distance; an older summary without it renders without the row."""
    text = "\n".join(summary_lines(_summary(dmin_landing=0.018, dmin_landing_pair=["cf1", "cf2"],
                                            collision_distance=0.1, collisions=1,
                                            collision_pairs=[["cf1", "cf2"]]), tmp_path))
    row = next(r for r in text.splitlines() if "closest pair (landing)" in r)
    assert "cf1-cf2" in row and "0.018 m" in row and "> 0.1 m" in row and row.rstrip().endswith("FAIL")
    assert "closest pair (landing)" not in "\n".join(summary_lines(_summary(), tmp_path))
