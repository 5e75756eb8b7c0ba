"""rerun logging of a flight, live (`--rerun`: spawns a viewer) and/or to an .rrd file.

Entities (world frame, metres; timelines `flight_time` and `tick`):
  world/arena            the geofence box (static)
  world/obstacles        obstacle cylinders (static); lost drones appear as world/lost_drones
  world/leader           the virtual leader
  world/drones           drone positions, labelled
  world/trails           one line strip per drone (last ~10 s)
  world/links            comm links: j heard by i this tick (policy's last_heard)
  world/setpoints        velocity setpoint arrows from each drone
  drones/{speed,nearest,link_quality,battery}   time series, one line per drone (labelled)
  events                 flight events as a text log
"""

from __future__ import annotations

from collections import deque

import numpy as np

ENTITIES = ["world/arena", "world/obstacles", "world/leader", "world/drones", "world/trails",
            "world/links", "world/setpoints", "events"]
SERIES = ["speed", "nearest", "link_quality", "battery"]


class FlightViz:
    """Thin wrapper over one rerun RecordingStream. Every call is cheap when disabled."""

    def __init__(self, name: str, labels: list[str], *, live: bool = False, save=None,
                 trail_s: float = 10.0, viz_hz: float = 20.0):
        import rerun as rr

        self.rr = rr
        self.labels = list(labels)
        self.rec = rr.RecordingStream("crazyflock_fly", make_default=False)
        self.rec.send_recording_name(name)
        if live:
            _viewer_on_path()
        if live and save:
            self.rec.spawn(connect=False)
            self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(save)))
        elif live:
            self.rec.spawn()
        elif save:
            self.rec.save(str(save))
        self.trails = [deque(maxlen=max(2, int(trail_s * viz_hz))) for _ in labels]
        self.colors = _palette(len(labels))
        self._named: dict[str, bool] = {}
        self._last_slow = -np.inf

    def _slow_due(self, t: float) -> bool:
        if t - self._last_slow >= 0.5:
            self._last_slow = t
            return True
        return False

    def static_scene(self, arena_min, arena_max, obstacles, z_top: float) -> None:
        rr, rec = self.rr, self.rec
        lo, hi = np.asarray(arena_min, float), np.asarray(arena_max, float)
        rec.log("world/arena", rr.Boxes3D(centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2],
                                          colors=[(120, 120, 120)]), static=True)
        if len(obstacles):
            o = np.asarray(obstacles)
            rec.log("world/obstacles", rr.Cylinders3D(
                lengths=np.full(len(o), z_top), radii=o[:, 2],
                centers=np.c_[o[:, :2], np.full(len(o), z_top / 2)],
                colors=[(200, 60, 60)] * len(o)), static=True)

    def event(self, t: float, text: str, level: str = "info") -> None:
        self.rec.set_time("flight_time", duration=float(t))
        lvl = {"info": "INFO", "warning": "WARN", "error": "ERROR"}.get(level, "INFO")
        self.rec.log("events", self.rr.TextLog(text, level=lvl))

    def tick(self, t: float, k: int, pos, vel, leader=None, links=None, sp_vel=None,
             lq=None, vbat=None, active=None, lost_obstacles=None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("flight_time", duration=float(t))
        rec.set_time("tick", sequence=int(k))
        pos = np.asarray(pos, float)
        ok = np.isfinite(pos).all(1)
        colors = [c if (active is None or active[i]) else (90, 90, 90)
                  for i, c in enumerate(self.colors)]
        rec.log("world/drones", rr.Points3D(np.where(ok[:, None], pos, 0.0), radii=0.05,
                                            colors=colors, labels=self.labels, show_labels=True))
        for i in np.flatnonzero(ok):
            self.trails[i].append(pos[i].copy())
        rec.log("world/trails", rr.LineStrips3D([np.array(tr) for tr in self.trails if len(tr) > 1]
                                                or [np.zeros((2, 3))], colors=[
            c for c, tr in zip(self.colors, self.trails) if len(tr) > 1] or None, radii=0.005))
        if leader is not None:
            rec.log("world/leader", rr.Points3D([leader], radii=0.06, colors=[(255, 200, 0)],
                                                labels=["leader"]))
        if links is not None:
            ii, jj = np.nonzero(np.triu(links | links.T, 1))
            segs = [np.stack([pos[a], pos[b]]) for a, b in zip(ii, jj) if ok[a] and ok[b]]
            rec.log("world/links", rr.LineStrips3D(segs, colors=[(80, 160, 255)], radii=0.003)
                    if segs else rr.Clear(recursive=False))
        if sp_vel is not None:
            sv = np.asarray(sp_vel, float)
            m = ok & np.isfinite(sv).all(1)
            if m.any():
                rec.log("world/setpoints", rr.Arrows3D(origins=pos[m], vectors=sv[m] * 0.5,
                                                       colors=[(60, 200, 60)]))
        speed = np.linalg.norm(np.asarray(vel, float)[:, :2], axis=1)
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        np.fill_diagonal(d, np.inf)
        nearest = np.min(np.where(np.isfinite(d), d, np.inf), axis=1)
        series = {"speed": speed, "nearest": np.where(np.isfinite(nearest), nearest, np.nan)}
        if self._slow_due(t):  # battery and link quality change slowly: 2 Hz
            if lq is not None:
                series["link_quality"] = np.asarray(lq, float)
            if vbat is not None:
                series["battery"] = np.asarray(vbat, float)
        for name, vals in series.items():  # one entity per metric, one line per drone
            if not self._named.get(name):
                rec.log(f"drones/{name}", rr.SeriesLines(names=self.labels, colors=self.colors),
                        static=True)
                self._named[name] = True
            rec.log(f"drones/{name}", rr.Scalars(vals))
        if lost_obstacles is not None and len(lost_obstacles):
            lo = np.asarray(lost_obstacles)
            rec.log("world/lost_drones", rr.Cylinders3D(
                lengths=np.full(len(lo), 0.3), radii=lo[:, 2],
                centers=np.c_[lo[:, :2], np.full(len(lo), 0.15)],
                colors=[(255, 120, 0)] * len(lo)))

    def close(self) -> None:
        try:
            self.rec.flush()
            self.rec.disconnect()
        except Exception:  # noqa: BLE001 -- the viewer may be gone
            pass


def _viewer_on_path() -> None:
    """rr.spawn looks for the `rerun` viewer on PATH; a venv's bin/ (where rerun-sdk installs it)
    is not on PATH when the venv is not activated (e.g. `.venv/bin/crazyflock fly ...`)."""
    import os
    import shutil
    import sys

    here = os.path.dirname(sys.executable)
    if shutil.which("rerun") is None and os.path.exists(os.path.join(here, "rerun")):
        os.environ["PATH"] = here + os.pathsep + os.environ.get("PATH", "")


def _palette(n: int) -> list[tuple[int, int, int]]:
    base = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
            (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
    return [base[i % len(base)] for i in range(n)]


def rrd_entities(path) -> set[str]:
    """Entity paths stored in an .rrd (read back with rerun's own chunk reader)."""
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(str(path)).stream()}
