"""The one source of time of a flight: the wall clock on drones, a simulated one in lockstep.

Everything in the station that waits or stamps (preflight waits, arming, the tick loop, state ages,
event times, the mission's timers) asks its clock, so the same flight runs in real time on
Crazyflies and, in a lockstep dry run, as fast as the CPU allows on the mock radio: there a
`sleep` advances the mock's firmware time tick by tick and returns once cflib has handled
every packet of those ticks (so a snapshot taken after it holds the states of its last tick).

Only the main thread may sleep on a clock (a lockstep clock is advanced by whoever sleeps).
"""

from __future__ import annotations

import time


class RealClock:
    """Wall time (time.monotonic): the clock of real flights and real-time dry runs."""

    lockstep = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def sleep_until(self, t: float) -> None:
        self.sleep(t - self.now())

    def settle(self) -> None:
        """Lockstep: wait until the replies to what was just sent are handled; here nothing."""


class LockstepClock:
    """Simulated time that advances only when the station sleeps: one mock tick at a time.

    `radio` is a `MockRadio(lockstep=True)`; `hooks` are called with the new time after each tick
    (tests use them to inject operator interrupts or faults at a simulated moment).
    """

    lockstep = True

    def __init__(self, radio, quiet_timeout_s: float = 5.0):
        self.radio = radio
        self.tick_s = radio.tick_s
        self.quiet_timeout_s = quiet_timeout_s
        self.hooks: list = []
        self.late_handoffs = 0       # ticks whose packets cflib had not handled within the timeout

    def now(self) -> float:
        return self.radio.now()

    def sleep(self, seconds: float) -> None:
        self.sleep_until(self.now() + seconds)

    def sleep_until(self, t: float) -> None:
        """Step the mock until its time reaches t (at least one tick when t is in the future)."""
        while self.now() < t - 1e-9:
            self.step()

    def step(self) -> None:
        self.radio.step()
        self.settle()
        for hook in list(self.hooks):
            hook(self.now())

    def settle(self) -> None:
        """Wait (wall time, no simulated time passes) until cflib has handled every packet the
        mock delivered, e.g. the replies to the last requests, so counters read after it agree
        from run to run."""
        if not self.radio.wait_quiet(self.quiet_timeout_s):
            self.late_handoffs += 1
