"""The mission's hand-over desk: each drone's land (or landing trajectory), motors-off and
takeoff-trajectory start as `handover.Handover`s, confirmed on its telemetry (`handover`'s signs),
re-sent, caught, given up; and what the summary says of each drone (fallen, stopped in the air,
confirmed down). Pure: `Mission.step` calls `Desk.step` after its decisions, on its snapshot."""

from __future__ import annotations

import numpy as np

from crazyflock.station.handover import (
    HL_ACTIVE,
    Handover,
    _after,
    landing_sign,
    motors_off_sign,
    telemetry_less,
)

LAND_RETRY_S = 0.25      # a land not confirmed on telemetry this long after its send is re-sent
#                          (well inside the firmware's 0.5 s setpoint watchdog / 2 s motor cut)
OFF_RETRY_S = 0.25       # the same for a motors-off (stop) command
OFF_GIVE_UP_S = 1.5      # motors-off never confirmed this long: given up, listed in the summary
TAKEOFF_GIVE_UP_S_HO = 1.0   # a takeoff trajectory's start re-sent this long at most (a later
#                              start would fall out of step with the others; the altitude check
#                              then lands all)
FALL_MARGIN_VZ = 0.5     # m/s faster down than the planned landing's peak: the drone fell
GAP_S = 0.05             # s between a drone's state stamps (5 samples missed): judge the gap
GAP_FALL_Z = 0.15        # m: a gap's fall counts from above this (a landing's last cut is below)
CATCH_VZ = -0.2          # m/s: coming down while the planner does not fly it: the hand-over left
#                          it without a setpoint (notify arrived, land lost): caught by the stream


class Desk:
    """The mission's hand-overs: each drone's land (or landing trajectory), motors-off and
    takeoff-trajectory start, confirmed on its telemetry, re-sent, caught, given up; and what the
    summary says of each drone (fallen, stopped in the air, confirmed down). `Mission.step` calls
    `step(mission, snap, now, commands)` after its decisions; it appends the re-sends."""

    def __init__(self, n: int, labels: list[str], plan, landed_z: float):
        self.n, self.labels, self.plan, self.landed_z = n, list(labels), plan, landed_z
        self.ho_land = Handover(n, "land", LAND_RETRY_S, plan.landing_timeout_s)
        self.ho_off = Handover(n, "motors off", OFF_RETRY_S, OFF_GIVE_UP_S)
        self.ho_up = Handover(n, "takeoff trajectory", LAND_RETRY_S, TAKEOFF_GIVE_UP_S_HO)
        self._land_traj = np.zeros(n, dtype=bool)     # its land is the landing trajectory
        self._hl_before = np.zeros(n, dtype=bool)     # the planner flew it when the land was sent
        self._z_sent = np.full(n, np.nan)
        self._p_sent = np.full((n, 3), np.nan)        # where it was when its land was first sent
        self._holding = np.zeros(n, dtype=bool)       # caught: streamed until its land is re-sent
        self.trusted_off = np.zeros(n, dtype=bool)    # no motor telemetry: the stop is trusted
        self.estopped = np.zeros(n, dtype=bool)       # its motors-off is an emergency stop
        self.fell: dict[int, list[float]] = {}        # drone -> position where it fell
        self.stopped_in_air: list[int] = []
        self.stopped_in_air_at: dict[int, list[float]] = {}
        self._gap_vz = -2.5 * plan.altitude / max(plan.land_s, 0.1)   # a planned landing's peak
        self._fall_vz = self._gap_vz - FALL_MARGIN_VZ                 # ... and a fall's, past it
        self._seen_t = np.full(n, -np.inf)            # each drone's last state: its stamp (s) ...
        self._seen_z = np.full(n, np.nan)             # ... height and position (watch_falls)
        self._seen_p = np.full((n, 3), np.nan)
        self._waited = np.zeros(n, dtype=bool)        # a tick found it GAP_S or more without a state
        self._noted: set[tuple[str, int]] = set()

    @property
    def off_resolved(self) -> np.ndarray:
        """Motors-off confirmed, given up, or trusted (no telemetry to confirm it)."""
        return self.ho_off.confirmed | self.ho_off.given_up | self.trusted_off

    def down(self, landed: np.ndarray) -> np.ndarray:
        """Drones confirmed on the ground: landed (height), motors off (telemetry, or trusted on a
        drone that logs none), neither fallen nor stopped in the air (not a landing, and its
        estimate may be frozen)."""
        off = self.ho_off.confirmed | self.trusted_off
        gone = set(self.fell) | set(self.stopped_in_air_at)
        return landed & off & np.array([i not in gone for i in range(self.n)])

    def step(self, m, snap, now, c) -> None:
        """Confirm, re-send and give up the pending lands and motors-off; register this tick's new
        ones. A land never confirmed is given up at landing_timeout_s (the landing timeout then
        stops its motors); a motors-off never confirmed after OFF_GIVE_UP_S is listed."""
        new_land, new_traj, new_off = list(c.land), list(c.land_traj), list(c.stop) + list(c.estop)
        self._takeoff_handover(m, snap, now, c)
        if new_land or new_traj:              # this tick's new requests first: not re-sent now
            idx = np.array(new_land + new_traj, dtype=np.int64)
            self._land_traj[idx] = False
            self._land_traj[np.array(new_traj, dtype=np.int64)] = True
            bits = np.full(self.n, -1) if snap.sup is None else snap.sup
            self._hl_before[idx] = (bits[idx] >= 0) & ((bits[idx] & HL_ACTIVE) != 0)
            self._z_sent[idx] = snap.pos[idx, 2]
            self._p_sent[idx] = snap.pos[idx]
            self._holding[idx] = False
            self.ho_land.send(idx, now)
        if new_off:
            self.estopped[list(c.estop)] = True
            quiet = telemetry_less(snap)
            self.trusted_off[new_off] |= quiet[new_off]
            self.ho_off.send([i for i in new_off if not quiet[i]], now)
        sent = self.ho_land.sent_at
        ok = landing_sign(snap, sent, now, self._z_sent, self._hl_before, m.z0, self.landed_z)
        # a drone the planner already flew (a takeoff trajectory) stays flown if its land is
        # lost: no hurry, and its land first has to turn it round before it shows a descent
        retry = np.where(self._hl_before, max(LAND_RETRY_S, self.plan.land_s / 2), LAND_RETRY_S)
        again, gave_up = self.ho_land.update(ok & ~m.stopped & ~self._holding, now, retry)
        self.ho_land.cancel(m.stopped)     # motors stopped: its land is moot
        for i in again:
            (c.land_traj if self._land_traj[i] else c.land).append(int(i))
            self._note(c, "land", i, f"{self.labels[i]}: landing not confirmed by its telemetry: "
                       "land re-sent (until it is, or landing_timeout_s)", "warning")
        for i in gave_up:
            c.events.append((f"{self.labels[i]}: landing never confirmed by its telemetry "
                             f"within {self.plan.landing_timeout_s:g} s", "error"))
        self._catch(m, snap, now, again, c)
        again, gave_up = self.ho_off.update(motors_off_sign(snap, self.ho_off.sent_at, now), now)
        for i in again:
            (c.estop if self.estopped[i] or i in self.stopped_in_air_at else c.stop).append(int(i))
            self._note(c, "off", i, f"{self.labels[i]}: motors off not confirmed by its telemetry: "
                       "re-sent", "warning")
        for i in gave_up:
            c.events.append((f"{self.labels[i]}: motors off never confirmed by its telemetry "
                             f"within {OFF_GIVE_UP_S:g} s", "error"))

    def _takeoff_handover(self, m, snap, now, c) -> None:
        """A takeoff trajectory's start is confirmed by the planner taking over (bit 8 after the
        send), re-sent while it is not, for TAKEOFF_GIVE_UP_S_HO at most."""
        if not self.ho_up.pending.any():
            return
        if m.phase != "takeoff" or snap.sup is None:
            self.ho_up.cancel(np.ones(self.n, dtype=bool))
            return
        self.ho_up.cancel(snap.sup < 0)       # no supervisor bits: nothing can confirm it
        ok = (_after(snap.sup_age, self.ho_up.sent_at, now) & (snap.sup >= 0)
              & ((snap.sup & HL_ACTIVE) != 0))
        again, _ = self.ho_up.update(ok, now)
        for i in again:
            c.takeoff_traj.append(int(i))
            self._note(c, "up", i, f"{self.labels[i]}: takeoff trajectory not confirmed by its "
                       "telemetry: re-sent", "warning")

    def _catch(self, m, snap, now, resent, c) -> None:
        """A drone whose land is pending, coming down in states after the send while its
        supervisor bits (after the send too) say the planner does not fly it, lost its setpoint in
        the hand-over: position setpoints hold it where its landing began until the land is
        re-sent (the next re-send stops them again)."""
        if snap.sup is not None:
            pend = self.ho_land.pending & ~self._hl_before & np.isfinite(self._p_sent).all(1)
            fresh = _after(snap.sup_age, self.ho_land.last_at, now)
            idle = fresh & (snap.sup >= 0) & ((snap.sup & HL_ACTIVE) == 0)
            vz, z = snap.vel[:, 2], snap.pos[:, 2]
            sinking = np.isfinite(vz) & (vz < CATCH_VZ) & np.isfinite(z) & (z - m.z0 > self.landed_z)
            caught = pend & idle & sinking & ~self._holding
            caught[resent] = False
            for i in np.flatnonzero(caught):
                self._note(c, "catch", i, f"{self.labels[i]}: coming down without its planner after "
                           "the land's hand-over: held by position setpoints, land re-sent", "warning")
            self._holding |= caught
        self._holding &= self.ho_land.pending
        self._holding[resent] = False
        # a re-sent land goes out behind one position setpoint where the drone is: it ends any
        # plan an earlier land left behind (its notify lost), so the planner that takes over
        # flies this land from here, not an old one from further down its time
        fresh_pos = np.isfinite(snap.pos).all(1)
        renew = [int(i) for i in resent if fresh_pos[i] and not self._hl_before[i]]
        if self._holding.any() or renew:
            mine = [int(i) for i in np.flatnonzero(self._holding)] + renew
            pos = self._p_sent.copy() if c.hold_pos is None else c.hold_pos   # (the landing's own holds)
            pos[mine] = self._p_sent[mine]
            pos[renew] = snap.pos[renew]
            c.hold, c.hold_pos = list(c.hold) + mine, pos

    def _note(self, c, kind: str, i, text: str, level: str) -> None:
        """An event the first time it happens to a drone (a lossy link re-sends often)."""
        if (kind, int(i)) not in self._noted:
            self._noted.add((kind, int(i)))
            c.events.append((text, level))

    def note_in_air(self, idx, pos, z0, trust_z: bool = True) -> None:
        """Drones whose motors are stopped while they may be flying: listed with their (last
        estimated) positions; with trust_z, one whose estimate says it is on the ground is not."""
        for i in idx:
            i = int(i)
            if i in self.stopped_in_air_at:
                continue
            z = pos[i, 2]
            if trust_z and z0 is not None and np.isfinite(z) and z - z0[i] < self.landed_z:
                continue                          # on the ground: not in the air
            self.stopped_in_air.append(i)
            self.stopped_in_air_at[i] = [float(x) for x in pos[i]]

    def watch_falls(self, snap, z0, now: float) -> None:
        """A drone coming down faster than any planned landing, still above landed_z, fell (or was
        stopped in the air). Not the last centimetres of a landing whose planner cut the motors
        at the end of its polynomial while the PID trailed (a drop from ~0.1 m reaches 1.5 m/s
        only at the floor: the fault campaign's judge takes a cut below 0.15 m as a landing).
        Across a gap in its states (GAP_S or more between the drone's stamps, and a tick in
        between that found its last state that old) the descent is
        judged on the two samples around it: a drone last seen above GAP_FALL_Z that came down
        faster on average than a planned landing's peak speed fell in the gap, though no sample
        shows it falling (log data lost on a congested radio: then it must not read as landed)."""
        vz, z = snap.vel[:, 2], snap.pos[:, 2]
        fast = (np.isfinite(vz) & (vz < self._fall_vz) & (snap.age < 0.5) & np.isfinite(z)
                & (z - z0 > self.landed_z))
        stamp = now - np.where(np.isfinite(snap.age), snap.age, np.inf)
        new = np.isfinite(stamp) & np.isfinite(z) & (stamp > self._seen_t + 1e-9)
        self._waited |= ~new & (now - self._seen_t >= GAP_S)    # a tick saw its last state old
        gap = (new & self._waited & (stamp - self._seen_t >= GAP_S)
               & (self._seen_z - z0 > max(self.landed_z, GAP_FALL_Z)))
        rate = (z - self._seen_z) / np.maximum(stamp - self._seen_t, 1e-9)
        for i in np.flatnonzero(fast | (gap & (rate < self._gap_vz))):
            at = snap.pos[i] if fast[i] else self._seen_p[i]       # a gap's: where it was last seen
            self.fell.setdefault(int(i), [float(x) for x in at])
        self._seen_t[new], self._seen_z[new], self._seen_p[new] = stamp[new], z[new], snap.pos[new]
        self._waited[new] = False
