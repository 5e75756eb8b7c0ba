"""The takeoff phase: every drone climbs to the flight's altitude in takeoff_s (position setpoints
streamed from the next step, `shaping.climb`), or its own planner flies the uploaded takeoff
trajectory (`plan.Choreo`, start_trajectory: its start confirmed by the desk's hand-over).
Flocking starts once every drone still in the flight is within TAKEOFF_TOL_Z of the altitude
(checked from takeoff_s + TAKEOFF_GRACE_S); one still not there TAKEOFF_GIVE_UP_S after
takeoff_s lands the flight.

Pure, like the mission that calls it with itself (`m`: phase, its times, the shared flags, the
desk, land_all).
"""

from __future__ import annotations

import numpy as np

from crazyflock.station.phases import EXIT_SAFETY, FLOCK, TAKEOFF, Commands

TAKEOFF_TOL_Z = 0.15     # m: every drone within this of the altitude before flocking starts
TAKEOFF_GRACE_S = 0.3    # after takeoff_s, before the altitude is checked
TAKEOFF_GIVE_UP_S = 3.0  # after takeoff_s: still not at altitude -> land


class Takeoff:
    """No state of its own: the mission's plan (`m.plan`, read at each call) and its times."""

    def start(self, m, now: float) -> Commands:
        """Take off: every drone climbs to the altitude in takeoff_s (streamed from the next
        step), or starts the takeoff trajectory now."""
        c, p = Commands(), m.plan
        m.phase, m.t_phase = TAKEOFF, now
        m.t_takeoff = now
        up = p.takeoff_traj
        if up is not None:
            c.takeoff_traj = list(range(m.n))
            m.desk.ho_up.send(range(m.n), now)
        how = f"on {up.describe()}" if up else f"in {p.takeoff_s:g} s"
        c.events.append((f"takeoff to {p.altitude:g} m {how}", "info"))
        return c

    def progress(self, m, snap, now: float, c: Commands) -> None:
        """In the takeoff: the climb's time; at the altitude, flocking starts; still short of it
        TAKEOFF_GIVE_UP_S after takeoff_s, land all."""
        p = m.plan
        if m.phase != TAKEOFF:
            return
        c.climb = None if p.takeoff_traj else now - m.t_phase
        if now - m.t_phase < p.takeoff_s + TAKEOFF_GRACE_S:
            return
        ok = m.active & np.isfinite(snap.pos).all(1)
        if (np.abs(snap.pos[ok, 2] - p.altitude) < TAKEOFF_TOL_Z).all():
            m.phase, m.t_flock = FLOCK, now
            c.reset_policy, c.climb = True, None
            c.events.append((f"at {p.altitude:g} m: flocking behind the leader for "
                             f"{p.leader.duration():.1f} s", "info"))
        elif now - m.t_phase > p.takeoff_s + TAKEOFF_GIVE_UP_S:
            bad = [m.labels[i] for i in np.flatnonzero(ok)
                   if abs(snap.pos[i, 2] - p.altitude) >= TAKEOFF_TOL_Z]
            m.land_all(f"takeoff did not reach {p.altitude:g} m: {', '.join(bad)}", "error", now,
                       EXIT_SAFETY, c)
