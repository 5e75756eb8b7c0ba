"""Piecewise 7th-order polynomials (the firmware's poly4d): the one home of their math.

The twin's high-level planner (crazyflock.radio.trajectory, .physics), the station's trajectory
leader and takeoff / landing choreography (crazyflock.station) and tools/make_trajectories.py all
use this module: `evaluate`, `piecewise` and `poly7` are the planner's maths (one piece, a plan of
pieces, a segment's piece), `path_fault` where a flown path leaves the arena or nears a post,
`PolyTrajectory` a whole trajectory as Crazyswarm's poly CSV files
hold it (uav_trajectories' output, read by Crazyswarm2's `Trajectory.loadcsv`): one row per piece,
`Duration,x^0..x^7,y^0..y^7,z^0..z^7,yaw^0..yaw^7`, ascending power-basis coefficients in the
piece's local time, metres and radians, an optional header row. Pure numpy: no cflib, no radio.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

ORDER = 8                              # coefficients per axis (7th-order polynomials)
POLY4D_BYTES = 4 * (4 * ORDER + 1)     # one piece in the trajectory memory: 32 float coefficients, duration
CSV_COLUMNS = 1 + 4 * ORDER            # Duration, then x, y, z, yaw coefficients
CSV_HEADER = ",".join(["Duration"] + [f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(ORDER)])
JOINT_TOL_M = 0.01                     # a piece must start within this of where the previous ended
_K = np.arange(float(ORDER))
_D2 = _K[2:] * (_K[2:] - 1)


def evaluate(c, tau):
    """Position, velocity, acceleration of polynomials c (N, A, 8) at local times tau (N,):
    three (N, A) arrays."""
    tau = np.asarray(tau, float)
    basis = np.zeros((len(tau), ORDER, 3))                   # t^k and its two derivatives
    pw = tau[:, None] ** _K[:-1]                             # (N, 7): t^0 .. t^6
    basis[:, 1:, 0] = pw * tau[:, None]
    basis[:, 0, 0] = 1.0
    basis[:, 1:, 1] = _K[1:] * pw
    basis[:, 2:, 2] = _D2 * pw[:, :-1]
    out = np.matmul(c, basis)                                # (N, A, 3)
    return out[..., 0], out[..., 1], out[..., 2]


def piecewise(c, ends, tau):
    """Position, velocity, acceleration (N, A) each of piecewise polynomials at times tau (N,)
    since their start, which the caller has clipped to the plan (pptraj piecewise_eval): a time
    falls in the first piece that ends at or after it, past the last in the last. c (N, P, A, 8)
    and cumulative end times ends (N, P) (inf: an unused slot), one plan per time, or (P, A, 8)
    and (P,): one plan for every time."""
    tau = np.asarray(tau, float)
    if c.ndim == 4 and c.shape[1] == 1:            # every plan is one piece (go_to, takeoff, land)
        return evaluate(c[:, 0], tau)
    k = np.minimum((ends < tau[:, None]).sum(axis=-1), c.shape[-3] - 1)
    rows = (np.arange(len(k)),) if c.ndim == 4 else ()
    start = np.where(k > 0, ends[(*rows, np.maximum(k - 1, 0))], 0.0)
    return evaluate(c[(*rows, k)], tau - start)


def poly7(p0, v0, a0, p1, v1, a1, T):
    """(A, 8) coefficients of the 7th-order polynomial from (p0, v0, a0, jerk 0) to
    (p1, v1, a1, jerk 0) in T seconds: the planner's piece for go_to, takeoff, land, spiral."""
    T = max(float(T), 1e-3)
    rows = []
    for t in (0.0, T):
        for d in range(4):
            row = np.zeros(ORDER)
            for k in range(d, ORDER):
                row[k] = math.factorial(k) / math.factorial(k - d) * t ** (k - d)
            rows.append(row)
    z = np.zeros_like(np.asarray(p0, float))
    rhs = np.stack([p0, v0, a0, z, p1, v1, a1, z], axis=0)   # (8, A)
    return np.linalg.solve(np.array(rows), rhs).T


class PathFault(NamedTuple):
    """Where a flown path first goes wrong (`path_fault`)."""
    sample: int                  # the first sample outside the box, or the one closest to the post
    post: int | None = None      # None: it leaves the box; else the row of posts it nears
    clear: float = 0.0           # m from that post's edge at `sample` (negative: inside it)


def path_fault(q, lo, hi, posts, clearance) -> PathFault | None:
    """The first thing wrong with a flown path q (T, D) (x, y first), or None: a sample outside
    the box lo..hi (D,) each (lo None: no box), else the first of posts (M, 3: x, y, radius) whose
    edge it passes closer than `clearance` to. The one check of a takeoff / landing path: the
    flight file's validation (every drone's path) and the landing's (from where each drone is)."""
    if lo is not None:
        out = np.flatnonzero(((q < lo) | (q > hi)).any(axis=1))
        if len(out):
            return PathFault(int(out[0]))
    for m, (cx, cy, r) in enumerate(np.asarray(posts, float).reshape(-1, 3)):
        clear = np.hypot(q[:, 0] - cx, q[:, 1] - cy) - r
        k = int(np.argmin(clear))
        if clear[k] < clearance:
            return PathFault(k, m, float(clear[k]))
    return None


class TrajectoryFileError(ValueError):
    """A poly CSV that cannot be flown; the message says where (`line N: ...`) and what."""


class PolyTrajectory:
    """P pieces: coefficients (P, 4, 8) for x, y, z, yaw (m, rad) and durations (P,) in s."""

    def __init__(self, coeffs, durations):
        self.coeffs = np.asarray(coeffs, float).reshape(-1, 4, ORDER)
        self.durations = np.asarray(durations, float).reshape(-1)
        self._ends = np.cumsum(self.durations)

    @property
    def pieces(self) -> int:
        return len(self.durations)

    @property
    def duration(self) -> float:
        return float(self._ends[-1])

    def state(self, t):
        """Position and velocity (T, 4) each at trajectory times t (T,); held at rest before the
        start and after the end (the planner's piecewise_eval)."""
        t_in = np.atleast_1d(np.asarray(t, float))
        p, v, _ = piecewise(self.coeffs, self._ends, np.clip(t_in, 0.0, self.duration))
        v[(t_in < 0.0) | (t_in > self.duration)] = 0.0
        return p, v

    def flown(self, t, reversed: bool = False, timescale: float = 1.0):
        """Position and velocity (T, 4) at times t (T,) after start_trajectory(time_scale=
        timescale, reversed=reversed) -- before any relative shift."""
        u = np.asarray(t, float) / timescale
        p, v = self.state(self.duration - u if reversed else u)
        return p, v * ((-1.0 if reversed else 1.0) / timescale)

    def to_csv(self, path) -> None:
        rows = np.column_stack([self.durations, self.coeffs.reshape(self.pieces, -1)])
        Path(path).write_text(CSV_HEADER + "\n" + "\n".join(
            ",".join(f"{x:.10g}" for x in r) for r in rows) + "\n")

    @classmethod
    def from_csv(cls, path) -> "PolyTrajectory":
        """Read and check a poly CSV: column count, numbers, positive durations, continuous
        joints. Raises FileNotFoundError or TrajectoryFileError."""
        try:
            text = Path(path).read_text()
        except UnicodeDecodeError:
            raise TrajectoryFileError("not a text file") from None
        except IsADirectoryError:
            raise TrajectoryFileError("is a folder, not a CSV file") from None
        rows = []
        for n, line in enumerate(text.splitlines(), start=1):
            cells = [x.strip() for x in line.split(",")]
            if not line.strip() or (n == 1 and cells[0].lower().startswith("duration")):
                continue
            if len(cells) != CSV_COLUMNS:
                raise TrajectoryFileError(
                    f"line {n}: {len(cells)} columns, expected {CSV_COLUMNS} "
                    f"(Duration, x^0..x^7, y^0..y^7, z^0..z^7, yaw^0..yaw^7)")
            try:
                vals = [float(x) for x in cells]
            except ValueError:
                bad = next(x for x in cells if not _is_float(x))
                raise TrajectoryFileError(f"line {n}: {bad!r} is not a number") from None
            if not all(math.isfinite(x) for x in vals):
                raise TrajectoryFileError(f"line {n}: values must be finite")
            if vals[0] <= 0.0:
                raise TrajectoryFileError(f"line {n}: duration {vals[0]:g} s must be positive")
            rows.append((n, vals))
        if not rows:
            raise TrajectoryFileError("no pieces (one row per piece: "
                                      "Duration, x^0..x^7, y^0..y^7, z^0..z^7, yaw^0..yaw^7)")
        traj = cls([r[1][1:] for r in rows], [r[1][0] for r in rows])
        traj._check_joints([r[0] for r in rows])
        return traj

    def _check_joints(self, lines) -> None:
        ends = evaluate(self.coeffs[:-1], self.durations[:-1])[0][:, :3]
        starts = self.coeffs[1:, :3, 0]
        for k, gap in enumerate(np.linalg.norm(starts - ends, axis=1)):
            if gap > JOINT_TOL_M:
                raise TrajectoryFileError(
                    f"line {lines[k + 1]}: the piece starts {gap:.3f} m from where the previous one "
                    f"ends (pieces must join within {JOINT_TOL_M:g} m)")


def _is_float(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True
