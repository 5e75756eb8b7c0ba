"""A lockstep dry run judged on the mock's ground truth, not on the station's estimates.

    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py FLIGHT.yaml [--seed S]
    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py --case lhdrop-land|jitter|slowlink
    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py flights/six_obstacle.yaml \
        --set dry_run.all.latency_ms=60 --set dry_run.all.latency_at_s=11

(--case: the flight of a test, built by crazyflock/radio/testflights.py as the test builds it, with
the tests' linear policy: `lhdrop-land` is tests/test_fly.py::test_lighthouse_dropout_drops_that_drone[land],
`jitter` the fault campaign's 150 + 50 ms latency flight, test_latency_with_jitter_lands_and_is_reproducible;
`slowlink` tests/test_fly.py::test_a_link_that_slows_in_the_air_lands_all[all], 60 ms from 10 s.
--set KEY=VALUE overrides a flight-file key, dotted, as tools/flight_dmin.py does.)

Flies FLIGHT as `crazyflock fly FLIGHT --dry-run --lockstep` does (its seed and faults, no viewer),
watches every drone's true state after each simulated tick, lets the drones settle after the station is
done (groundtruth.settle_on_the_ground: until every drone is down, at most 3 s: the firmware's
watchdog acts), and prints: the exit code and reason, the true
minimum distance between two drones while either was in the air, the drones that touched
(propeller contact: both tumble), the largest gap between a drone's estimate and its true
position, and each drone's final true state (on the floor, motors off, crashed). A flight whose
latency fault starts in flight (`latency_at_s`) also gets when it started, when the station's
first finding came and its delay after the start, and the true closest pair before the latency,
from its start to that finding, and from the finding to the end.
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from crazyflock.radio.groundtruth import Watch, settle_on_the_ground
from crazyflock.radio.testflights import CASES, case_flight


def main(argv=None) -> None:
    import cflib.crtp

    from crazyflock.commands.fly import dry_run_radio
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.config import load_flight
    from crazyflock.station.flight import FlightRunner

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", nargs="?")
    ap.add_argument("--case", choices=sorted(CASES), help="fly a test's flight instead")
    ap.add_argument("--seed", type=int, default=None, help="the mock's seed (default: the file's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a flight-file key (dotted, e.g. dry_run.all.latency_at_s=11)")
    args = ap.parse_args(argv)
    if (args.flight is None) == (args.case is None):
        ap.error("give a flight file or --case")
    fl = _load(args.flight or case_flight(args.case, tempfile.mkdtemp(prefix="flight_truth_case_")),
               args.set, load_flight)
    cflib.crtp.init_drivers()
    radio = dry_run_radio(fl, lockstep=True, seed=args.seed).install()   # as `fly --dry-run` builds it
    watch = Watch(radio)
    clock = LockstepClock(radio)
    clock.hooks.append(watch)
    runner = FlightRunner(fl, tempfile.mkdtemp(prefix="flight_truth_"), dry_run=True,
                          out=lambda s: None, clock=clock)
    try:
        code = runner.run()
        clock.hooks.clear()
        truth = settle_on_the_ground(radio, fl.uris, early=False)
    finally:
        radio.uninstall()
        radio.close()
    s = runner.summary
    lab = fl.labels
    print(f"log {runner.log_dir}")
    print(f"one-way link delay measured (round trip / 2), ms: {s.get('link_delay_ms')}")
    print(f"exit {code}: {s['reason']}; summary: landed {s['landed']}, collisions {s['collisions']}, "
          f"dmin {s['dmin']}")
    closest = ("no two drones in the air" if not np.isfinite(watch.dmin) else
               f"min separation {watch.dmin:.3f} m (t = {watch.t_dmin:.2f} s, a drone in the air)")
    print(f"ground truth: {closest}; contacts: " + (", ".join(
        f"{lab[i]} at {t:.2f} s" for i, t in sorted(watch.t_tumble.items())) or "none"))
    for e in s["events"]:
        if e["level"] == "error":
            print(f"  event t = {e['t']:.2f} s: {e['text']}")
    _latency_report(s, watch, radio, fl, runner.rec.t0)
    print("largest |estimate - truth| in the air, m: "
          + " ".join(f"{lab[i]} {g:.3f}" for i, g in enumerate(watch.est_gap)))
    for i, st in enumerate(truth):
        print(f"  {lab[i]}: z {st['pos'][2]:.3f} m, motors {'ON' if st['motors_on'] else 'off'}, "
              f"{'CRASHED' if st['crashed'] else 'intact'}")


def _load(path, sets: list[str], load_flight):
    """The flight at `path`, with tools/flight_dmin.py's --set overrides applied (a variant file
    beside it, so relative paths stay valid, removed once read)."""
    if not sets:
        return load_flight(path)
    import os
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from flight_dmin import variant

    path = variant(str(path), 0.0, sets)
    try:
        return load_flight(path)
    finally:
        os.remove(path)


def _latency_report(s: dict, watch: Watch, radio, fl, t_rec: float) -> None:
    """A latency fault that starts in flight: when, when the station found something, the true
    closest pair before, in between and after (the flight's clock is the mock's; events count
    from t_rec)."""
    starts = [(d.first_open + d.faults.latency_at_s, d) for d in radio.drones
              if d.faults.latency_at_s is not None and (d.faults.latency_ms or d.faults.jitter_ms)
              and d.first_open is not None]
    if not starts:
        return
    t_lat = min(t for t, _ in starts)
    t0 = min(d.first_open for d in radio.drones if d.first_open is not None)
    slow = ", ".join(f"{fl.labels[d.index]} {d.faults.latency_ms:g}+{d.faults.jitter_ms:g}"
                     for _, d in starts)
    found = [e for e in s["events"] if e["level"] == "error" and e["t"] + t_rec >= t_lat - 1e-9]
    print(f"latency from t = {t_lat - t0:.2f} s after the first connect ({slow} ms)")
    if not found:
        print("  no finding after it")
        edges = [-np.inf, t_lat, np.inf]
    else:
        t_f = found[0]["t"] + t_rec
        print(f"  first finding after it at t = {t_f - t0:.2f} s, {t_f - t_lat:.2f} s after the "
              f"start: {found[0]['text']}")
        edges = [-np.inf, t_lat, t_f, np.inf]
    names = ["before the latency", "latency to the finding", "finding to the end"]
    print("  ground truth min separation: " + "; ".join(
        f"{n} {d:.3f} m" for n, d in zip(names, watch.least_between(edges))))


if __name__ == "__main__":
    main()
