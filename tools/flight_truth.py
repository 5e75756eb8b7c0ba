"""A lockstep dry run judged on the mock's ground truth, not on the station's estimates.

    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py FLIGHT.yaml [--seed S]
    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/flight_truth.py --case lhdrop-land | jitter

(--case: the flight of a test, built with the tests' linear policy: `lhdrop-land` is
tests/test_fly.py::test_lighthouse_dropout_drops_that_drone[land], `jitter` the fault campaign's
150 + 50 ms latency flight, test_latency_with_jitter_lands_and_is_reproducible.)

Flies FLIGHT as `crazyflock fly FLIGHT --dry-run --lockstep` does (its seed and faults, no viewer),
watches every drone's true state after each simulated tick, lets the drones settle 3 s after the
station is done (the firmware's watchdog acts), and prints: the exit code and reason, the true
minimum distance between two drones while either was in the air, the drones that touched
(propeller contact: both tumble), the largest gap between a drone's estimate and its true
position, and each drone's final true state (on the floor, motors off, crashed).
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


def _case(name: str) -> str:
    """The flight file of a test case (see the module docstring), written to a temp folder."""
    import sys
    from pathlib import Path

    import yaml

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_fly import linear_policy, test_flight

    d = Path(tempfile.mkdtemp(prefix="flight_truth_case_"))
    model = linear_policy(d / "linear.onnx")
    if name == "lhdrop-land":
        return str(test_flight(d, model, name="lhdrop_land", safety={"on_position_lost": "land"},
                               dry_run={"drones": {"radio://1/60/2M/E7E7E7E705": {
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

    from crazyflock.commands.fly import dry_run_radio
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.config import load_flight
    from crazyflock.station.flight import FlightRunner

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", nargs="?")
    ap.add_argument("--case", choices=["lhdrop-land", "jitter"], help="fly a test's flight instead")
    ap.add_argument("--seed", type=int, default=None, help="the mock's seed (default: the file's)")
    args = ap.parse_args(argv)
    if (args.flight is None) == (args.case is None):
        ap.error("give a flight file or --case")
    fl = load_flight(args.flight or _case(args.case))
    cflib.crtp.init_drivers()
    radio = dry_run_radio(fl, lockstep=True, seed=args.seed).install()   # as `fly --dry-run` builds it
    f = radio.f
    seen = {"dmin": np.inf, "t_dmin": None, "est_gap": np.zeros(fl.n), "t_tumble": {}}

    def watch(now: float) -> None:
        air = f.motors | (f.p[:, 2] > 0.02)
        d = _min_airborne_separation(f.p, air)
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
    print("largest |estimate - truth| in the air, m: "
          + " ".join(f"{lab[i]} {g:.3f}" for i, g in enumerate(seen["est_gap"])))
    for i, u in enumerate(fl.uris):
        st = radio.true_state(u)
        print(f"  {lab[i]}: z {st['pos'][2]:.3f} m, motors {'ON' if st['motors_on'] else 'off'}, "
              f"{'CRASHED' if st['crashed'] else 'intact'}")


if __name__ == "__main__":
    main()
