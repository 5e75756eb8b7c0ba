"""The flight summary a pilot reads on the console: a short table with units, limits and pass /
fail, rendered from summary.json's fields (the full record stays in that file) and the last
rows of ticks.csv (each drone's last position). Unknown or missing fields are skipped, so an
older or newer summary.json still renders.

Names: "closest pair (world)" is the smallest distance between two drones in the world frame,
in metres, over the airborne ticks (summary.json's `dmin`; "closest pair (landing)" is the same over
the landing's ticks, drones whose motors run: `dmin_landing`); the paper's Dmin is the mean over
the flock phase of each tick's minimum distance, in policy metres (`metrics.dmin`). They are
different numbers and never share a name on screen.

The flight's checks (pass / FAIL) are about the drones. The station's own timing (this computer,
not the drones) comes after them in a section of its own, marked ok / WARN, never pass / FAIL: a
WARN is not a failed flight and changes neither the verdict nor the exit code. Its thresholds:
"station ticks late" warns from the first late tick (summary.json's `missed_deadlines`: a tick
whose work ended after the next tick was due, plus the periods skipped when a wait woke a whole
period late; its share is of the ticks due, those run plus `ticks_skipped`), "station tick time"
when the p99 tick reaches the control period. In lockstep there is no deadline (simulated time
waits for the station), so neither is judged ("-").

Late ticks alone never land a flight; what they could make unsafe is guarded where it happens:
a tick that wakes a whole period late resyncs instead of bursting (station/loop.py); every
state's age counts from the drone's stamp, so safety checks where a drone is now (positions
carried forward by their age, safety.carried_forward) and drops a drone whose newest state is
older than `safety.link_timeout_s` (safety's stale-state row: that drone lands, its last
position an obstacle, the others land); late ticks are a warning event in the flight log at once
(station/status.py); and each drone's firmware levels out
after 0.5 s without a setpoint and stops its motors after 2 s (commander watchdog).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

LANDED_Z = 0.08           # m above its first logged height: on the ground (station.mission's rule)
PAPER = [("completion", "C", "{:d}"), ("mae", "MAE", "{:.3f}"), ("v", "V", "{:.4f}"),
         ("tau", "tau (policy m)", "{:.3f}"), ("dmin", "Dmin (paper: mean min, policy m)", "{:.3f}")]
# summary.json lists of drone labels and the state each one means (S1's and later fields)
DRONE_LISTS = [("dropped_drones", "lost (dropped)"), ("motors_stopped_in_air", "motors stopped in air"),
               ("stopped_in_air", "motors stopped in air"), ("fallen", "fallen"),
               ("stopped_by_time", "stopped by time (blind)")]


def summary_lines(summary: dict, log_dir: Path | None = None) -> list[str]:
    """The console's end-of-flight report."""
    s = summary
    verdict = "COMPLETE" if s.get("completed") else ("NOT FLOWN" if not s.get("took_off") else "NOT COMPLETE")
    out = [f"flight {s.get('flight', '?')}{' (dry run)' if s.get('dry_run') else ''}: {verdict}, "
           f"exit {s.get('exit_code', '?')}: {s.get('reason')}"]
    if s.get("took_off"):
        out += drone_table(s, last_positions(log_dir) if log_dir else {})
    out += checks_table(s)
    out += station_lines(s)
    out += paper_lines(s.get("metrics") or {})
    return out


def drone_table(s: dict, last: dict) -> list[str]:
    """One row per drone: landed / lost / ..., last position, battery, link."""
    labels = [str(x) for x in (s.get("labels") or list(last) or [])]
    if not labels:
        return [f"  drones: {s.get('landed', '?')}/{s.get('drones', '?')} on the ground"]
    state = {}
    for key, what in DRONE_LISTS:
        for lab in s.get(key) or []:
            state.setdefault(str(lab), what)
    rows = [f"  {'drone':8s} {'result':24s} {'last x, y, z (m)':>22s} {'battery V':>9s} {'link %':>6s}"]
    for lab in labels:
        r = last.get(lab, {})
        z, z0 = r.get("z", math.nan), r.get("z0", math.nan)
        res = state.get(lab) or ("landed" if z - z0 < LANDED_Z else
                                 "NOT on the ground" if math.isfinite(z) else "no position")
        pos = ", ".join(_f(r.get(k), 5, 2) for k in "xyz")
        rows.append(f"  {lab:8s} {res:24s} {pos:>22s} {_f(r.get('vbat'), 9, 2)} "
                    f"{_f(r.get('link_quality'), 6, 0)}")
    rows.append(f"  {s.get('landed', '?')}/{s.get('drones', len(labels))} on the ground")
    return rows


def checks_table(s: dict) -> list[str]:
    """value, limit, pass / fail of what safety watches (world frame)."""
    rows = [f"  {'check':34s} {'value':>14s} {'limit':>12s}  result"]

    def row(name, value, limit, ok):
        verdict = "-" if ok is None else ("pass" if ok else "FAIL")
        rows.append(f"  {name:34s} {value:>14s} {limit:>12s}  {verdict}")

    sep, d = s.get("min_separation_limit"), s.get("dmin")
    if d is not None:
        row("closest pair (world)", f"{d:.3f} m", _lim(">=", sep, "m"), None if sep is None else d >= sep)
    dl, hit = s.get("dmin_landing"), s.get("collision_distance")
    if dl is not None:
        who = "-".join(s.get("dmin_landing_pair") or [])
        row(f"closest pair (landing) {who}".strip(), f"{dl:.3f} m", _lim(">", hit, "m"),
            None if hit is None else dl > hit)
    if "collisions" in s:
        pairs = s.get("collision_pairs") or []
        row("collisions (pairs, posts)", f"{s['collisions']}" + (f" {pairs[:3]}" if pairs else ""),
            "0", s["collisions"] == 0)
    c = s.get("min_obstacle_clearance")
    if c is not None:
        row("post clearance (world, to edge)", f"{c:.3f} m", "> 0 m", c > 0)
    if s.get("packets_sent"):
        lost = f"{s.get('packets_lost', 0)} of {s.get('packets_received', '?')}"
        row("state packets lost", lost, "-", None)
    return rows


def station_lines(s: dict) -> list[str]:
    """The station's own timing (this computer, not the drones), ok / WARN (see the module
    docstring): late ticks, tick time, viewer frames dropped. [] before the first tick."""
    ticks = s.get("ticks")
    if not ticks:
        return []
    rate = None if s.get("clock") == "lockstep" else s.get("control_rate_hz")   # no deadline
    period = 1000.0 / rate if rate else None
    rows = ["  station timing (this computer, not the drones: a WARN does not fail the flight)"]

    def row(text: str, warn: bool | None) -> None:     # the mark first: never the checks' column
        rows.append(f"    {'-' if warn is None else ('WARN' if warn else 'ok'):4s}  {text}")

    late, mx = s.get("missed_deadlines", 0), s.get("tick_max_ms")
    due = ticks + s.get("ticks_skipped", 0) if "ticks_skipped" in s else max(ticks, late)
    text = f"station ticks late: {late} of {due} ({100.0 * late / due:.1f} %)"
    if mx is not None:
        text += f", longest tick {_f(mx, 0, 1)} ms"
    row(text + (f" (period {period:g} ms)" if period else " (lockstep: no deadline)"),
        late > 0 if period else None)
    p50, p99 = s.get("tick_p50_ms"), s.get("tick_p99_ms")
    if p99 is not None:
        row(f"station tick time p50 / p99 / max: {p50:.1f} / {p99:.1f} / {_f(mx, 0, 1)} ms"
            + (f" (WARN at a p99 >= {period:g} ms)" if period else ""),
            p99 >= period if period else None)
    if s.get("viz_frames_dropped"):
        row(f"viewer frames dropped: {s['viz_frames_dropped']}", None)
    return rows


def paper_lines(m: dict) -> list[str]:
    """The paper's metrics under their own names (flock phase, policy frame)."""
    if not m or m.get("error"):
        return [f"  paper metrics: {m.get('error') if m else 'none (no flock phase was flown)'}"]
    vals = []
    for key, name, fmt in PAPER:
        v = m.get(key)
        if v is not None:
            vals.append(f"{name} {fmt.format(int(v) if key == 'completion' else v)}")
    return [f"  paper metrics ({m.get('phase', 'flock')} phase, policy frame): " + ", ".join(vals)]


def last_positions(log_dir: Path) -> dict:
    """{label: {x, y, z, z0, vbat, link_quality}} from ticks.csv: each drone's last row (and its
    first height, to tell landed from not); {} without a readable ticks.csv."""
    out: dict = {}
    try:
        with open(Path(log_dir) / "ticks.csv", newline="") as fh:
            for r in csv.DictReader(fh):
                lab = r.get("drone")
                if lab is None:
                    continue
                v = {k: _float(r.get(k)) for k in ("x", "y", "z", "vbat", "link_quality")}
                if not all(math.isfinite(v[k]) for k in "xyz"):   # keep the last known position
                    v.update({k: out.get(lab, {}).get(k, math.nan) for k in "xyz"})
                v["z0"] = out.get(lab, {}).get("z0", v["z"])
                out[lab] = v
    except (OSError, csv.Error, UnicodeDecodeError):
        return {}
    return out


def _float(x) -> float:
    try:
        return float(x) if x not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _f(x, width: int, digits: int) -> str:
    return f"{'-':>{width}s}" if x is None or not math.isfinite(float(x)) else f"{float(x):{width}.{digits}f}"


def _lim(op: str, v, unit: str) -> str:
    return "-" if v is None else f"{op} {v:g} {unit}"
