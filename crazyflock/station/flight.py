"""The flight sequence, one tick loop, and the landing path every exit goes through.

connect (parallel, cached TOCs) -> firmware params (write, read back) -> log blocks -> preflight
-> radio budget -> arm -> high-level takeoff -> flocking loop at the control rate -> hover ->
notify-setpoint-stop + high-level land -> stop motors, disarm -> close links.

Each tick of the loop: snapshot the latest log-block states -> safety findings -> policy frame ->
one batched `PolicyRunner.step` -> integrate u into velocity (or position) setpoints -> clamp ->
stream -> CSV row per drone -> rerun (from a worker thread, so drawing never costs a deadline).

The runner never calls sys.exit: `run()` returns an exit code and always writes summary.json.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from crazyflock.station import safety as sf
from crazyflock.station.config import Flight
from crazyflock.station.flightlog import FlightLog
from crazyflock.station.link import SwarmLink, radio_budget
from crazyflock.station.params import apply_and_verify

EXIT_OK, EXIT_SAFETY, EXIT_SETUP, EXIT_INTERRUPTED, EXIT_EMERGENCY = 0, 1, 3, 130, 4
LANDED_Z = 0.08          # m above the start height: counts as on the ground
SETTLE_S = 1.0           # after a drone is lost, the others keep flocking (around it) this long
TAKEOFF_TOL_Z = 0.15     # m: every drone within this of the altitude before flocking starts


class Abort(Exception):
    """Stop before takeoff (setup failed or interrupted): nothing is flying."""

    def __init__(self, msg: str, code: int):
        super().__init__(msg)
        self.code = code


class FlightRunner:
    def __init__(self, flight: Flight, log_dir: Path, *, viz=None, dry_run: bool = False,
                 out=None, policy=None):
        self.f = flight
        self.spec = flight.spec
        self.log_dir = Path(log_dir)
        self.viz = viz
        self.dry_run = dry_run
        self.out = out or (lambda s: print(s, flush=True))
        self.policy = policy if policy is not None else flight.runner
        self.n = flight.n
        self.labels = flight.labels
        self.log = FlightLog(self.log_dir)
        self.t0 = time.monotonic()
        self._stop_requested: str | None = None
        self._emergency = False
        self._viz_q: queue.Queue | None = None
        self.events: list[dict] = []
        self.summary: dict = {}
        self.link: SwarmLink | None = None

    # ------------------------------------------------------------------ signals (main thread)
    def request_stop(self, reason: str) -> None:
        """First SIGINT/SIGTERM: controlled landing. Second: emergency stop."""
        if self._stop_requested is None:
            self._stop_requested = reason
        else:
            self._emergency = True

    # ------------------------------------------------------------------ events
    def event(self, text: str, level: str = "info") -> None:
        t = time.monotonic() - self.t0
        self.events.append({"t": round(t, 3), "level": level, "text": text})
        self.log.event(t, level, text)
        if self._viz_q is not None:
            self._viz_put(("event", t, text, level))
        elif self.viz is not None:
            self.viz.event(t, text, level)
        prefix = {"warning": "warning: ", "error": "ERROR: "}.get(level, "")
        self.out(f"[{t:7.2f}s] {prefix}{text}")

    # ------------------------------------------------------------------ the whole flight
    def run(self) -> int:
        code = EXIT_SETUP
        self.summary = {"flight": self.spec.name, "drones": self.n, "uris": self.f.uris,
                        "dry_run": self.dry_run, "completed": False, "landed": 0,
                        "took_off": False, "reason": None, "collisions": 0, "dmin": None,
                        "tick_p50_ms": None, "tick_p99_ms": None, "missed_deadlines": 0,
                        "packets_sent": 0, "packets_lost": 0, "metrics": {}}
        self._start_viz_worker()
        try:
            code = self._run()
        except Abort as exc:
            self.summary["reason"] = str(exc)
            self.event(str(exc), "error")
            code = exc.code
        except Exception as exc:  # noqa: BLE001 -- a bug must still close links and log
            self.summary["reason"] = f"internal error: {exc!r}"
            self.event(f"internal error: {exc!r} (see traceback.txt)", "error")
            (self.log_dir / "traceback.txt").write_text(traceback.format_exc())
            code = EXIT_SAFETY if self.summary.get("took_off") else EXIT_SETUP
        finally:
            if self.link is not None:
                if not self.summary.get("took_off"):
                    self.summary["packets_sent"] = int(self.link.packets_sent.sum())
                    self.summary["packets_lost"] = int(self.link.state_missed.sum())
                self.link.close()
            self.summary["exit_code"] = code
            self.summary["events"] = self.events
            self.summary["duration_s"] = round(time.monotonic() - self.t0, 3)
            self.log.write_summary(self.summary)
            self.log.close()
            self._stop_viz_worker()
        return code

    def _check_stop(self) -> None:
        if self._stop_requested:
            raise Abort(f"{self._stop_requested} before takeoff: nothing flew", EXIT_INTERRUPTED)

    def _fail(self, what: str, errors: dict, code=EXIT_SETUP) -> None:
        self._check_stop()
        if errors:
            for uri, exc in errors.items():
                self.event(f"{self.labels[self.f.uris.index(uri)]} ({uri}): {what}: {_msg(exc)}",
                           "error")
            raise Abort(f"{what} failed for {len(errors)} of {self.n} drones: nothing flew", code)

    def _run(self) -> int:
        f, s = self.f, self.spec.safety
        self.event(f"flight {self.spec.name}: {self.n} drones, "
                   f"{'dry run on the mock radio' if self.dry_run else 'REAL drones'}, "
                   f"log {self.log_dir}")
        if hasattr(self.policy, "describe"):
            self.event(f"policy {self.policy.describe()}")
        # 1. connect all in parallel (cached TOCs)
        t = time.monotonic()
        self.link = link = SwarmLink(f.uris, self.spec.control.rate_hz, self.event,
                                     stop=lambda: bool(self._stop_requested))
        self._fail("connect", link.open())
        self.event(f"connected {self.n} drones in {time.monotonic() - t:.2f} s")
        self._check_stop()
        # 2. firmware parameters: write, read back, compare
        if f.params is not None:
            probs = {}

            def apply(scf, i):
                p = apply_and_verify(scf.cf, f.params_for(i))
                if p:
                    probs[f.uris[i]] = RuntimeError("; ".join(p))
            errs = link.parallel(apply, timeout=20.0)
            errs.update(probs)
            self._fail(f"firmware parameters ({f.param_path})", errs)
            self.event(f"firmware parameters verified on every drone ({f.param_path})")
        self._check_stop()
        # 3. log blocks
        self._fail("log blocks", link.start_logging())
        self._preflight()
        self._check_stop()
        # 4. radio budget
        for r in radio_budget(f.uris, self.spec.control.rate_hz):
            txt = (f"Crazyradio {r['radio']}: {r['drones']} drones on channel(s) "
                   f"{', '.join(map(str, r['channels']))}: about {r['packets_per_s']:.0f} packets/s "
                   f"(safe limit {s.radio_max_packets_per_s:g})")
            over = r["packets_per_s"] > s.radio_max_packets_per_s
            self.event(txt + (": ABOVE the safe rate, expect lost packets; split the drones over "
                              "more Crazyradios or lower the rate" if over else ""),
                       "warning" if over else "info")
            if len(r["channels"]) > 1:
                self.event(f"Crazyradio {r['radio']} serves several channels: each switch costs "
                           "time; put a radio's drones on one channel", "warning")
        self.summary["radio_budget"] = radio_budget(f.uris, self.spec.control.rate_hz)
        # 5. arm
        self._arm()
        self._check_stop()
        # 6. fly
        return self._fly()

    # ------------------------------------------------------------------ preflight
    def _preflight(self) -> None:
        """Per drone: protocol, Lighthouse deck, estimator converged, battery, base stations,
        position (arena, obstacles, start, each other), supervisor can arm."""
        s = self.spec.safety
        from cflib.utils.reset_estimator import reset_estimator

        def one(scf, i):
            cf = scf.cf
            label = self.labels[i]
            proto = cf.platform.get_protocol_version()
            if proto < 7:
                raise RuntimeError(f"firmware too old: CRTP protocol {proto}, need >= 7 "
                                   "(supervisor state); update the Crazyflie firmware")
            el = cf.param.toc.get_element_by_complete_name("deck.bcLighthouse4")
            if el is None or str(cf.param.get_value("deck.bcLighthouse4")) not in ("1",):
                raise RuntimeError("no Lighthouse deck detected (deck.bcLighthouse4 != 1)")
            done = threading.Event()
            err: list[BaseException] = []

            def reset():
                try:
                    reset_estimator(scf)
                except BaseException as exc:  # noqa: BLE001
                    err.append(exc)
                done.set()
            threading.Thread(target=reset, daemon=True, name=f"reset-{label}").start()
            if not done.wait(s.estimator_timeout_s):
                raise RuntimeError(f"estimator did not converge within {s.estimator_timeout_s:g} s "
                                   "(base stations visible? geometry calibrated?)")
            if err:
                raise err[0]
        self.event("preflight: resetting estimators and waiting for convergence")
        real_stdout = sys.stdout
        sys.stdout = _DropLines(real_stdout, "Waiting for estimator")  # cflib prints progress
        try:
            errs = self.link.parallel(one, timeout=s.estimator_timeout_s + 5.0)
        finally:
            sys.stdout = real_stdout
        self._fail("preflight", errs)
        if not self.link.wait_states(3.0):
            missing = [self.labels[i] for i in np.flatnonzero(~np.isfinite(self.link.snapshot().vbat))]
            raise Abort(f"preflight: no state/status log data from {', '.join(missing)}", EXIT_SETUP)
        time.sleep(0.3)   # a few fresh samples after the reset
        snap = self.link.snapshot()
        problems = []
        lo, hi = np.array(self.spec.arena.min), np.array(self.spec.arena.max)
        batt_min = s.min_battery_v + 0.3
        for i, lab in enumerate(self.labels):
            p = snap.pos[i]
            if snap.vbat[i] < batt_min:
                problems.append(f"{lab}: battery {snap.vbat[i]:.2f} V on the ground, need >= "
                                f"{batt_min:.2f} V (safety.min_battery_v + 0.3)")
            if snap.bs_active[i] >= 0 and snap.bs_active[i] < s.min_base_stations:
                problems.append(f"{lab}: sees {snap.bs_active[i]} Lighthouse base stations, need "
                                f">= {s.min_base_stations}")
            if snap.var[i] > s.max_position_variance:
                problems.append(f"{lab}: position variance {snap.var[i]:.3g} m^2 above "
                                f"{s.max_position_variance:g}")
            if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]):
                problems.append(f"{lab}: at ({p[0]:.2f}, {p[1]:.2f}), outside the arena")
            for k, o in enumerate(self.f.obstacles):
                if math.dist(p[:2], o[:2]) < o[2] + s.min_separation_m / 2:
                    problems.append(f"{lab}: at ({p[0]:.2f}, {p[1]:.2f}), too close to obstacles[{k}]")
            dstart = math.dist(p[:2], self.f.starts[i])
            if dstart > s.start_tolerance_m:
                problems.append(f"{lab}: at ({p[0]:.2f}, {p[1]:.2f}), {dstart:.2f} m from its start "
                                f"({self.f.starts[i][0]:g}, {self.f.starts[i][1]:g}); wrong drone "
                                f"or wrong place? (safety.start_tolerance_m {s.start_tolerance_m:g})")
        d = sf.pair_distances(snap.pos)
        for i in range(self.n):
            for j in range(i):
                if d[i, j] < s.min_separation_m:
                    problems.append(f"{self.labels[i]}-{self.labels[j]}: {d[i, j]:.3f} m apart, "
                                    f"below safety.min_separation_m {s.min_separation_m:g}")
        for i, lab in enumerate(self.labels):
            bits = self.link.supervisor_bits(i)
            if bits < 0:
                problems.append(f"{lab}: no supervisor state (neither the supervisor port nor "
                                "supervisor.info answered)")
                continue
            states = self.link.scf[self.f.uris[i]].cf.supervisor.decode_bitfield(bits)
            bad = [st for st in ("Is locked", "Is tumbled", "Is crashed", "Is armed") if st in states]
            if bad or "Can be armed" not in states:
                problems.append(f"{lab}: supervisor says it cannot be armed (state: "
                                f"{', '.join(states) or 'none'}); restart the drone")
        if problems:
            for p in problems:
                self.event(f"preflight: {p}", "error")
            raise Abort(f"preflight failed ({len(problems)} problems): nothing flew", EXIT_SETUP)
        self.event(f"preflight passed: {self.n} drones, battery {np.nanmin(snap.vbat):.2f}-"
                   f"{np.nanmax(snap.vbat):.2f} V, position variance <= {np.nanmax(snap.var):.2g} m^2")

    def _arm(self) -> None:
        from cflib.crazyflie.supervisor import BIT_CAN_FLY, BIT_IS_ARMED

        def arm(scf, i):
            scf.cf.supervisor.send_arming_request(True)
            end = time.monotonic() + 3.0
            while True:
                time.sleep(0.15)
                bits = self.link.supervisor_bits(i, tries=1)
                if bits > 0 and bits >> BIT_IS_ARMED & 1 and bits >> BIT_CAN_FLY & 1:
                    return
                if time.monotonic() > end:
                    raise RuntimeError("did not arm within 3 s (supervisor: armed and can fly)")
                scf.cf.supervisor.send_arming_request(True)
        errs = self.link.parallel(arm, timeout=6.0)
        if errs:
            self.link.parallel(lambda scf, i: scf.cf.supervisor.send_arming_request(False))
        self._fail("arming", errs)
        self.event("armed: every supervisor says it can fly")

    # ------------------------------------------------------------------ the tick loop
    def _fly(self) -> int:
        f, spec, s = self.f, self.spec, self.spec.safety
        ctl = spec.control
        n, dt, fm = self.n, f.dt, f.frame
        link = self.link
        cfs = [link.scf[u].cf for u in f.uris]
        alt = spec.altitude_m
        lo, hi = np.array(spec.arena.min), np.array(spec.arena.max)
        yaw = np.array([d.yaw_deg for d in spec.drones])

        from crazyflock.control.expert import expert_action
        from crazyflock.metrics import FlockMetrics

        metrics = FlockMetrics(batch_shape=(), min_dist=s.collision_distance_m / fm.scale)
        active = np.ones(n, dtype=bool)            # still part of the flight
        landed = np.zeros(n, dtype=bool)
        stopped = np.zeros(n, dtype=bool)          # motors stopped (after landing)
        blind_stop_at = np.full(n, np.inf)         # dropped drones: stop motors by time
        blind: list[int] = []
        stopped_in_air: list[int] = []
        lost_obst = np.zeros((0, 3))               # world [x, y, r] of dropped drones
        low_batt_since = np.full(n, np.inf)
        v_cmd = np.zeros((n, 2))
        p_cmd = np.zeros((n, 2))
        u = np.zeros((n, 2))
        tick_ms: list[float] = []
        missed = 0
        dmin = np.inf
        collided_pairs: set[tuple[int, int]] = set()
        obstacle_hits: set[tuple[int, int]] = set()
        min_clear = np.inf
        reason = None
        code = EXIT_OK
        viz_every = max(1, int(round(ctl.rate_hz / ctl.viz_hz)))
        z0 = None
        hover_leader = None

        phase = "takeoff"
        for cf in cfs:
            cf.high_level_commander.takeoff(alt, spec.takeoff_s)
        self.summary["took_off"] = True
        self.event(f"takeoff to {alt:g} m in {spec.takeoff_s:g} s")
        t_phase = time.monotonic()
        t_flock = None
        t_land = None
        settle_until = None
        k = 0
        next_t = time.monotonic()
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)   # cflib's threads and the viz worker yield the GIL fast

        def begin_landing(why: str, level="warning"):
            nonlocal phase, t_land, reason
            if phase == "land":
                return
            reason = reason or why
            phase = "land"
            t_land = time.monotonic()
            for i, cf in enumerate(cfs):
                if not stopped[i]:
                    cf.commander.send_notify_setpoint_stop()
                    cf.high_level_commander.land(float(z0[i]) if z0 is not None else 0.0,
                                                 spec.land_s)
            self.event(f"landing all drones: {why}", level)

        try:
            while True:
                # ---- wait for this tick's deadline
                now = time.monotonic()
                if now < next_t:
                    time.sleep(next_t - now)
                t_start = time.monotonic()
                if t_start - next_t > dt:          # woke a whole period late: resync
                    missed += int((t_start - next_t) / dt)
                    next_t = t_start
                t = t_start - self.t0
                snap = link.snapshot()
                if z0 is None:
                    z0 = np.where(np.isfinite(snap.pos[:, 2]), snap.pos[:, 2], 0.0)
                sp_pos = np.full((n, 3), np.nan)
                sp_vel = np.full((n, 3), np.nan)
                leader_w = None

                # ---- operator
                if self._emergency:
                    for _ in range(3):
                        for cf in cfs:
                            cf.supervisor.send_emergency_stop()
                    self.event("EMERGENCY STOP sent to all drones (second interrupt)", "error")
                    reason = reason or "emergency stop"
                    code = EXIT_EMERGENCY
                    break
                if self._stop_requested and phase != "land":
                    begin_landing(f"{self._stop_requested} received")
                    code = EXIT_INTERRUPTED

                # ---- safety, every tick
                airborne = phase in ("takeoff", "flock", "hover", "settle")
                for fd in sf.check_tick(snap, active & ~stopped, self.labels, lo, hi, s,
                                        low_batt_since, time.monotonic(), airborne):
                    if fd.action == sf.DROP:
                        for i in fd.drones:
                            if not active[i]:
                                continue
                            active[i] = False
                            last = snap.pos[i] if np.isfinite(snap.pos[i]).all() else None
                            if last is not None:
                                lost_obst = np.vstack([lost_obst, [last[0], last[1],
                                                                   s.min_separation_m]])
                            # land it if it still listens; its own estimate cannot be trusted to
                            # say when it is down, so its motors stop by time, land_s + 1 s later
                            if landed[i] or stopped[i]:
                                pass
                            elif fd.position_lost and s.on_position_lost == "stop":
                                for _ in range(3):
                                    cfs[i].supervisor.send_emergency_stop()
                                stopped[i] = True
                                stopped_in_air.append(int(i))
                                self.event(f"{self.labels[i]}: position lost: motors stopped "
                                           "(safety.on_position_lost: stop)", "error")
                            else:
                                cfs[i].commander.send_notify_setpoint_stop()
                                cfs[i].high_level_commander.land(float(z0[i]), spec.land_s)
                                blind_stop_at[i] = time.monotonic() + spec.land_s + 1.0
                        reason = reason or fd.reason
                        self.event(f"{fd.reason}: dropped from the flock" + (
                            ", its last position is an obstacle; the others settle, then land"
                            if phase in ("flock", "hover") else ""), "error")
                        if phase in ("flock", "hover"):
                            phase, settle_until = "settle", time.monotonic() + SETTLE_S
                            hover_leader = None
                        elif phase == "takeoff":
                            begin_landing(fd.reason, "error")
                        code = code or EXIT_SAFETY
                    elif phase != "land":
                        begin_landing(fd.reason, "error")
                        code = code or EXIT_SAFETY

                # ---- phase logic
                now = time.monotonic()
                ok = active & np.isfinite(snap.pos).all(1)
                if phase == "takeoff" and now - t_phase >= spec.takeoff_s + 0.3:
                    dz = np.abs(snap.pos[ok, 2] - alt)
                    if (dz < TAKEOFF_TOL_Z).all():
                        phase, t_flock = "flock", now
                        self.policy.reset()
                        v_cmd[:] = 0.0
                        p_cmd[:] = snap.pos[:, :2]
                        self.event(f"at {alt:g} m: flocking behind the leader for "
                                   f"{f.leader.duration():.1f} s")
                    elif now - t_phase > spec.takeoff_s + 3.0:
                        bad = [self.labels[i] for i in np.flatnonzero(ok) if
                               abs(snap.pos[i, 2] - alt) >= TAKEOFF_TOL_Z]
                        begin_landing(f"takeoff did not reach {alt:g} m: {', '.join(bad)}", "error")
                        code = code or EXIT_SAFETY
                if phase in ("flock", "hover", "settle"):
                    tl = now - t_flock
                    if phase == "flock":
                        p_r, v_r = f.leader.state(tl)
                        if tl >= f.leader.duration():
                            phase, t_phase = "hover", now
                            self.event(f"leader trajectory done: hovering {spec.hover_s:g} s")
                    else:
                        if hover_leader is None:   # the leader stops where it is
                            hover_leader = f.leader.state(tl)[0]
                        p_r, v_r = hover_leader, np.zeros(2)
                    leader_w = p_r
                    pp = fm.pos_to_policy(snap.pos[:, :2])
                    vp = fm.vec_to_policy(snap.vel[:, :2])
                    pp = np.where(np.isfinite(pp), pp, 0.0)
                    vp = np.where(np.isfinite(vp), vp, 0.0)
                    obst_w = np.vstack([f.obstacles, lost_obst]) if len(lost_obst) else f.obstacles
                    obst_p = fm.obstacles_to_policy(obst_w)
                    prp, vrp = fm.pos_to_policy(p_r), fm.vec_to_policy(v_r)
                    u = self.policy.step(pp, vp, prp, vrp, obst_p, active=active)
                    if not np.isfinite(u[active]).all():
                        bad = [self.labels[i] for i in np.flatnonzero(active & ~np.isfinite(u).all(1))]
                        u = np.zeros((n, 2))
                        begin_landing(f"non-finite policy output for {', '.join(bad)}", "error")
                        code = code or EXIT_SAFETY
                    else:
                        if phase == "flock":
                            ue = expert_action(pp[active], vp[active], prp, vrp, obst_p, rc=spec.comm.range)
                            metrics.update(pp[active], vp[active], prp, vrp, u=u[active], u_expert=ue,
                                           obstacles=fm.obstacles_to_policy(f.obstacles))
                        a_w = sf.clamp_norm(fm.vec_to_world(u), s.max_accel_mps2)
                        v_cmd = v_cmd + a_w * dt
                        vmeas = np.where(np.isfinite(snap.vel[:, :2]), snap.vel[:, :2], 0.0)
                        v_cmd = vmeas + sf.clamp_norm(v_cmd - vmeas, 0.5)   # no wind-up vs reality
                        v_cmd = sf.clamp_norm(v_cmd, s.max_speed_mps)
                        v_cmd[~active] = 0.0
                        vz = np.clip(ctl.altitude_gain * (alt - snap.pos[:, 2]), -0.3, 0.3)
                        vz = np.where(np.isfinite(vz), vz, 0.0)
                        if ctl.setpoint == "velocity":
                            # feed the acceleration forward through the on-board velocity loop's lag
                            v_send = sf.clamp_norm(v_cmd + ctl.velocity_lead_s * a_w, s.max_speed_mps)
                            v_send[~active] = 0.0
                            sp_vel[:, :2], sp_vel[:, 2] = v_send, vz
                            for i in np.flatnonzero(active):
                                cfs[i].commander.send_velocity_world_setpoint(
                                    float(v_send[i, 0]), float(v_send[i, 1]), float(vz[i]), 0.0)
                        else:
                            p_cmd = p_cmd + v_cmd * dt
                            lead = p_cmd - np.where(np.isfinite(snap.pos[:, :2]), snap.pos[:, :2], p_cmd)
                            p_cmd = p_cmd - lead + sf.clamp_norm(lead, ctl.max_position_lead_m)
                            p_cmd = np.clip(p_cmd, lo[:2] + 0.05, hi[:2] - 0.05)
                            sp_pos[:, :2], sp_pos[:, 2] = p_cmd, alt
                            sp_vel[:, :2] = v_cmd
                            for i in np.flatnonzero(active):
                                cfs[i].commander.send_position_setpoint(
                                    float(p_cmd[i, 0]), float(p_cmd[i, 1]), alt, float(yaw[i]))
                    if phase == "hover" and now - t_phase >= spec.hover_s:
                        begin_landing("flight complete", "info")
                    if phase == "settle" and now >= settle_until:
                        lost = ', '.join(self.labels[i] for i in np.flatnonzero(~active))
                        begin_landing(f"lost drone(s): {lost}", "error")
                if phase == "land":
                    on_ground = np.isfinite(snap.pos[:, 2]) & (snap.pos[:, 2] - z0 < LANDED_Z)
                    newly = on_ground & ~landed & (now - t_land >= 0.2)
                    for i in np.flatnonzero(newly):
                        self.event(f"{self.labels[i]} landed")
                    landed |= newly
                    for i in np.flatnonzero(landed & ~stopped & (now - t_land >= spec.land_s)):
                        cfs[i].high_level_commander.stop()      # motors off once down
                        stopped[i] = True
                    if (stopped | snap.lost).all():
                        break
                    if now - t_land > s.landing_timeout_s:
                        late = np.flatnonzero(~stopped & ~snap.lost)
                        for i in late:
                            cfs[i].supervisor.send_emergency_stop()
                            stopped[i] = True
                        self.event("landing timeout: motors stopped on "
                                   f"{', '.join(self.labels[i] for i in late)}", "error")
                        code = code or EXIT_SAFETY
                        break

                for i in np.flatnonzero((blind_stop_at <= time.monotonic()) & ~stopped):
                    cfs[i].high_level_commander.stop()
                    stopped[i] = True
                    blind.append(int(i))
                    self.event(f"{self.labels[i]}: motors stopped {spec.land_s + 1.0:g} s after its "
                               "land command (its position is not trusted)", "warning")

                # ---- bookkeeping
                if airborne:
                    pok = np.isfinite(snap.pos).all(1) & active
                    if pok.sum() >= 2:
                        dd = sf.pair_distances(snap.pos[pok])
                        dmin = min(dmin, float(dd.min()))
                        idx = np.flatnonzero(pok)
                        for a, b in zip(*np.nonzero(np.triu(dd < s.collision_distance_m, 1))):
                            collided_pairs.add((int(idx[a]), int(idx[b])))
                    if len(f.obstacles):
                        do = (np.linalg.norm(snap.pos[:, None, :2] - f.obstacles[None, :, :2], axis=-1)
                              - f.obstacles[None, :, 2])
                        do = np.where(pok[:, None], do, np.inf)
                        min_clear = min(min_clear, float(do.min()))
                        for i, o in zip(*np.nonzero(do < 0)):
                            obstacle_hits.add((int(i), int(o)))
                heard = self.policy.last_heard.sum(1) if phase in ("flock", "hover", "settle") \
                    else np.zeros(n, dtype=int)
                self.log.tick(t, k, phase, self.labels, f.uris, active, snap, sp_pos, sp_vel, u,
                              heard, link)
                if (self.viz is not None) and k % viz_every == 0:
                    links_m = self.policy.last_heard.copy() if phase in ("flock", "hover", "settle") \
                        else None
                    self._viz_put(("tick", t, k, snap.pos.copy(), snap.vel.copy(),
                                   None if leader_w is None else (leader_w[0], leader_w[1], alt),
                                   links_m, sp_vel.copy(), snap.lq.copy(), snap.vbat.copy(),
                                   active.copy(), lost_obst.copy()))
                t_end = time.monotonic()
                tick_ms.append((t_end - t_start) * 1000.0)
                next_t += dt
                if t_end > next_t:
                    missed += 1
                k += 1
        except Exception as exc:  # noqa: BLE001 -- land on any bug in the tick
            (self.log_dir / "traceback.txt").write_text(traceback.format_exc())
            self.event(f"exception in the flight loop: {exc!r}: landing", "error")
            reason = reason or f"exception: {exc!r}"
            code = EXIT_SAFETY
            self._emergency_land(cfs, z0, spec, stopped)
        finally:
            sys.setswitchinterval(old_switch)
            for cf in cfs:
                try:
                    cf.supervisor.send_arming_request(False)
                except Exception:  # noqa: BLE001
                    pass

        final = link.snapshot()
        zf = final.pos[:, 2]
        on_ground = np.isfinite(zf) & (zf - (z0 if z0 is not None else 0.0) < LANDED_Z)
        completed = (code == EXIT_OK and reason == "flight complete" and bool(on_ground.all())
                     and t_flock is not None)
        if reason == "flight complete" and not completed and code == EXIT_OK:
            code = EXIT_SAFETY
        self.summary.update(self._summarize(
            completed=completed, landed=int(on_ground.sum()), reason=reason, code=code,
            collided_pairs=collided_pairs, obstacle_hits=obstacle_hits, dmin=dmin,
            min_clear=min_clear, tick_ms=tick_ms, missed=missed, metrics=metrics, active=active,
            blind=blind, stopped_in_air=stopped_in_air))
        self.event(f"flight over: {reason}; {int(on_ground.sum())}/{n} on the ground")
        return code

    def _emergency_land(self, cfs, z0, spec, stopped):
        """After an exception: still a controlled landing, kept alive for land_s."""
        try:
            for i, cf in enumerate(cfs):
                if not stopped[i]:
                    cf.commander.send_notify_setpoint_stop()
                    cf.high_level_commander.land(float(z0[i]) if z0 is not None else 0.0, spec.land_s)
            end = time.monotonic() + min(spec.land_s + 1.0, spec.safety.landing_timeout_s)
            while time.monotonic() < end and not self._emergency:
                time.sleep(0.05)
            for cf in cfs:
                cf.high_level_commander.stop()
        except Exception:  # noqa: BLE001
            for cf in cfs:
                try:
                    cf.supervisor.send_emergency_stop()
                except Exception:  # noqa: BLE001
                    pass

    def _summarize(self, *, completed, landed, reason, code, collided_pairs, obstacle_hits, dmin,
                   min_clear, tick_ms, missed, metrics, active, blind, stopped_in_air) -> dict:
        link = self.link
        tm = np.array(tick_ms) if tick_ms else np.array([np.nan])
        paper = {}
        try:
            vals = metrics.episode_values()
            paper = {k: (bool(v) if k == "completed" else float(v)) for k, v in vals.items()}
            paper = {"completion": paper.pop("completed"), **paper}
            paper["frame"] = "policy (collision distance and dmin scaled by 1/frame.scale)"
        except Exception as exc:  # noqa: BLE001
            paper = {"error": repr(exc)}
        s = self.spec.safety
        return {
            "completed": bool(completed),
            "landed": landed,
            "reason": reason,
            "collisions": len(collided_pairs) + len(obstacle_hits),
            "collision_pairs": [[self.labels[a], self.labels[b]] for a, b in sorted(collided_pairs)],
            "obstacle_hits": [[self.labels[a], int(o)] for a, o in sorted(obstacle_hits)],
            "dmin": dmin if math.isfinite(dmin) else None,
            "min_obstacle_clearance": min_clear if math.isfinite(min_clear) else None,
            "min_separation_limit": s.min_separation_m,
            "tick_p50_ms": float(np.nanpercentile(tm, 50)),
            "tick_p99_ms": float(np.nanpercentile(tm, 99)),
            "tick_max_ms": float(np.nanmax(tm)),
            "ticks": len(tick_ms),
            "control_rate_hz": self.spec.control.rate_hz,
            "missed_deadlines": int(missed),
            "packets_sent": int(link.packets_sent.sum()),
            "packets_received": int(link.packets_received.sum()),
            "packets_lost": int(link.state_missed.sum()),
            "packets_lost_note": "state log packets missing (gaps in the firmware's log timestamps)",
            "dropped_drones": [self.labels[i] for i in np.flatnonzero(~active)],
            "stopped_by_time": [self.labels[i] for i in blind],
            "motors_stopped_in_air": [self.labels[i] for i in stopped_in_air],
            "exit_code": code,
            "metrics": paper,
        }

    # ------------------------------------------------------------------ rerun worker
    def _start_viz_worker(self):
        if self.viz is None:
            return
        self.viz.static_scene(self.spec.arena.min, self.spec.arena.max, self.f.obstacles,
                              self.spec.altitude_m + 0.2)
        self._viz_q = queue.Queue(maxsize=8)
        self._viz_thread = threading.Thread(target=self._viz_loop, daemon=True, name="viz")
        self._viz_thread.start()

    def _viz_put(self, item):
        try:
            self._viz_q.put_nowait(item)
        except queue.Full:
            if item[0] == "event":   # events are never dropped
                self._viz_q.put(item)

    def _viz_loop(self):
        while True:
            item = self._viz_q.get()
            if item is None:
                return
            try:
                if item[0] == "event":
                    self.viz.event(*item[1:])
                else:
                    (_, t, k, pos, vel, leader, links, sp_vel, lq, vbat, active, lost) = item
                    self.viz.tick(t, k, pos, vel, leader=leader, links=links, sp_vel=sp_vel, lq=lq,
                                  vbat=vbat, active=active, lost_obstacles=lost)
            except Exception as exc:  # noqa: BLE001 -- drawing never stops a flight
                self.log.event(time.monotonic() - self.t0, "warning", f"rerun: {exc!r}")

    def _stop_viz_worker(self):
        if self._viz_q is None:
            return
        self._viz_q.put(None)
        self._viz_thread.join(timeout=10)
        self._viz_q = None
        self.viz.close()


class _DropLines:
    """A stdout wrapper that drops cflib's reset_estimator progress prints."""

    def __init__(self, inner, marker: str):
        self.inner, self.marker, self._dropped = inner, marker, False

    def write(self, text: str) -> int:
        drop = self.marker in text or (self._dropped and text in ("\n", "\r"))
        self._dropped = self.marker in text
        return len(text) if drop else self.inner.write(text)

    def flush(self) -> None:
        self.inner.flush()


def _msg(exc: BaseException) -> str:
    """One line for a per-drone error (cflib wraps thread errors; take the cause)."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
    return text
