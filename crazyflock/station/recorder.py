"""The recorder: events, ticks.csv, the flight's bookkeeping, summary.json, and the viz hand-off.

summary.json is written as the flight goes (at every phase change and at the end), so a crash
or a kill leaves what happened so far. Drawing never costs a deadline: the tick loop hands rerun
work to one worker thread through `viz_call`, which never blocks -- frames are dropped when the
worker is behind, events are always queued. The hand-off is generic (`viz_call(method, ...)`
calls that method of the viz object in the worker), so a viz can be given phases or anything else.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path

import numpy as np

from crazyflock._lazy import Lazy
from crazyflock.console import say
from crazyflock.station import safety as sf
from crazyflock.station.flightlog import FlightLog

_K = Lazy("crazyflock.station._kernels")
VIZ_BACKLOG = 8          # frames queued for the rerun worker before new ones are dropped


class Recorder:
    def __init__(self, log_dir: Path, clock, out=None, viz=None):
        self.log_dir = Path(log_dir)
        self.clock = clock
        self.t0 = clock.now()
        self.wall0 = time.monotonic()
        self.out = out or say            # a closed stdout silences the echo, never the flight
        self.log = FlightLog(self.log_dir)
        self.events: list[dict] = []
        self.summary: dict = {}
        self._lock = threading.Lock()
        self.viz = viz
        self._viz_q: queue.Queue | None = None
        self._viz_thread: threading.Thread | None = None
        self.viz_dropped = 0
        self._summary_warned = False
        # bookkeeping of the flight
        self.tick_ms: list[float] = []
        self.tick_cpu_ms: list[float] = []
        self.missed = 0                               # late ticks, the skipped periods included
        self.skipped = 0                              # periods skipped by a wake a period late
        self.dmin = math.inf                          # airborne phases (takeoff .. settle)
        self.dmin_land = math.inf                     # the landing, motors running
        self.dmin_land_pair: tuple[int, int] | None = None
        self.min_clear = math.inf
        self.collided_pairs: set[tuple[int, int]] = set()
        self.obstacle_hits: set[tuple[int, int]] = set()
        self.landing_contacts: set[tuple[int, int]] = set()   # of collided_pairs: in the landing

    def t(self) -> float:
        """Seconds since the flight started, on the flight's clock."""
        return self.clock.now() - self.t0

    # ------------------------------------------------------------------ events
    def event(self, text: str, level: str = "info") -> None:
        """Thread-safe (cflib's threads report lost links here)."""
        t = self.t()
        with self._lock:
            self.events.append({"t": round(t, 3), "level": level, "text": text})
            self.log.event(t, level, text)
        self.viz_call("event", t, text, level, frame=False)
        prefix = {"warning": "warning: ", "error": "ERROR: "}.get(level, "")
        self.out(f"[{t:7.2f}s] {prefix}{text}")

    def write_summary(self) -> None:
        with self._lock:
            self.summary["events"] = list(self.events)
            self.summary["duration_s"] = round(self.t(), 3)
            self.summary["wall_s"] = round(time.monotonic() - self.wall0, 3)
            ok = self.log.write_summary(self.summary) is not None
        if not ok and not self._summary_warned:   # the console still says why
            self._summary_warned = True
            self.out(f"[{self.t():7.2f}s] ERROR: summary.json not written: {self.log.summary_error}")

    # ------------------------------------------------------------------ per tick
    def proximity(self, pos: np.ndarray, active: np.ndarray, obstacles: np.ndarray,
                  collision_distance: float, landing: bool = False) -> None:
        """dmin, pairs closer than the collision distance, obstacle entries: on the airborne ticks
        and on the landing's (`landing`: `active` is then the drones whose motors run; its closest
        pair is kept apart, `dmin_land`, and its contacts count as collisions too: a pair still
        closing when the landing starts touches during it). The minima are kernel calls
        (`safety.closest_pair`); which pairs or drones are too close is worked out only on a tick
        that has one."""
        i, j, dmin = sf.closest_pair(pos, active)   # a drone without a position is never closest
        if landing:
            if dmin < self.dmin_land:
                self.dmin_land, self.dmin_land_pair = dmin, (i, j)
        else:
            self.dmin = min(self.dmin, dmin)
        if dmin < collision_distance:
            pok = np.isfinite(pos).all(1) & active
            d = np.where(pok[:, None] & pok[None, :], sf.pair_distances(pos), np.inf)
            for a, b in zip(*np.nonzero(np.triu(d < collision_distance, 1))):
                if landing and (int(a), int(b)) not in self.collided_pairs:
                    self.landing_contacts.add((int(a), int(b)))
                self.collided_pairs.add((int(a), int(b)))
        if len(obstacles):
            self._obstacles(pos, active, obstacles)

    def _obstacles(self, pos: np.ndarray, active: np.ndarray, obstacles: np.ndarray) -> None:
        """The closest approach to a post's edge, and the drones inside one."""
        clear = _K.min_clearance_kernel(_K.kernel_array(pos), _K.kernel_array(active, dtype=np.bool_),
                                        _K.kernel_array(obstacles))
        self.min_clear = min(self.min_clear, clear)
        if clear < 0:
            pok = np.isfinite(pos).all(1) & active
            dx = pos[:, None, 0] - obstacles[None, :, 0]
            dy = pos[:, None, 1] - obstacles[None, :, 1]
            inside = pok[:, None] & (np.sqrt(dx * dx + dy * dy) - obstacles[None, :, 2] < 0)
            for a, o in zip(*np.nonzero(inside)):
                self.obstacle_hits.add((int(a), int(o)))

    def timing(self, cost_ms: float, missed: int, cpu_ms: float = math.nan) -> None:
        """One tick's wall time, whether it missed its deadline, and its CPU (thread) time: wall
        well above CPU means the station waited for the core (the machine is loaded)."""
        self.tick_ms.append(cost_ms)
        self.tick_cpu_ms.append(cpu_ms)
        self.missed += missed

    # ------------------------------------------------------------------ viz hand-off
    def start_viz(self, flight) -> None:
        """The flight's scene (viz.flight_scene), then the worker that draws the rest."""
        if self.viz is None:
            return
        self.viz.flight_scene(flight, self.t())
        self._viz_q = queue.Queue()
        self._viz_thread = threading.Thread(target=self._viz_loop, daemon=True, name="viz")
        self._viz_thread.start()

    def viz_call(self, method: str, *args, frame: bool = True, **kwargs) -> bool:
        """Queue viz.<method>(*args, **kwargs) for the worker; a frame is dropped (False) when
        VIZ_BACKLOG items are already waiting. Never blocks."""
        q = self._viz_q
        if q is None:
            return False
        if frame and q.qsize() >= VIZ_BACKLOG:
            self.viz_dropped += 1
            return False
        q.put_nowait((method, args, kwargs))
        return True

    def _viz_loop(self) -> None:
        warned = set()
        while True:
            item = self._viz_q.get()
            if item is None:
                return
            method, args, kwargs = item
            try:
                getattr(self.viz, method)(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 -- drawing never stops a flight
                if method not in warned:
                    warned.add(method)
                    self.log.event(self.t(), "warning", f"rerun {method}: {exc!r}")

    def stop_viz(self) -> None:
        if self._viz_q is None:
            return
        self._viz_q.put(None)
        self._viz_thread.join(timeout=10)
        self._viz_q = None
        self.viz.close()

    def close(self) -> None:
        self.log.close()
        self.stop_viz()
