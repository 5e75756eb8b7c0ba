"""The example poly trajectories of flights/trajectories/, in Crazyswarm's CSV format.

    .venv/bin/python tools/make_trajectories.py [--out flights/trajectories]

Each trajectory is a list of knots (time, position x y z, velocity; acceleration and jerk 0 at
every knot); each piece between two knots is the 7th-order polynomial that meets both knots
(crazyflock.poly.poly7, the planner's own piece). Yaw stays 0. Rerunning it rewrites the same
files: the knots below are the whole design.

- rise.csv: a takeoff (relative): straight up to 0.30 m, a 0.12 m hook in +x while climbing, back
  above the start at 0.60 m after 3.25 s; flown reversed it is the landing of six_choreo.yaml.
- arc_leader.csv: the virtual leader of six_choreo.yaml (world frame): from (-1.65, 0) over the
  post at (0, 0) to (1.6, 0) along an arc through (0, 0.7) in 9 s, at rest at both ends.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from crazyflock.poly import PolyTrajectory, poly7

# (t s, (x, y, z) m, (vx, vy, vz) m/s)
RISE = [
    (0.00, (0.00, 0.0, 0.00), (0.00, 0.0, 0.00)),
    (1.25, (0.00, 0.0, 0.30), (0.12, 0.0, 0.20)),
    (2.25, (0.12, 0.0, 0.48), (0.00, 0.0, 0.15)),
    (3.25, (0.00, 0.0, 0.60), (0.00, 0.0, 0.00)),
]
ARC_LEADER = [
    (0.0, (-1.65, 0.00, 0.6), (0.00, 0.00, 0.0)),
    (2.5, (-0.80, 0.45, 0.6), (0.45, 0.20, 0.0)),
    (4.5, (0.00, 0.70, 0.6), (0.50, 0.00, 0.0)),
    (6.5, (0.80, 0.45, 0.6), (0.45, -0.20, 0.0)),
    (9.0, (1.60, 0.00, 0.6), (0.00, 0.00, 0.0)),
]


def through(knots) -> PolyTrajectory:
    """One poly7 piece per pair of knots, in each piece's local time; yaw 0."""
    coeffs, durs = [], []
    zero = np.zeros(4)
    for (t0, p0, v0), (t1, p1, v1) in zip(knots[:-1], knots[1:]):
        coeffs.append(poly7(np.r_[p0, 0.0], np.r_[v0, 0.0], zero, np.r_[p1, 0.0], np.r_[v1, 0.0],
                            zero, t1 - t0))
        durs.append(t1 - t0)
    c = np.array(coeffs)
    c[np.abs(c) < 1e-9] = 0.0          # round-off of the solve: exact zeros, no -0 in the file
    return PolyTrajectory(c + 0.0, np.array(durs))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parents[1]
    ap.add_argument("--out", type=Path, default=here / "flights" / "trajectories")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, knots in (("rise.csv", RISE), ("arc_leader.csv", ARC_LEADER)):
        traj = through(knots)
        traj.to_csv(args.out / name)
        t = np.linspace(0.0, traj.duration, 2001)
        _, v = traj.state(t)
        print(f"{args.out / name}: {traj.pieces} pieces, {traj.duration:g} s, top speed "
              f"{np.linalg.norm(v[:, :3], axis=1).max():.2f} m/s")


if __name__ == "__main__":
    main()
