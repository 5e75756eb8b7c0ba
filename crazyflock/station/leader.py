"""The virtual leader's trajectory in the world frame: straight line, waypoints at constant speed,
or a poly trajectory (Crazyswarm's CSV, `TrajectoryLeader`).

The leader is not a drone: it is the reference the flock follows (paper's gamma agent). When the
trajectory ends the leader holds still and the flight hovers, then lands.
"""

from __future__ import annotations

import numpy as np


class LeaderPath:
    def __init__(self, start, speed, waypoints=(), direction=(1.0, 0.0), duration_s=None):
        self.speed = float(speed)
        pts = [np.asarray(start, dtype=np.float64)] + [np.asarray(w, dtype=np.float64)
                                                       for w in waypoints]
        if len(pts) == 1:  # a direction for duration_s seconds becomes one segment
            d = np.asarray(direction, dtype=np.float64)
            d = d / np.linalg.norm(d)
            pts.append(pts[0] + d * self.speed * float(duration_s))
        self.points = np.stack(pts)                                   # (M, 2)
        seg = np.diff(self.points, axis=0)
        self._len = np.linalg.norm(seg, axis=1)
        self._dir = np.divide(seg, self._len[:, None], out=np.zeros_like(seg),
                              where=self._len[:, None] > 0)
        self._t = np.concatenate([[0.0], np.cumsum(self._len / self.speed)])  # arrival times

    def duration(self) -> float:
        return float(self._t[-1])

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (2,) at time t seconds after the flocking phase starts."""
        if t >= self._t[-1]:
            return self.points[-1].copy(), np.zeros(2)
        t = max(t, 0.0)
        k = int(np.searchsorted(self._t, t, side="right") - 1)
        p = self.points[k] + self._dir[k] * self.speed * (t - self._t[k])
        return p, self._dir[k] * self.speed


class TrajectoryLeader:
    """The leader on a poly trajectory (crazyflock.poly, Crazyswarm's CSV): its x, y in the world
    frame, flown `timescale` times slower (Crazyswarm2's timescale); z and yaw are not used."""

    SAMPLE_S = 0.05          # `points`: the path sampled this often (plots, the viewer)

    def __init__(self, traj, timescale: float = 1.0):
        self.traj, self.timescale = traj, float(timescale)
        t = np.arange(0.0, self.duration() + self.SAMPLE_S, self.SAMPLE_S)
        self.points = traj.flown(np.minimum(t, self.duration()), timescale=self.timescale)[0][:, :2]

    def duration(self) -> float:
        return self.traj.duration * self.timescale

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (2,) at time t seconds after the flocking phase starts (held at
        the end point once the trajectory is over)."""
        p, v = self.traj.flown(np.array([t]), timescale=self.timescale)
        return p[0, :2], v[0, :2]
