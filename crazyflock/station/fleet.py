"""The fleet: the only code that sends commands to the drones (cflib's public API).

arm / disarm (supervisor), land / stop (high-level commander), streamed velocity or position
setpoints (the takeoff climb too) and notify-setpoint-stop (commander), emergency stop
(supervisor). Queries
(parameters, log blocks, supervisor state) stay in `link`. Every call is per drone and guarded: a
failure is counted, logged as an event (the first of each kind per drone, so a 100 Hz stream
cannot flood the log) and listed in summary.json (`errors`); it never stops the other drones'
commands and is never swallowed silently.
"""

from __future__ import annotations

import numpy as np

ESTOP_REPEAT = 3         # an emergency stop is sent this many times (it is not acknowledged)


class Fleet:
    def __init__(self, cfs: list, labels: list[str], event, now=lambda: 0.0):
        self.cfs, self.labels = list(cfs), list(labels)
        self.event = event                     # event(text, level)
        self.now = now
        self.errors: dict[tuple[str, str], dict] = {}   # (drone, command) -> first error, count

    # ------------------------------------------------------------------ one guarded call
    def _each(self, command: str, idx, fn) -> list[int]:
        """fn(cf, i) for each drone index; returns the indices that failed."""
        failed = []
        for i in idx:
            i = int(i)
            try:
                fn(self.cfs[i], i)
            except Exception as exc:  # noqa: BLE001 -- one drone's failure must not stop the rest
                failed.append(i)
                self._failed(command, i, exc)
        return failed

    def _failed(self, command: str, i: int, exc: BaseException) -> None:
        key = (self.labels[i], command)
        rec = self.errors.get(key)
        if rec is None:
            self.errors[key] = {"drone": self.labels[i], "command": command, "error": repr(exc),
                                "t": round(float(self.now()), 3), "count": 1}
            self.event(f"{self.labels[i]}: {command} failed: {exc!r}", "error")
        else:
            rec["count"] += 1

    def error_list(self) -> list[dict]:
        return list(self.errors.values())

    # ------------------------------------------------------------------ commands
    def arm(self, idx, on: bool = True) -> list[int]:
        return self._each("arm" if on else "disarm", idx,
                          lambda cf, i: cf.supervisor.send_arming_request(bool(on)))

    def disarm(self, idx) -> list[int]:
        return self.arm(idx, False)

    def velocity(self, idx, vel: np.ndarray) -> list[int]:
        """World-frame velocity setpoints, vel (N, 3), yaw rate 0."""
        return self._each("velocity setpoint", idx, lambda cf, i: cf.commander.send_velocity_world_setpoint(
            float(vel[i, 0]), float(vel[i, 1]), float(vel[i, 2]), 0.0))

    def position(self, idx, pos: np.ndarray, yaw_deg: np.ndarray) -> list[int]:
        """World-frame position setpoints, pos (N, 3), yaw (N,) degrees."""
        return self._each("position setpoint", idx, lambda cf, i: cf.commander.send_position_setpoint(
            float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2]), float(yaw_deg[i])))

    def land(self, idx, z0: np.ndarray | None, duration_s: float) -> list[int]:
        """Stop the setpoint stream, then a high-level landing to each drone's start height."""
        def one(cf, i):
            cf.commander.send_notify_setpoint_stop()
            cf.high_level_commander.land(float(z0[i]) if z0 is not None else 0.0, float(duration_s))
        return self._each("land", idx, one)

    def stop(self, idx) -> list[int]:
        """Motors off (high-level stop), for drones on the ground."""
        return self._each("stop motors", idx, lambda cf, i: cf.high_level_commander.stop())

    def emergency_stop(self, idx) -> list[int]:
        def one(cf, i):
            for _ in range(ESTOP_REPEAT):
                cf.supervisor.send_emergency_stop()
        return self._each("emergency stop", idx, one)

    def stream(self, setpoints, idx, yaw_deg: np.ndarray) -> list[int]:
        if setpoints.mode == "velocity":
            return self.velocity(idx, setpoints.vel)
        return self.position(idx, setpoints.pos, yaw_deg)

    def apply(self, c, setpoints, targets: np.ndarray, z0, plan, yaw_deg: np.ndarray) -> None:
        """One tick of the mission's commands (`mission.Commands`): stream the setpoints to the
        `targets` (bool mask) -> land -> stop -> emergency stop. A drone whose land command fails
        is emergency-stopped (it cannot be left flying without a command)."""
        if setpoints is not None:
            self.stream(setpoints, np.flatnonzero(targets), yaw_deg)
        failed = self.land(c.land, z0, plan.land_s) if c.land else []
        if c.stop:
            self.stop(c.stop)
        estop = sorted(set(c.estop) | set(failed))
        if estop:
            self.emergency_stop(estop)
