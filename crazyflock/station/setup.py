"""The flight's setup stages before takeoff, and the disarm after it.

radio budget (from the URIs and the rate alone: it speaks before the failure it predicts) ->
connect (parallel, cached TOCs) -> firmware params (write, read back) -> trajectory upload ->
log blocks -> preflight (firmware, base stations, estimators, ground checks) -> arm. Each stage
either passes or raises `Abort` naming the drones that failed: nothing has flown; a setup failure
with a Crazyradio over its budget says so.
The disarm at the end of a flight touches only drones confirmed on the ground.
"""

from __future__ import annotations

import time

import numpy as np

from crazyflock.station import preflight as pf
from crazyflock.station.fleet import Fleet
from crazyflock.station.link import SwarmLink, radio_budget
from crazyflock.station.mission import EXIT_INTERRUPTED, EXIT_SETUP
from crazyflock.station.params import apply_and_verify


class Abort(Exception):
    """Stop before takeoff (setup failed or interrupted): nothing is flying."""

    def __init__(self, msg: str, code: int):
        super().__init__(msg)
        self.code = code


class FlightSetup:
    """The stages from connect to arm, one method each; holds the link and fleet they open."""

    def __init__(self, flight, clock, rec, operator):
        self.f, self.spec, self.clock, self.rec = flight, flight.spec, clock, rec
        self.operator = operator
        self.n, self.labels, self.event = flight.n, flight.labels, rec.event
        self.link: SwarmLink | None = None
        self.fleet: Fleet | None = None
        self.armed = False
        self.over_budget: list[str] = []   # Crazyradios above the safe rate (radio_budget)

    def attach(self, link, fleet) -> None:
        """A swarm connected, set up and armed elsewhere (`FlightRunner.fly_connected`)."""
        self.link, self.fleet, self.armed = link, fleet, True

    def stopping(self) -> bool:
        return self.operator.stop_requested is not None

    def check_stop(self) -> None:
        if self.stopping():
            raise Abort(f"{self.operator.stop_requested} before takeoff: nothing flew", EXIT_INTERRUPTED)

    def fail(self, what: str, errors: dict, code=EXIT_SETUP) -> None:
        """Abort naming each drone in `errors` ({uri: exception}); nothing when it is empty."""
        self.check_stop()
        if errors:
            for uri, exc in errors.items():
                self.event(f"{self.labels[self.f.uris.index(uri)]} ({uri}): {what}: {_msg(exc)}",
                           "error")
            raise self.abort(f"{what} failed for {len(errors)} of {self.n} drones: nothing flew", code)

    def abort(self, msg: str, code=EXIT_SETUP) -> Abort:
        """A setup failure; with a Crazyradio over its radio budget, the likely cause named."""
        if self.over_budget:
            msg += (f" ({'; '.join(self.over_budget)}: over the radio budget, log data comes late "
                    "or not at all; see the warning before connect)")
        return Abort(msg, code)

    # ------------------------------------------------------------------ the stages
    def connect(self) -> None:
        t = time.monotonic()
        self.link = link = SwarmLink(self.f.uris, self.spec.control.rate_hz, self.event,
                                     stop=self.stopping, clock=self.clock, labels=self.labels)
        self.fail("connect", link.open())
        self.fleet = Fleet([link.scf[u].cf for u in self.f.uris], self.labels, self.event,
                           now=self.rec.t)
        self.event(f"connected {self.n} drones in {time.monotonic() - t:.2f} s")

    def params(self) -> None:
        f = self.f
        if f.params is None:
            return
        probs = {}

        def apply(scf, i):
            p = apply_and_verify(scf.cf, f.params_for(i))
            if p:
                probs[f.uris[i]] = RuntimeError("; ".join(p))
        errs = self.link.parallel(apply, timeout=20.0)
        errs.update(probs)
        self.fail(f"firmware parameters ({f.param_path})", errs)
        self.event(f"firmware parameters verified on every drone ({f.param_path})")

    def upload(self) -> None:
        """Takeoff / landing choreography into every drone's trajectory memory (none: nothing)."""
        if self.f.uploads:
            self.fail("trajectory upload", pf.upload_trajectories(self.link, self.fleet, self.f))
            n = sum(tr.pieces for _, tr in self.f.uploads)
            self.event(f"trajectories uploaded and defined on every drone ({n} pieces)")

    def start_logging(self) -> None:
        self.fail("log blocks", self.link.start_logging())

    def preflight(self) -> None:
        self.fail("preflight", self.link.parallel(pf.check_firmware))
        self.base_stations()
        self._estimators()
        self._ground_checks()

    def _estimators(self) -> None:
        """Estimators reset and converged, then state and status log data from every drone."""
        s, link = self.spec.safety, self.link
        self.event("preflight: resetting estimators and waiting for convergence")
        slow = pf.reset_estimators(link, self.clock, s.estimator_timeout_s, self.stopping)
        var = link.snapshot().var
        self.fail("preflight", {self.f.uris[i]: RuntimeError(
            f"estimator did not converge within {s.estimator_timeout_s:g} s (base stations "
            "visible? geometry calibrated?)" if np.isfinite(var[i]) else
            f"no position variance (status log block) arrived within {s.estimator_timeout_s:g} s "
            "after the estimator reset (lost on the link?)") for i in slow})
        if not pf.wait_states(link, self.clock, 3.0, self.stopping):
            self.check_stop()
            missing = [self.labels[i] for i in np.flatnonzero(~np.isfinite(link.snapshot().vbat))]
            raise self.abort(f"preflight: no state/status log data from {', '.join(missing)}")

    def _ground_checks(self) -> None:
        """A few fresh samples after the reset (and the link delay timed), then every drone
        on its start spot, level, charged, its link fast enough, and its supervisor ready (the
        preflight view gets the same snapshot)."""
        s, link = self.spec.safety, self.link
        pf.measure_delay(link, self.clock, self.stopping)
        self.check_stop()
        snap = link.snapshot()
        self.rec.viz_call("preflight", self.rec.t(), snap.pos.copy(), snap.vbat.copy(), frame=False)
        problems = pf.ground_problems(snap, self.f, s) + pf.supervisor_problems(link, self.labels)
        if problems:
            for p in problems:
                self.event(f"preflight: {p}", "error")
            raise self.abort(f"preflight failed ({len(problems)} problems): nothing flew")
        self.event(f"preflight passed: {self.n} drones, battery {np.nanmin(snap.vbat):.2f}-"
                   f"{np.nanmax(snap.vbat):.2f} V, position variance <= {np.nanmax(snap.var):.2g} m^2")

    def base_stations(self) -> None:
        """The first drone's Lighthouse base-station geometry into the preflight view (when a
        viewer is on): read once, never a reason to stop (the estimator check is)."""
        if self.rec.viz is None:
            return
        lab = self.labels[0]
        try:
            geos = pf.base_stations(self.link.scf[self.f.uris[0]].cf)
        except Exception as exc:  # noqa: BLE001 -- the view only
            self.event(f"preflight: {lab}'s base-station geometry not read: {exc}", "warning")
            geos = None
        if geos == []:
            self.event(f"preflight: {lab} holds no valid Lighthouse base-station geometry", "warning")
        self.rec.viz_call("base_stations", self.rec.t(), lab, geos, frame=False)

    def radio_budget(self) -> None:
        """Transactions per second per Crazyradio against `safety.radio_max_packets_per_s`, before
        anything connects (it needs only the URIs and the rate): a warning, never a refusal (a
        faster dongle or protocol may carry more: the limit is the flight file's)."""
        s, rate = self.spec.safety, self.spec.control.rate_hz
        budget = radio_budget(self.f.uris, rate)
        for r in budget:
            txt = (f"Crazyradio {r['radio']}: {r['drones']} drones on channel(s) "
                   f"{', '.join(map(str, r['channels']))}: about {r['packets_per_s']:.0f} packets/s "
                   f"(safe limit {s.radio_max_packets_per_s:g})")
            over = r["packets_per_s"] > s.radio_max_packets_per_s
            if over:
                self.over_budget.append(f"Crazyradio {r['radio']} {r['packets_per_s']:.0f} > "
                                        f"{s.radio_max_packets_per_s:g} packets/s")
            self.event(txt + (": ABOVE the safe rate, expect late or lost packets (setup may fail); split "
                              "the drones over more Crazyradios or lower the rate (a faster dongle: "
                              "raise safety.radio_max_packets_per_s)" if over else ""),
                       "warning" if over else "info")
            if len(r["channels"]) > 1:
                self.event(f"Crazyradio {r['radio']} serves several channels: each switch costs "
                           "time; put a radio's drones on one channel", "warning")
        self.rec.summary["radio_budget"] = budget

    def arm(self) -> None:
        self.armed = True
        self.event(f"arming {self.n} drones")
        late = pf.arm(self.link, self.fleet, self.clock, self.stopping)
        self.fail("arming", {self.f.uris[i]: RuntimeError(
            f"did not arm within {pf.ARM_TIMEOUT_S:g} s (supervisor: armed and can fly)") for i in late})
        self.event("armed: every supervisor says it can fly")

    # ------------------------------------------------------------------ the end
    def disarm(self, down: np.ndarray | None) -> None:
        """Disarm, confirmed on the supervisor bits, every drone that was sent an arming request
        and is confirmed on the ground: before takeoff (`down` None) all of them; after it only
        those the mission saw land with their motors off (`down`). A drone that may still fly is
        never disarmed (its link closes: its firmware's watchdog acts); it is named in
        summary.json."""
        if not (self.armed and self.fleet is not None):
            return
        self.armed = False
        idx = list(range(self.n))
        if down is not None:
            idx = [int(i) for i in np.flatnonzero(down)]
            air = [self.labels[i] for i in np.flatnonzero(~down)]
            self.rec.summary["not_disarmed"] = air
            if air:
                self.event(f"not disarmed (not confirmed on the ground): {', '.join(air)}", "error")
        if not idx:
            return
        try:
            late = pf.disarm(self.link, self.fleet, self.clock, idx)
        except Exception as exc:  # noqa: BLE001 -- the links may be gone; the drones are down
            self.event(f"disarm: {exc!r}", "error")
            return
        if late:
            self.event(f"disarm not confirmed by the supervisor of "
                       f"{', '.join(self.labels[i] for i in late)}", "warning")


def _msg(exc: BaseException) -> str:
    """One line for a per-drone error (cflib wraps thread errors; take the cause)."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
    return text
