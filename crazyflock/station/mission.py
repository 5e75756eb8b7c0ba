"""The mission: a pure state machine takeoff -> flock -> hover -> land -> done (settle after a loss).

`Mission.step(snapshot, findings, now)` decides; it never talks to a radio and never reads a
clock, so every decision (phase changes, dropping a drone, settle, the landing timeout, the
operator's interrupt and emergency stop) is unit-tested on hand-made snapshots. It returns the
`Commands` of this tick; the fleet sends them, in the order stream -> land -> stop -> estop.

The takeoff streams position setpoints (a smooth climb above each drone's start, `shaping.climb`)
instead of a high-level takeoff: a drone whose link dies is then stopped by its firmware's
setpoint watchdog in every phase (a high-level takeoff goes on hovering without a link). Only the
landing is high level: it ends on the ground without the station.

Choreography (the flight file's `takeoff:` / `land:` trajectories, `Choreo`): the takeoff is then
each drone's own planner flying the uploaded trajectory (start_trajectory; no watchdog until the
flock streams), and the planned landing ("flight complete") too. Every other landing (operator,
safety, a lost drone, a failed takeoff) stays the plain high-level land straight down, which is
right from any height; it uses land_s.

| finding                  | in takeoff / flock / hover / settle        | in land                          |
| ------------------------ | ------------------------------------------ | -------------------------------- |
| operator interrupt       | land all (exit 130)                        | keep landing                     |
| operator emergency       | emergency stop all (exit 4); confirmed     | the same                         |
|                          | (phase estop), then done                   |                                  |
| LAND_ALL (safety)        | land all (exit 1)                          | keep landing                     |
| DROP drone i (safety)    | land i (or stop its motors when its        | the same                         |
|                          | position is lost and on_position_lost is   |                                  |
|                          | stop); flock/hover: settle SETTLE_S around |                                  |
|                          | it, then land all; takeoff: land all       |                                  |
| BLIND_STOP drone i       | its motors stop (its keep-out holds a      | the same                         |
|                          | flying drone: drops.py, keepout.py)        |                                  |
"""

from __future__ import annotations

import numpy as np

from crazyflock.station import desk as dk
from crazyflock.station import handover as ho
from crazyflock.station.desk import (  # noqa: F401 -- the hand-overs' bounds, re-exported
    CATCH_VZ,
    LAND_RETRY_S,
    OFF_GIVE_UP_S,
    OFF_RETRY_S,
    TAKEOFF_GIVE_UP_S_HO,
)
from crazyflock.station.drops import BLIND_EXTRA_S, Drops  # noqa: F401 -- re-exported
from crazyflock.station.landing import (  # noqa: F401 -- re-exported
    LAND_SETTLE_S,
    LANDED_Z,
    REST_HOLD_S,
    REST_VZ,
    Landing,
)
from crazyflock.station.phases import (  # noqa: F401 -- the mission's vocabulary, re-exported
    AIRBORNE_PHASES,
    DONE,
    EXIT_EMERGENCY,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_SAFETY,
    EXIT_SETUP,
    FLOCK,
    HOVER,
    LAND,
    POLICY_PHASES,
    SETTLE,
    STOPPING,
    TAKEOFF,
    Commands,
)
from crazyflock.station.plan import LAND_PATH_S, Choreo, Plan, landing_path_problem  # noqa: F401
from crazyflock.station.safety import BLIND_STOP, DROP, ESTOP, INTERRUPT
from crazyflock.station.takeoff import (  # noqa: F401 -- re-exported
    TAKEOFF_GIVE_UP_S,
    TAKEOFF_GRACE_S,
    TAKEOFF_TOL_Z,
    Takeoff,
)

SETTLE_S = 1.0           # after a drone is lost, the others keep flocking (around it) this long


class Mission:
    """The state machine: the phases' shared flags (active, stopped), the flock, hover and settle
    phases, the emergency stop; the takeoff (`takeoff.Takeoff`), the landing (`landing.Landing`),
    the dropped drones (`drops.Drops`) and the hand-overs (`desk.Desk`) are its parts, each
    called with the mission."""

    def __init__(self, n: int, labels: list[str], plan: Plan):
        self.n, self.labels, self.plan = n, list(labels), plan
        self.phase = TAKEOFF
        self.code = EXIT_OK
        self.reason: str | None = None
        self.active = np.ones(n, dtype=bool)          # still part of the flock
        self.stopped = np.zeros(n, dtype=bool)        # motors stopped
        self.z0: np.ndarray | None = None             # start heights and positions (first step)
        self.xy0: np.ndarray | None = None
        self.t_phase = self.t_flock = self.settle_until = None
        self.t_takeoff = None
        self._hover_leader = None
        self._interrupt_noted = False
        self._pos = np.full((n, 3), np.nan)           # the last snapshot's positions
        self.takeoff = Takeoff()
        self.landing = Landing(n, plan)
        self.drops = Drops(n, plan)
        self.desk = dk.Desk(n, self.labels, plan, LANDED_Z)   # hand-overs, confirmed on telemetry

    # ------------------------------------------------------------------ views
    @property
    def airborne(self) -> bool:
        return self.phase in AIRBORNE_PHASES

    @property
    def watched(self) -> np.ndarray:
        """Drones safety checks: in the flight and motors still on."""
        return self.active & ~self.stopped

    @property
    def done(self) -> bool:
        return self.phase == DONE

    @property
    def landed(self) -> np.ndarray:
        return self.landing.landed

    @property
    def t_land(self) -> float | None:
        return self.landing.t_land

    @property
    def land_wait(self) -> float:
        return self.landing.wait

    @property
    def lost_obstacles(self) -> np.ndarray:
        """World [x, y, r] of the dropped drones (a new array whenever it changes)."""
        return self.drops.obstacles

    @property
    def blind(self) -> list[int]:
        return self.drops.blind

    @property
    def keepout(self):
        return self.drops.keepout

    # ------------------------------------------------------------------ transitions
    def start(self, now: float) -> Commands:
        """Take off (`takeoff.Takeoff.start`): the climb, or the takeoff trajectory."""
        return self.takeoff.start(self, now)

    def land_all(self, why: str, level: str, now: float, code: int | None = None,
                 c: Commands | None = None, planned: bool = False, apart=()) -> Commands:
        """Land every drone whose motors still run (`landing.Landing.begin`; `apart`: a pair too
        close, pushed apart first)."""
        return self.landing.begin(self, why, level, now, code, c if c is not None else Commands(), planned,
                                  apart)

    def emergency_stop(self, why: str, now: float, c: Commands | None = None) -> Commands:
        """Motors off on every drone, at once; the mission then only confirms it (STOPPING: the
        desk re-sends the stop to a drone whose motors do not read 0, and gives up after
        OFF_GIVE_UP_S) and is over once every drone is confirmed, given up or lost."""
        c = c if c is not None else Commands()
        if self.phase in (STOPPING, DONE):
            return c
        c.estop = list(range(self.n))
        self._note_in_air(np.flatnonzero(~self.stopped & ~self.landed))
        self.stopped[:] = True
        c.events.append((f"EMERGENCY STOP sent to all drones ({why})", "error"))
        self.reason = self.reason or "emergency stop"
        self.code = EXIT_EMERGENCY
        self.phase = STOPPING
        return c

    def _stopped_all(self, snap, c: Commands) -> None:
        """STOPPING -> DONE once every drone's motors-off is confirmed, given up or its link lost
        (a lost one is listed as never confirmed)."""
        if self.phase != STOPPING or not (self.desk.off_resolved | snap.lost).all():
            return
        off = self.desk.ho_off
        left = off.pending
        off.given_up |= left
        bad = [self.labels[i] for i in np.flatnonzero(off.given_up)]
        never = f"; never confirmed: {', '.join(bad)}" if bad else ""
        c.events.append((f"emergency stop: motors off confirmed by telemetry on {self.n - len(bad)}/"
                         f"{self.n} drones{never}", "error" if bad else "info"))
        self.phase, c.done = DONE, True

    def step(self, snap, findings, now: float) -> Commands:
        """This tick's commands: the decisions, then the hand-overs (re-sends, give-ups)."""
        c = self._decide(snap, findings, now)
        if self.z0 is not None:
            self.desk.watch_falls(snap, self.z0, now)
            self.desk.step(self, snap, now, c)
        self._stopped_all(snap, c)
        return c

    def _decide(self, snap, findings, now: float) -> Commands:
        c = Commands()
        if self.phase == DONE:
            c.done = True
            return c
        if self.phase == STOPPING:          # only the desk's confirmations and re-sends now
            return c
        self._pos = snap.pos
        if self.z0 is None:
            self.z0 = np.where(np.isfinite(snap.pos[:, 2]), snap.pos[:, 2], 0.0)
            self.xy0 = np.where(np.isfinite(snap.pos[:, :2]), snap.pos[:, :2], 0.0)
        findings = list(findings) + self.drops.findings(self, snap, now)
        if any(fd.action == ESTOP for fd in findings):
            return self.emergency_stop(next(fd.reason for fd in findings if fd.action == ESTOP), now, c)
        for fd in findings:
            self._act(fd, snap, now, c)
        self.takeoff.progress(self, snap, now, c)
        self._flock(now, c)
        if self.landing.progress(self, snap, now, c):
            return c
        self.drops.stops_by_time(self, now, c)
        self.drops.refresh(self, snap, now)
        return c

    def _act(self, fd, snap, now: float, c: Commands) -> None:
        """One finding: the operator's interrupt, a dropped drone, a blind one to stop, land all."""
        if fd.action == INTERRUPT:
            if self.phase != LAND:
                self.land_all(f"{fd.reason} received", "warning", now, c=c)
                self.code = EXIT_INTERRUPTED
            elif not self._interrupt_noted:
                c.events.append((f"{fd.reason} received while landing: the landing goes on", "warning"))
            self._interrupt_noted = True
        elif fd.action == DROP:
            self._drop(fd, snap, now, c)
        elif fd.action == BLIND_STOP:
            self.drops.blind_stop(self, fd, now, c)
        else:
            self.land_all(fd.reason, "error", now, EXIT_SAFETY, c, apart=fd.drones if fd.apart else ())

    # ------------------------------------------------------------------ per phase
    def _drop(self, fd, snap, now, c: Commands) -> None:
        """Drones lost: out of the flock (`drops.Drops.drop`); flock / hover: the others settle
        SETTLE_S around them, then land; takeoff: land all."""
        self.drops.drop(self, fd, snap, now, c)
        self.reason = self.reason or fd.reason
        settling = self.phase in (FLOCK, HOVER)
        c.events.append((f"{fd.reason}: dropped from the flock" + (
            ", its last position is an obstacle; the others settle, then land" if settling else ""),
            "error"))
        if settling:
            self.phase, self.settle_until = SETTLE, now + SETTLE_S
            self._hover_leader = None
        elif self.phase == TAKEOFF:
            self.land_all(fd.reason, "error", now, c=c)
        self.code = self.code or EXIT_SAFETY

    def _flock(self, now, c: Commands) -> None:
        if self.phase not in POLICY_PHASES:
            return
        p = self.plan
        tl = now - self.t_flock
        if self.phase == FLOCK:
            p_r, v_r = p.leader.state(tl)
            if tl >= p.leader.duration():
                self.phase, self.t_phase = HOVER, now
                c.events.append((f"leader trajectory done: hovering {p.hover_s:g} s", "info"))
        else:
            if self._hover_leader is None:      # the leader stops where it is
                self._hover_leader = p.leader.state(tl)[0]
            p_r, v_r = self._hover_leader, np.zeros(2)
        c.fly, c.leader = True, (np.asarray(p_r, float), np.asarray(v_r, float))
        if self.phase == HOVER and now - self.t_phase >= p.hover_s:
            self.land_all("flight complete", "info", now, c=c, planned=True)
        elif self.phase == SETTLE and now >= self.settle_until:
            lost = ", ".join(self.labels[i] for i in np.flatnonzero(~self.active))
            self.land_all(f"lost drone(s): {lost}", "error", now, c=c)

    # ------------------------------------------------------------------ hand-overs (the desk's)
    @property
    def down(self) -> np.ndarray:
        """Drones confirmed on the ground (`desk.Desk.down`)."""
        return self.desk.down(self.landed)

    @property
    def ho_land(self) -> ho.Handover:
        return self.desk.ho_land

    @property
    def ho_off(self) -> ho.Handover:
        return self.desk.ho_off

    @property
    def ho_up(self) -> ho.Handover:
        return self.desk.ho_up

    @property
    def fell(self) -> dict:
        return self.desk.fell

    @property
    def stopped_in_air(self) -> list[int]:
        return self.desk.stopped_in_air

    @property
    def stopped_in_air_at(self) -> dict:
        return self.desk.stopped_in_air_at

    def _note_in_air(self, idx, trust_z: bool = True) -> None:
        self.desk.note_in_air(idx, self._pos, self.z0, trust_z)
