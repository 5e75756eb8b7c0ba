"""How closely the drones fly a flight's takeoff / landing trajectories: the mock's ground truth.

    CRAZYFLOCK_TOC_CACHE=/tmp/toc .venv/bin/python tools/choreo_truth.py [flights/six_choreo.yaml]

Flies the flight as `crazyflock fly FILE --dry-run --lockstep` does (same seed and faults, no
viewer), records every drone's true position after each simulated tick and prints, per drone,
the largest distance from the polynomial during the takeoff trajectory (relative to the drone's
start) and during the planned landing trajectory (relative to where the drone was when it began).
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np


def main(argv=None) -> None:
    import cflib.crtp

    from crazyflock.commands.fly import dry_run_radio
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.config import load_flight
    from crazyflock.station.flight import FlightRunner

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", nargs="?", default="flights/six_choreo.yaml")
    fl = load_flight(ap.parse_args(argv).flight)
    trajs = dict(fl.uploads)
    cflib.crtp.init_drivers()
    radio = dry_run_radio(fl, lockstep=True).install()     # as `crazyflock fly --dry-run` builds it
    truth = {u: [] for u in fl.uris}
    clock = LockstepClock(radio)
    clock.hooks.append(lambda now: [truth[u].append(radio.true_state(u)) for u in fl.uris])
    runner = FlightRunner(fl, tempfile.mkdtemp(prefix="choreo_truth_"), dry_run=True,
                          out=lambda s: None, clock=clock)
    try:
        code = runner.run()
    finally:
        radio.uninstall()
        radio.close()
    m = runner.mission
    print(f"exit {code}: {runner.summary['reason']}; {runner.summary['landed']}/{fl.n} on the ground")
    for what, ch, t0 in (("takeoff", fl.takeoff_traj, m.t_takeoff), ("landing", fl.land_traj, m.t_land)):
        if ch is None or t0 is None or m.reason != "flight complete":
            continue
        errs = []
        for u in fl.uris:
            track = [s for s in truth[u] if t0 <= s["t"] <= t0 + ch.duration]
            p, _ = trajs[ch.tid].flown(np.array([s["t"] - t0 for s in track]), ch.reversed, ch.timescale)
            anchor = np.array(track[0]["pos"]) if what == "landing" else np.r_[
                fl.starts[fl.uris.index(u)], 0.0]
            pos = np.array([s["pos"] for s in track])
            errs.append(np.linalg.norm(pos - anchor - (p[:, :3] - p[0, :3]), axis=1).max())
        print(f"{what} ({ch.describe()}): largest distance from the polynomial per drone, m: "
              + " ".join(f"{e:.4f}" for e in errs))


if __name__ == "__main__":
    main()
