"""The operator's interrupts (SIGINT / SIGTERM), heard from the moment `crazyflock fly` starts.

The first one stops the flight: before takeoff nothing flies (exit 130), after it every drone
lands. A second one is an emergency stop. The handler only records and prints (a signal handler
must not do I/O on the radio); every stage of the flight polls `stop_requested` / `emergency`.
"""

from __future__ import annotations

import signal
import sys


class Operator:
    def __init__(self):
        self.requests: list[str] = []

    @property
    def stop_requested(self) -> str | None:
        return self.requests[0] if self.requests else None

    @property
    def emergency(self) -> bool:
        return len(self.requests) >= 2

    def request(self, reason: str) -> None:
        self.requests.append(reason)

    def on_signal(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if not self.requests:
            print(f"\n{name}: stopping: landing all drones if any flies (send again for an "
                  "EMERGENCY STOP)", file=sys.stderr, flush=True)
        else:
            print(f"\n{name} again: EMERGENCY STOP", file=sys.stderr, flush=True)
        self.request(name)

    def install(self) -> dict:
        """Install the handler for SIGINT and SIGTERM; returns the previous handlers."""
        return {s: signal.signal(s, self.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}


OPERATOR = Operator()      # the process's operator (crazyflock fly installs it first thing)
