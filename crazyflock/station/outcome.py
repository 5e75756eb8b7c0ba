"""What a flight's summary.json says: its fields at the start, the verdict at the end (which
drones are confirmed on the ground, completed or not and why), the figures of the recorder, the
link and the mission, and the paper's metrics computed from ticks.csv after the flight."""

from __future__ import annotations

import math

import numpy as np

from crazyflock.station.mission import EXIT_OK, EXIT_SAFETY, FLOCK, LANDED_Z


def initial_summary(flight, dry_run: bool, lockstep: bool) -> dict:
    """summary.json's fields before anything connects (`incomplete: true` until the end)."""
    return {
        "flight": flight.spec.name, "drones": flight.n, "uris": flight.uris, "dry_run": dry_run,
        "clock": "lockstep" if lockstep else "real", "completed": False, "landed": 0,
        "took_off": False, "reason": None, "collisions": 0, "dmin": None, "dmin_landing": None,
        "tick_p50_ms": None, "tick_p99_ms": None, "missed_deadlines": 0, "packets_sent": 0, "packets_lost": 0,
        "metrics": {}, "command_errors": [], "incomplete": True, "phase": "setup",
        "exit_code": None}


def verdict(mission, final_pos, n: int, collisions: tuple[str, ...] = ()):
    """(completed, on_ground mask, exit code, reason) from the final snapshot's positions: a drone
    is on the ground when the mission confirmed it down (landed, motors off, not fallen) and its
    estimate is near the floor. A landing sent is not a landing done: a flight whose every phase
    ran but whose drones are not all confirmed down is not 'flight complete'; nor is one in which
    drones came closer than the collision distance (`collisions`: the recorder's pairs and post
    hits, named), whatever became of them: the report's collision row fails, so does the flight."""
    m = mission
    zf = final_pos[:, 2]
    on_ground = (np.isfinite(zf) & (zf - (m.z0 if m.z0 is not None else 0.0) < LANDED_Z)
                 & m.down)
    code, reason = m.code, m.reason
    completed = (code == EXIT_OK and reason == "flight complete" and bool(on_ground.all())
                 and m.t_flock is not None and not collisions)
    if reason == "flight complete" and not completed and code in (EXIT_OK, EXIT_SAFETY):
        code = EXIT_SAFETY      # say which part failed (a safety event in the planned landing set
        #                         exit 1 already; an operator's stop keeps its code and the reason)
        if not on_ground.all():
            reason = f"flight flown, but {int((~on_ground).sum())}/{n} drones not confirmed on the ground"
        elif m.t_flock is None:
            reason = "flight flown, but no flocking phase"
        else:
            reason = (f"flight flown, but {len(collisions)} collision(s) (closer than the collision "
                      f"distance): {', '.join(collisions)}")
    return completed, on_ground, code, reason


def collision_names(rec, labels) -> tuple[str, ...]:
    """The recorder's collisions as the verdict names them: drone pairs 'cf02-cf03', post hits
    'cf04-post 0'."""
    pairs = [f"{labels[a]}-{labels[b]}" for a, b in sorted(rec.collided_pairs)]
    return tuple(pairs + [f"{labels[a]}-post {o}" for a, o in sorted(rec.obstacle_hits)])


def summarize(flight, rec, link, mission, completed, landed_mask, final_pos, reason, code,
              paper: dict) -> dict:
    """summary.json's closing fields: collisions, timing, packets, what became of each drone."""
    lab, s, m = flight.labels, flight.spec.safety, mission
    tm = np.array(rec.tick_ms) if rec.tick_ms else np.array([np.nan])
    return {
        "completed": bool(completed),
        "landed": int(landed_mask.sum()),
        "reason": reason,
        "collisions": len(rec.collided_pairs) + len(rec.obstacle_hits),
        "collision_pairs": [[lab[a], lab[b]] for a, b in sorted(rec.collided_pairs)],
        "obstacle_hits": [[lab[a], int(o)] for a, o in sorted(rec.obstacle_hits)],
        "dmin": rec.dmin if math.isfinite(rec.dmin) else None,
        **_landing_proximity(lab, rec),
        "min_obstacle_clearance": rec.min_clear if math.isfinite(rec.min_clear) else None,
        "min_separation_limit": s.min_separation_m,
        "collision_distance": s.collision_distance_m,
        "tick_p50_ms": float(np.nanpercentile(tm, 50)),
        "tick_p99_ms": float(np.nanpercentile(tm, 99)),
        "tick_max_ms": float(np.nanmax(tm)),
        "ticks": len(rec.tick_ms),
        "control_rate_hz": flight.spec.control.rate_hz,
        "missed_deadlines": int(rec.missed),
        "ticks_skipped": int(rec.skipped),
        "viz_frames_dropped": int(rec.viz_dropped),
        "packets_sent": int(link.packets_sent.sum()),
        "packets_received": int(link.packets_received.sum()),
        "packets_lost": int(link.state_missed.sum()),
        "packets_lost_note": "state log packets missing (gaps in the firmware's log timestamps)",
        "link_delay_ms": link.rtt.one_way_ms() if hasattr(link, "rtt") else None,   # RTT / 2
        "link_delay_recent_ms": link.rtt.recent_ms() if hasattr(link, "rtt") else None,   # last 2
        **_drone_fates(lab, m, landed_mask, final_pos),
        "exit_code": code,
        "metrics": paper,
    }


def _landing_proximity(lab, rec) -> dict:
    """The landing's closest pair (motors running; `dmin` is the airborne phases') and which of
    the collision pairs touched during it."""
    d, pair = rec.dmin_land, rec.dmin_land_pair
    return {"dmin_landing": d if math.isfinite(d) else None,
            "dmin_landing_pair": [lab[pair[0]], lab[pair[1]]] if math.isfinite(d) else None,
            "landing_collision_pairs": [[lab[a], lab[b]] for a, b in sorted(rec.landing_contacts)]}


def _drone_fates(lab, m, landed_mask, final_pos) -> dict:
    """The drones that did not simply land: dropped, stopped, fallen, unconfirmed."""
    return {
        "dropped_drones": [lab[i] for i in np.flatnonzero(~m.active)],
        "stopped_by_time": [lab[i] for i in m.blind],
        "motors_stopped_in_air": [lab[i] for i in m.stopped_in_air],
        "motors_stopped_in_air_at": {lab[i]: p for i, p in m.stopped_in_air_at.items()},
        "fallen": {lab[i]: p for i, p in sorted(m.fell.items())},
        "not_landed": {lab[i]: [float(x) for x in final_pos[i]] for i in
                       np.flatnonzero(~landed_mask)},
        "landing_unconfirmed": [lab[i] for i in np.flatnonzero(m.ho_land.given_up)],
        "motors_off_unconfirmed": [lab[i] for i in np.flatnonzero(m.ho_off.given_up)],
        "handover_resends": {"land": m.ho_land.resent, "motors_off": m.ho_off.resent},
    }


def paper_metrics(rec, flight, policy) -> dict:
    """C, MAE, V, tau, Dmin of the flock phase, computed once after the flight from the rows
    of ticks.csv by the code of `crazyflock analyze` (crazyflock.flight_metrics), so the
    expert never runs in the tick loop and summary.json agrees with analyze on the same log.
    {} when no flock tick was logged."""
    from crazyflock.control.expert import trained_gains
    from crazyflock.flight_metrics import metrics_over, read_ticks

    rec.log.maybe_flush(force=True)
    if rec.log.failed:
        return {"error": f"ticks.csv incomplete: {rec.log.failed}"}
    meta = getattr(policy, "metadata", None)
    try:
        log = read_ticks(rec.log.dir / "ticks.csv", flight)
        flock = np.flatnonzero(log.phase == FLOCK)
        if not len(flock):
            return {}
        paper = metrics_over(log, flock, trained_gains(meta))   # the model's own expert
    except Exception as exc:  # noqa: BLE001 -- a metrics bug must not lose the summary
        return {"error": repr(exc)}
    return {**paper, **_metrics_provenance(meta or {})}


def _metrics_provenance(meta: dict) -> dict:
    """Where the paper's metrics came from: which expert's gains, which log, which frame."""
    src = meta.get("source")
    told = meta.get("expert") or (src.get("expert") if isinstance(src, dict) else None)
    return {"phase": FLOCK,
            "expert_gains_source": ("model" if told else
                                    "class default (the model records no expert gains)"),
            "source": "ticks.csv after the flight (the code of `crazyflock analyze`)",
            "frame": "policy (collision distance and dmin scaled by 1/frame.scale)"}
