"""A lockstep dry run judged on the mock's ground truth, not on the station's estimates.

    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py FLIGHT.yaml [--seed S]
    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py --case lhdrop-land|jitter|slowlink
    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py flights/six_obstacle.yaml \
        --set dry_run.all.latency_ms=60 --set dry_run.all.latency_at_s=11

(--case: the flight of a test, built with the tests' linear policy: `lhdrop-land` is
tests/test_fly.py::test_lighthouse_dropout_drops_that_drone[land], `jitter` the fault campaign's
150 + 50 ms latency flight, test_latency_with_jitter_lands_and_is_reproducible; `slowlink` the
flight of tests/test_fly.py::test_a_link_that_slows_in_the_air_lands_all, 60 ms from 10 s. --set
KEY=VALUE overrides a flight-file key, dotted, as tools/flight_dmin.py does.)

Flies FLIGHT as `crazyflock fly FLIGHT --dry-run --lockstep` does (its seed and faults, no viewer),
watches every drone's true state after each simulated tick, lets the drones settle 3 s after the
station is done (the firmware's watchdog acts), and prints: the exit code and reason, the true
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


def _min_airborne_separation(p: np.ndarray, air: np.ndarray) -> float:
    """Smallest distance between two drones, at least one of them in the air."""
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    d[~(air[:, None] | air[None, :])] = np.inf
    return float(d.min())


def _windowed(seen: list, edges: list) -> list[float]:
    """The least separation of (t, d) ticks in each [edges[k], edges[k + 1])."""
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        ds = [d for t, d in seen if a <= t < b]
        out.append(min(ds) if ds else float("inf"))
    return out


def _case(name: str) -> str:
    """The flight file of a test case (see the module docstring), written to a temp folder."""
    import sys
    from pathlib import Path

    import yaml

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_fly import linear_policy, test_flight

    d = Path(tempfile.mkdtemp(prefix="flight_truth_case_"))
    model = linear_policy(d / "linear.onnx")
    if name == "slowlink":
        return str(test_flight(d, model, name="slowlink_air",
                               dry_run={"all": {"latency_ms": 60.0, "latency_at_s": 10.0}}))
    if name == "lhdrop-land":
        return str(test_flight(d, model, name="lhdrop_land", safety={"on_position_lost": "land"},
                               dry_run={"drones": {"radio://0/80/2M/E7E7E7E705": {
                                   "lighthouse_dropout_at_s": 12.0, "lighthouse_dropout_s": 30.0}}}))
    path = test_flight(d, model, name="jitter", takeoff_s=1.5, hover_s=1.0, land_s=1.5,
                       leader={"speed": 0.85, "waypoints": [[-0.2, 0.0]]})
    spec = yaml.safe_load(path.read_text())
    spec["drones"] = [spec["drones"][i - 1] for i in (1, 2, 4, 5)]     # the campaign's DRONES
    spec["dry_run"].update(drones={}, seed=310, all={"latency_ms": 150.0, "jitter_ms": 50.0})
    spec["safety"]["max_link_delay_ms"] = 250.0      # as the test: the default refuses this link
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return str(path)


def main(argv=None) -> None:
    import cflib.crtp

    from crazyflock.radio import FaultConfig, MockRadio
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.config import load_flight
    from crazyflock.station.flight import FlightRunner

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", nargs="?")
    ap.add_argument("--case", choices=["lhdrop-land", "jitter", "slowlink"],
                    help="fly a test's flight instead")
    ap.add_argument("--seed", type=int, default=None, help="the mock's seed (default: the file's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a flight-file key (dotted, e.g. dry_run.all.latency_at_s=11)")
    args = ap.parse_args(argv)
    if (args.flight is None) == (args.case is None):
        ap.error("give a flight file or --case")
    path = args.flight or _case(args.case)
    if args.set:
        import os
        import sys

        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from flight_dmin import variant

        path = variant(path, 0.0, args.set)     # beside it (relative paths stay valid), removed below
        try:
            fl = load_flight(path)
        finally:
            os.remove(path)
    else:
        fl = load_flight(path)
    cflib.crtp.init_drivers()
    radio = MockRadio(seed=fl.spec.dry_run.seed if args.seed is None else args.seed, lockstep=True)
    for d in fl.spec.drones:
        radio.add_drone(d.uri, position=(*d.start, 0.0), yaw=d.yaw_deg, battery_v=fl.spec.dry_run.battery_v,
                        faults=FaultConfig.from_dict(fl.faults_for(d.uri)))
    radio.install()
    f = radio.f
    seen = {"dmin": np.inf, "t_dmin": None, "est_gap": np.zeros(fl.n), "t_tumble": {}, "ticks": []}

    def watch(now: float) -> None:
        air = f.motors | (f.p[:, 2] > 0.02)
        d = _min_airborne_separation(f.p, air)
        seen["ticks"].append((now, d))
        if d < seen["dmin"]:
            seen["dmin"], seen["t_dmin"] = d, now
        seen["est_gap"] = np.maximum(seen["est_gap"], np.where(air, np.linalg.norm(f.est_p - f.p, axis=1), 0))
        for i in np.flatnonzero(f.tumbled):
            seen["t_tumble"].setdefault(int(i), now)

    clock = LockstepClock(radio)
    clock.hooks.append(watch)
    runner = FlightRunner(fl, tempfile.mkdtemp(prefix="flight_truth_"), dry_run=True,
                          out=lambda s: None, clock=clock)
    try:
        code = runner.run()
        clock.hooks.clear()
        for _ in range(300):
            radio.step()
    finally:
        radio.uninstall()
        radio.close()
    s = runner.summary
    lab = fl.labels
    print(f"log {runner.log_dir}")
    print(f"one-way link delay measured (round trip / 2), ms: {s.get('link_delay_ms')}")
    print(f"exit {code}: {s['reason']}; summary: landed {s['landed']}, collisions {s['collisions']}, "
          f"dmin {s['dmin']}")
    closest = ("no two drones in the air" if not np.isfinite(seen["dmin"]) else
               f"min separation {seen['dmin']:.3f} m (t = {seen['t_dmin']:.2f} s, a drone in the air)")
    print(f"ground truth: {closest}; contacts: " + (", ".join(
        f"{lab[i]} at {t:.2f} s" for i, t in sorted(seen["t_tumble"].items())) or "none"))
    for e in s["events"]:
        if e["level"] == "error":
            print(f"  event t = {e['t']:.2f} s: {e['text']}")
    _latency_report(s, seen, radio, fl, runner.rec.t0)
    print("largest |estimate - truth| in the air, m: "
          + " ".join(f"{lab[i]} {g:.3f}" for i, g in enumerate(seen["est_gap"])))
    for i, u in enumerate(fl.uris):
        st = radio.true_state(u)
        print(f"  {lab[i]}: z {st['pos'][2]:.3f} m, motors {'ON' if st['motors_on'] else 'off'}, "
              f"{'CRASHED' if st['crashed'] else 'intact'}")


def _latency_report(s: dict, seen: dict, radio, fl, t_rec: float) -> None:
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
        f"{n} {d:.3f} m" for n, d in zip(names, _windowed(seen["ticks"], edges))))


if __name__ == "__main__":
    main()
