"""The flight sequence: the units of the station, wired together.

setup (station/setup.py: radio budget -> connect, cached TOCs -> firmware params, read back ->
trajectory upload -> log blocks -> preflight -> arm) -> takeoff and the tick loop at the control
rate (station/loop.py) -> the verdict and summary (station/outcome.py) -> disarm -> close links.

Each tick: clock -> link.snapshot() -> safety findings (and the operator's) -> mission.step()
-> policy + shaping (when the mission flies) -> fleet.apply() -> recorder. The clock is the one
source of time (real, or lockstep on the mock radio); the mission decides, the fleet is the only
code that commands the drones, the recorder keeps ticks.csv, summary.json and the viz hand-off.
An exception in the tick loop lands the swarm (station/rescue.py).

The runner never calls sys.exit: `run()` returns an exit code and always writes summary.json.
"""

from __future__ import annotations

import traceback
from pathlib import Path

from crazyflock.station import outcome
from crazyflock.station.clock import RealClock
from crazyflock.station.config import Flight
from crazyflock.station.fleet import Fleet
from crazyflock.station.link import SwarmLink
from crazyflock.station.loop import TickLoop
from crazyflock.station.mission import (  # noqa: F401 -- exit codes and constants re-exported
    AIRBORNE_PHASES,
    EXIT_EMERGENCY,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_SAFETY,
    EXIT_SETUP,
    FLOCK,
    LANDED_Z,
    SETTLE_S,
    TAKEOFF_TOL_Z,
    Mission,
    Plan,
)
from crazyflock.station.operator import Operator
from crazyflock.station.recorder import Recorder
from crazyflock.station.setup import Abort, FlightSetup  # noqa: F401 -- Abort re-exported
from crazyflock.station.status import FlightStatus


class FlightRunner:
    """One flight: setup, the tick loop, the verdict; always a summary.json (see above)."""

    def __init__(self, flight: Flight, log_dir: Path, *, viz=None, dry_run: bool = False,
                 out=None, policy=None, clock=None, operator: Operator | None = None):
        self.f = flight
        self.spec = flight.spec
        self.log_dir = Path(log_dir)
        self.dry_run = dry_run
        self.policy = policy if policy is not None else flight.runner
        self.n = flight.n
        self.labels = flight.labels
        self.clock = clock if clock is not None else RealClock()
        self.operator = operator if operator is not None else Operator()
        self.status = FlightStatus(flight, out)        # the pilot's live line (station/status.py)
        self.rec = Recorder(self.log_dir, self.clock, out or self.status.line.event, viz)
        self.setup = FlightSetup(flight, self.clock, self.rec, self.operator)   # holds link, fleet
        self.mission = Mission(self.n, self.labels, Plan.from_flight(flight))
        from crazyflock.station._kernels import warm_up    # numba: imported with a flight only

        warm_up()                # the tick's kernels compiled / loaded before anything connects

    # ------------------------------------------------------------------ operator, events
    def request_stop(self, reason: str) -> None:
        """First SIGINT/SIGTERM: controlled landing. Second: emergency stop."""
        self.operator.request(reason)

    @property
    def summary(self) -> dict:
        return self.rec.summary

    @property
    def events(self) -> list[dict]:
        return self.rec.events

    def event(self, text: str, level: str = "info") -> None:
        self.rec.event(text, level)

    @property
    def link(self) -> SwarmLink | None:
        """The swarm's link from the moment connect made it (a failed connect still closes it)."""
        return self.setup.link

    @property
    def fleet(self) -> Fleet | None:
        return self.setup.fleet

    # ------------------------------------------------------------------ the whole flight
    def run(self) -> int:
        code = EXIT_SETUP
        self._start_summary()
        self._stage("setup")
        self.rec.start_viz(self.f)
        try:
            code = self._run()
        except Abort as exc:
            self.summary["reason"] = str(exc)
            self.event(str(exc), "error")
            code = exc.code
            self._disarm()
        except Exception as exc:  # noqa: BLE001 -- a bug must still close links and log
            self.summary["reason"] = f"internal error: {exc!r}"
            self.event(f"internal error: {exc!r} (see traceback.txt)", "error")
            self._traceback()
            code = EXIT_SAFETY if self.summary.get("took_off") else EXIT_SETUP
            self._disarm()
        finally:
            self._close_links()
            self._close_log(code)
        return code

    def fly_connected(self, link, fleet) -> int:
        """Fly takeoff -> flock -> land on a swarm that is already connected, set up and armed:
        `link` serves snapshots (`SwarmLink.snapshot`), `fleet` sends the commands. `run()` is
        the flight; this is the tick loop alone, for tools that stand in for the radio
        (tools/bench_station.py's stub link). Returns the exit code; writes summary.json."""
        self.setup.attach(link, fleet)
        self._start_summary()
        self._stage("armed")
        code = EXIT_SAFETY
        try:
            code = self._fly()
        finally:
            self._close_log(code)
        return code

    def _run(self) -> int:
        """The setup stages (each may abort: nothing has flown), then the flight."""
        su = self.setup
        su.check_stop()
        self._announce()
        su.radio_budget()                  # before the failure it predicts (nothing connected yet)
        self._stage("connect")
        su.connect()
        su.check_stop()
        self._stage("parameters")
        su.params()
        su.check_stop()
        su.upload()
        su.start_logging()
        self._stage("preflight")
        su.preflight()
        su.check_stop()
        self._stage("arm")
        su.arm()
        su.check_stop()
        return self._fly()

    def _announce(self) -> None:
        self.event(f"flight {self.spec.name}: {self.n} drones, "
                   f"{'dry run on the mock radio' if self.dry_run else 'REAL drones'}"
                   f"{' (lockstep clock)' if self.clock.lockstep else ''}, log {self.log_dir}")
        if hasattr(self.policy, "describe"):
            self.event(f"policy {self.policy.describe()}")

    # ------------------------------------------------------------------ the log, the links
    def _start_summary(self) -> None:
        self.rec.summary.update(outcome.initial_summary(self.f, self.dry_run, self.clock.lockstep))

    def _stage(self, name: str) -> None:
        """summary.json rewritten (atomically) at each stage: a killed station leaves the stage it
        died in, `incomplete: true`."""
        self.summary["phase"] = name
        self.rec.write_summary()

    def _traceback(self) -> None:
        """traceback.txt, if the disk still takes it (a full disk must not raise here)."""
        try:
            (self.log_dir / "traceback.txt").write_text(traceback.format_exc())
        except OSError as exc:
            self.event(f"traceback.txt not written: {exc.strerror or repr(exc)}", "error")

    def _close_links(self) -> None:
        """The links closed after the clock's last tick; before takeoff the packets counted here
        (after it, the summary counted them)."""
        if self.link is None:
            return
        self.clock.settle()
        if not self.summary.get("took_off"):
            self.summary["packets_sent"] = int(self.link.packets_sent.sum())
            self.summary["packets_lost"] = int(self.link.state_missed.sum())
        self.link.close()

    def _close_log(self, code: int) -> None:
        """The end of every flight, `run()` and `fly_connected()`: the fleet's command errors and
        the exit code into summary.json, written a last time, and the log closed."""
        if self.fleet is not None:
            self.summary["command_errors"] = self.fleet.error_list()
        self.summary["exit_code"] = code
        self.summary["incomplete"] = False
        self.summary["phase"] = "over"
        if self.rec.log.failed:
            self.summary["log_error"] = self.rec.log.failed
        self.status.close()
        self.rec.write_summary()
        self.rec.close()

    def _disarm(self) -> None:
        """Before takeoff every armed drone; after it only those the mission confirmed down."""
        self.setup.disarm(self.mission.down if self.summary.get("took_off") else None)

    # ------------------------------------------------------------------ the flight proper
    def _fly(self) -> int:
        """Takeoff, the tick loop until the mission is done (station/loop.py), the verdict, the
        disarm."""
        self.loop = TickLoop(self.f, self.mission, self.link, self.fleet, self.clock, self.operator,
                             self.rec, self.status, self.policy, self._traceback)
        self.summary["took_off"] = True
        self.loop.fly()
        code = self._finish()
        self._disarm()
        return code

    # ------------------------------------------------------------------ the end of the flight
    def _finish(self) -> int:
        """The verdict on the final snapshot, into summary.json with the paper's metrics."""
        m = self.mission
        self.clock.settle()
        final = self.link.snapshot()
        completed, on_ground, code, reason = outcome.verdict(
            m, final.pos, self.n, outcome.collision_names(self.rec, self.f.labels))
        paper = outcome.paper_metrics(self.rec, self.f, self.policy)
        self.summary.update(outcome.summarize(self.f, self.rec, self.link, m, completed, on_ground,
                                              final.pos, reason, code, paper))
        if self.clock.lockstep:     # ticks whose packets cflib had not handled within its timeout
            self.summary["lockstep_late_handoffs"] = int(self.clock.late_handoffs)
        self.event(f"flight over: {reason}; {int(on_ground.sum())}/{self.n} on the ground")
        return code
