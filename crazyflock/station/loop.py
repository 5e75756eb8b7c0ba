"""The tick loop at the control rate: takeoff to the mission's end.

Each tick: clock -> link.snapshot() -> safety findings (and the operator's) -> mission.step()
-> policy + shaping (when the mission flies) -> fleet.apply() -> recorder (ticks.csv, the
viewer, timing) -> the pilot's status line. An exception in the loop lands the swarm
(station/rescue.py). `FlightRunner` (station/flight.py) runs it between setup and verdict.
"""

from __future__ import annotations

import contextlib
import sys
import time

import numpy as np

from crazyflock.station import safety as sf
from crazyflock.station.rescue import EmergencyLanding
from crazyflock.station.mission import EXIT_SAFETY, LAND
from crazyflock.station.shaping import Shaper, climb


class TickLoop:
    """The flight from takeoff until the mission is done: one `_tick` per control period."""

    def __init__(self, flight, mission, link, fleet, clock, operator, rec, status, policy,
                 on_exception):
        self.f, self.spec, self.n, self.labels = flight, flight.spec, flight.n, flight.labels
        self.mission, self.link, self.fleet, self.clock = mission, link, fleet, clock
        self.operator, self.rec, self.status, self.policy = operator, rec, status, policy
        self.on_exception = on_exception     # writes traceback.txt (FlightRunner._traceback)
        self._prepare()

    def event(self, text: str, level: str = "info") -> None:
        self.rec.event(text, level)

    def fly(self) -> None:
        """Takeoff, then ticks until the mission is done; an exception in them lands the swarm."""
        m, clock = self.mission, self.clock
        self._apply(m.start(clock.now()), None)
        self.phase_changed()
        with _fast_thread_switch(not clock.lockstep):
            try:
                self._loop()
            except Exception as exc:  # noqa: BLE001 -- land on any bug in the tick
                self._loop_failed(exc)

    def _prepare(self) -> None:
        """What every tick reuses: the shaper, the geofence, the yaws, the caches."""
        f, spec, s = self.f, self.spec, self.spec.safety
        self.shaper = Shaper(self.n, f.dt, spec.control, s, f.frame, spec.arena.min, spec.arena.max,
                             spec.altitude_m)
        self._low_batt_since = np.full(self.n, np.inf)
        self._arena_lo, self._arena_hi = (np.array(b, float) for b in (spec.arena.min, spec.arena.max))
        self._yaw = np.array([d.yaw_deg for d in spec.drones])
        self._viz_every = max(1, int(round(spec.control.rate_hz / spec.control.viz_hz)))
        self._obst_for = self._obst_p = None          # _policy_obstacles' cache
        self._nan3 = np.full((self.n, 3), np.nan)     # ticks.csv's cells of a setpoint not sent
        self._log_alarm = False

    def _loop(self) -> None:
        dt = self.f.dt
        next_t, k = self.clock.now(), 0
        while not self.mission.done:
            next_t = self._wait_tick(next_t, dt)
            self._tick(k, next_t + dt)
            next_t += dt
            k += 1

    def _loop_failed(self, exc: Exception) -> None:
        m = self.mission
        self.on_exception()
        self.event(f"exception in the flight loop: {exc!r}: landing", "error")
        m.reason = m.reason or f"exception: {exc!r}"
        m.code = EXIT_SAFETY
        self.rec.summary["exception"] = repr(exc)
        EmergencyLanding(self.f, m, self.link, self.fleet, self.clock, self.operator, self._apply,
                         self.event)(self.rec.summary.get("exception"))

    def phase_changed(self) -> None:
        """summary.json as it stands, and the phase to the viz."""
        self.rec.summary["phase"] = self.mission.phase
        self.rec.write_summary()
        self.rec.viz_call("phase", self.rec.t(), self.mission.phase, frame=False)

    def _log_findings(self) -> list:
        """A flight log that cannot be written (a full disk) is a safety event: the swarm lands,
        the flight goes on without the log (the recorder stops writing it)."""
        err = self.rec.log.failed
        if err is None or self._log_alarm:
            return []
        self._log_alarm = True
        return [sf.Finding(sf.LAND_ALL, f"flight log write failed ({err}): landing without the log")]

    def _wait_tick(self, next_t: float, dt: float) -> float:
        """Sleep (on the clock) until this tick's deadline; a whole period late: resync."""
        self.clock.sleep_until(next_t)
        now = self.clock.now()
        if now - next_t > dt:
            skipped = int((now - next_t) / dt)
            self.rec.missed += skipped
            self.rec.skipped += skipped
            next_t = now
        return next_t

    # ------------------------------------------------------------------ one tick
    def _tick(self, k: int, deadline: float) -> None:
        """snapshot -> findings -> mission -> setpoints -> fleet; then the records."""
        m = self.mission
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        now = self.clock.now()
        snap = self.link.snapshot()
        airborne = m.airborne
        findings = self._findings(snap, now, airborne)
        phase = m.phase
        c = m.step(snap, findings, now)
        u, sp = self._command(snap, c, now)
        if m.phase != phase:
            self.phase_changed()
        if c.done:
            return
        self._record(k, now, snap, c, u, sp, airborne)
        self.rec.timing((time.perf_counter() - t_start) * 1000.0, int(self.clock.now() > deadline),
                        (time.thread_time() - cpu_start) * 1000.0)
        self.status.tick(self.rec, m, snap)

    def _findings(self, snap, now: float, airborne) -> list:
        """The operator's, the safety checks' (on states carried forward by their age) and the
        flight log's findings this tick."""
        m, s = self.mission, self.spec.safety
        return (sf.operator_findings(self.operator.stop_requested, self.operator.emergency)
                + sf.check_tick(sf.carried_forward(snap, s.link_timeout_s), m.watched, self.labels,
                                self._arena_lo, self._arena_hi, s, self._low_batt_since, now,
                                airborne)
                + self._log_findings())

    def _command(self, snap, c, now: float):
        """The mission's command sent: the policy's setpoints while it flies, the climb during
        the takeoff, none otherwise. Returns (policy output u, setpoints or None)."""
        m = self.mission
        u, sp, targets = np.zeros((self.n, 2)), None, m.active
        if c.fly:
            u, sp = self._policy_setpoints(snap, c, now)
        elif c.climb is not None:
            sp = climb(m.xy0, m.z0, self.spec.altitude_m, c.climb, self.spec.takeoff_s)
            targets = m.watched
        self._apply(c, sp, targets)
        return u, sp

    def _record(self, k: int, now: float, snap, c, u, sp, airborne) -> None:
        """Proximity bookkeeping, the ticks.csv row, and every viz_every-th tick the viewer."""
        m, f = self.mission, self.f
        if airborne:
            self.rec.proximity(snap.pos, m.active, f.obstacles, self.spec.safety.collision_distance_m)
        elif m.phase == LAND:                  # motors run until each is down: contacts still count
            self.rec.proximity(snap.pos, m.watched, f.obstacles, self.spec.safety.collision_distance_m,
                               landing=True)
        heard = self.policy.last_heard.sum(1) if c.fly else np.zeros(self.n, dtype=int)
        nan3 = self._nan3
        t = now - self.rec.t0
        self.rec.log.tick(t, k, m.phase, self.labels, f.uris, m.active, snap,
                          nan3 if sp is None else sp.pos, nan3 if sp is None else sp.vel, u, heard,
                          self.link, leader=c.leader)
        if self.rec.viz is not None and k % self._viz_every == 0:
            self._viz_tick(t, k, snap, c, sp)

    def _viz_tick(self, t: float, k: int, snap, c, sp) -> None:
        m = self.mission
        p_r = c.leader[0] if c.leader is not None else None
        self.rec.viz_call("tick", t, k, snap.pos.copy(), snap.vel.copy(),
                          leader=None if p_r is None else (p_r[0], p_r[1], self.spec.altitude_m),
                          links=self.policy.last_heard.copy() if c.fly else None,
                          sp_vel=None if sp is None else sp.vel.copy(), lq=snap.lq.copy(),
                          vbat=snap.vbat.copy(), active=m.active.copy(), age=snap.age.copy(),
                          lost_obstacles=m.lost_obstacles.copy())

    def _policy_setpoints(self, snap, c, now):
        """One batched policy call and its setpoints; a non-finite output lands everyone. (The
        paper's metrics, MAE against the expert included, are computed after the flight from
        ticks.csv: `outcome.paper_metrics`.)"""
        m, fm = self.mission, self.f.frame
        active = m.active
        if c.reset_policy:
            self.policy.reset()
            self.shaper.reset(snap.pos)
        p_r, v_r = c.leader
        pp, vp = self.shaper.policy_inputs(snap.pos, snap.vel, snap.age, snap.delay)   # + link delay
        prp, vrp = fm.pos_to_policy(p_r), fm.vec_to_policy(v_r)
        u = self.policy.step(pp, vp, prp, vrp, self._policy_obstacles(), active=active)
        if not np.isfinite(u).all() and not np.isfinite(u[active]).all():   # the usual tick: 2 calls
            bad = [self.labels[i] for i in np.flatnonzero(active & ~np.isfinite(u).all(1))]
            m.land_all(f"non-finite policy output for {', '.join(bad)}", "error", now, EXIT_SAFETY, c)
            c.fly = False
            return np.zeros((self.n, 2)), None
        return u, self.shaper.step(u, snap.pos, snap.vel, active)

    def _policy_obstacles(self) -> np.ndarray:
        """The posts and the dropped drones' last positions in the policy frame, converted again
        only when a drone was dropped (`Mission.lost_obstacles` is then a new array)."""
        lost = self.mission.lost_obstacles
        if self._obst_for is not lost:
            obst_w = np.vstack([self.f.obstacles, lost]) if len(lost) else self.f.obstacles
            self._obst_p, self._obst_for = self.f.frame.obstacles_to_policy(obst_w), lost
        return self._obst_p

    def _apply(self, c, setpoints, targets=None) -> None:
        m = self.mission
        self.fleet.apply(c, setpoints, m.active if targets is None else targets, m.z0, m.plan, self._yaw)
        for text, level in c.events:
            self.event(text, level)



@contextlib.contextmanager
def _fast_thread_switch(on: bool):
    """Real time: cflib's threads and the viz worker yield the GIL fast (lockstep waits for them
    each tick: no deadline to keep)."""
    old = sys.getswitchinterval()
    if on:
        sys.setswitchinterval(0.0005)
    try:
        yield
    finally:
        sys.setswitchinterval(old)
