"""`crazyflock fly FLIGHT.yaml [--dry-run [--lockstep]] [--rerun] [--rerun-save F] [--log-dir D] [--yes]`.

Validates the flight file completely before any link opens (exit 2 on bad input), then flies it:
on real Crazyflies over Crazyradio, or with --dry-run on the mock radio through the same code
(only difference: the mock radio's cflib driver is installed before connecting). With
--lockstep the dry run runs on a simulated clock: the mock's firmware time advances with the
station's ticks, so the flight runs as fast as the CPU allows and a seed gives the same flight.

A SIGINT / SIGTERM is heard from the moment the command starts (`crazyflock.cli` installs the
operator's handler first thing): before takeoff nothing flies (exit 130), after it every drone
lands; a second one is an emergency stop.

Exit codes: 0 flight completed and every drone landed; 1 a safety action landed the flight;
2 bad input (flight file, parameter file, model, arguments); 3 setup/preflight failed (nothing
flew); 4 emergency stop; 130 interrupted (SIGINT/SIGTERM: the drones were landed).
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from crazyflock.errors import UserError


def add_arguments(parser):
    parser.add_argument("flight", help="flight file (flights/*.yaml)")
    parser.add_argument("--dry-run", action="store_true",
                        help="fly on the mock radio (simulated twins of the flight's drones)")
    parser.add_argument("--rerun", action="store_true", help="stream the flight live to a rerun viewer")
    parser.add_argument("--rerun-save", metavar="FILE.rrd", default=None,
                        help="record the flight to an .rrd (a dry run records to LOG_DIR/flight.rrd)")
    parser.add_argument("--no-rerun-save", action="store_true",
                        help="dry run: do not record an .rrd")
    parser.add_argument("--log-dir", metavar="DIR", default=None,
                        help="flight log folder (default: logs/<timestamp>-<name>/ next to the flight "
                             "file, i.e. flights/logs/...)")
    parser.add_argument("--yes", action="store_true",
                        help="real flight: do not ask for confirmation")
    parser.add_argument("--check", action="store_true",
                        help="validate the flight file and exit (no link opened)")
    parser.add_argument("--lockstep", action="store_true",
                        help="dry run on a simulated clock: the mock radio steps with the station's "
                             "ticks (faster than real time, the same seed gives the same flight)")


def _print_errors(exc: UserError) -> int:
    for line in str(exc).splitlines():
        print(f"crazyflock fly: error: {line}", file=sys.stderr)
    return 2


def _interrupted(operator) -> int:
    print(f"crazyflock fly: {operator.stop_requested} before takeoff: nothing flew", file=sys.stderr)
    return 130


def run(args) -> int:
    from crazyflock.station.operator import OPERATOR

    if OPERATOR.stop_requested:
        return _interrupted(OPERATOR)
    from crazyflock.station.config import load_flight

    try:
        flight = load_flight(args.flight)
    except UserError as exc:
        return _print_errors(exc)
    if OPERATOR.stop_requested:
        return _interrupted(OPERATOR)
    if args.lockstep and not args.dry_run:
        return _print_errors(UserError("--lockstep: only with --dry-run (a simulated clock needs "
                                       "the mock radio)"))
    spec = flight.spec
    if args.rerun_save and not str(args.rerun_save).endswith(".rrd"):
        return _print_errors(UserError(f"--rerun-save: {args.rerun_save}: expected a .rrd file name"))
    if args.check:
        print(f"{args.flight}: OK ({flight.n} drones, {flight.leader.duration():.1f} s leader "
              f"trajectory, model {flight.model_path})")
        return 0
    if spec.simulation_only and not args.dry_run:
        return _print_errors(UserError(f"{args.flight}:simulation_only: this flight is for the mock "
                                       "radio only; run it with --dry-run"))
    if not args.dry_run and not args.yes:
        if not sys.stdin.isatty():
            return _print_errors(UserError("a real flight asks for confirmation: pass --yes when "
                                           "stdin is not a terminal (or use --dry-run)"))
        print(f"About to fly {flight.n} REAL drones ({', '.join(flight.uris)}) from {args.flight}.\n"
              f"Check the arena is clear and every drone sits at its start. Type 'fly' to go: ",
              end="", flush=True)
        if sys.stdin.readline().strip() != "fly":
            print("not confirmed: nothing flew", file=sys.stderr)
            return 2
    if OPERATOR.stop_requested:
        return _interrupted(OPERATOR)
    log_dir = Path(args.log_dir) if args.log_dir else (   # flights/logs/ for flights/*.yaml
        Path(args.flight).parent / "logs" / f"{time.strftime('%Y%m%d-%H%M%S')}-{spec.name}")
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _print_errors(UserError(f"--log-dir: {log_dir}: cannot create ({exc.strerror})"))
    (log_dir / "flight.yaml").write_text(Path(args.flight).read_text())
    for name in flight.copy_trajectories(log_dir):      # the log keeps the trajectories it flew
        print(f"crazyflock fly: warning: {name}: outside the flight file's folder, not copied into "
              "the flight log (`crazyflock analyze` of the log will not find it)", file=sys.stderr)
    import logging

    # cflib (and rerun) log warnings such as supervisor timeouts: into the flight log, not the console
    handler = logging.FileHandler(log_dir / "cflib.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    rrd = args.rerun_save
    if rrd is None and args.dry_run and not args.no_rerun_save:
        rrd = str(log_dir / "flight.rrd")

    import cflib.crtp

    cflib.crtp.init_drivers()
    radio = None
    if args.dry_run:
        from crazyflock.radio import FaultConfig, MockRadio

        radio = MockRadio(seed=spec.dry_run.seed, lockstep=args.lockstep)
        for d in spec.drones:
            faults = FaultConfig.from_dict(flight.faults_for(d.uri), where=f"{args.flight}:dry_run")
            radio.add_drone(d.uri, position=(d.start[0], d.start[1], 0.0), yaw=d.yaw_deg,
                            battery_v=spec.dry_run.battery_v, faults=faults)
        radio.install()

    viz = None
    if args.rerun or rrd:
        from crazyflock.viz import FlightViz

        try:
            viz = FlightViz(f"{spec.name}{' (dry run)' if args.dry_run else ''}", flight.labels,
                            live=args.rerun, save=rrd, viz_hz=spec.control.viz_hz)
        except Exception as exc:  # noqa: BLE001 -- no viewer binary, unwritable file, ...
            if radio is not None:
                radio.uninstall()
                radio.close()
            return _print_errors(UserError(f"--rerun/--rerun-save: cannot start rerun logging "
                                           f"({str(exc).splitlines()[0] if str(exc) else exc!r})"))

    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.flight import FlightRunner

    clock = LockstepClock(radio) if args.lockstep else None
    runner = FlightRunner(flight, log_dir, viz=viz, dry_run=args.dry_run, clock=clock,
                          operator=OPERATOR)
    old = OPERATOR.install()          # (already installed by the CLI; here for in-process callers)
    try:
        code = runner.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if radio is not None:
            radio.uninstall()
            radio.close()
        root.removeHandler(handler)
        handler.close()
    sm = runner.summary
    keys = ["completed", "landed", "drones", "collisions", "dmin", "tick_p50_ms", "tick_p99_ms",
            "missed_deadlines", "packets_sent", "packets_lost", "reason"]
    print(json.dumps({k: sm.get(k) for k in keys}, default=str))
    print(f"flight log: {log_dir}" + (f"  rerun: {rrd}" if rrd else ""))
    return code
