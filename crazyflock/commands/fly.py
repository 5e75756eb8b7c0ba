"""`crazyflock fly FLIGHT.yaml [--dry-run [--lockstep]] [--rerun] [--rerun-save F] [--log-dir D] [--yes]`.

Validates the flight file completely before any link opens (exit 2 on bad input), then flies it:
on real Crazyflies over Crazyradio, or with --dry-run on the mock radio through the same code
(only difference: the mock radio's cflib driver is installed before connecting). With
--lockstep the dry run runs on a simulated clock: the mock's firmware time advances with the
station's ticks, so the flight runs as fast as the CPU allows and a seed gives the same flight.

A SIGINT, SIGTERM, SIGHUP or SIGQUIT is heard from the moment the command starts
(`crazyflock.cli` installs the operator's handler first thing): before takeoff nothing flies
(exit 130; during validation at once), after it every drone lands; a second one is an emergency
stop. The log folder is checked writable, with room for the flight's log, before any link opens.

Exit codes: 0 flight completed and every drone landed; 1 a safety action landed the flight;
2 bad input (flight file, parameter file, model, arguments); 3 setup/preflight failed (nothing
flew); 4 emergency stop; 130 interrupted (SIGINT/SIGTERM: the drones were landed).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from pathlib import Path

from crazyflock.console import say
from crazyflock.errors import UserError


def add_arguments(parser):
    parser.add_argument("flight", help="flight file (flights/*.yaml)")
    parser.add_argument("--model", metavar="PATH", default=None,
                        help="fly this .onnx policy instead of the flight file's model: (checked the "
                             "same way: dt, Rc, drone count)")
    parser.add_argument("--dry-run", action="store_true",
                        help="fly on the mock radio (simulated twins of the flight's drones)")
    parser.add_argument("--rerun", action="store_true", help="stream the flight live to a rerun viewer")
    parser.add_argument("--rerun-save", metavar="FILE.rrd", default=None,
                        help="record the flight to this .rrd (default: LOG_DIR/flight.rrd)")
    parser.add_argument("--no-rerun-save", action="store_true",
                        help="do not record an .rrd")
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
    """Validate -> confirm -> log folder -> radio and viewer -> fly -> report; every step before
    the flight can refuse (exit 2) and a Ctrl-C between them means nothing flew (exit 130)."""
    from crazyflock.station.operator import OPERATOR

    try:
        flight = _validating(args, OPERATOR)
        if flight is None or _refused(args, flight, OPERATOR):
            return 0 if flight is None else 2
        log_dir = _log_folder(args, flight)
        rrd = rrd_path(args, log_dir)
    except _Interrupted:
        return _interrupted(OPERATOR)
    except UserError as exc:
        return _print_errors(exc)
    handler = _cflib_log(log_dir)
    radio = None
    try:
        radio = _mock_radio(args, flight)
        viz = _viewer(args, flight, rrd)
        runner = _runner(args, flight, log_dir, viz, radio, OPERATOR)
        code = _fly(runner, OPERATOR)
    except UserError as exc:
        return _print_errors(exc)
    finally:
        if radio is not None:
            radio.uninstall()
            radio.close()
        logging.getLogger().removeHandler(handler)
        handler.close()
    _report(runner.summary, log_dir, rrd)
    return code


def rrd_path(args, log_dir: Path) -> str | None:
    """Where the flight records its .rrd: --rerun-save, else LOG_DIR/flight.rrd for every flight,
    real or dry (None with --no-rerun-save)."""
    return args.rerun_save or (None if args.no_rerun_save else str(log_dir / "flight.rrd"))


class _Interrupted(Exception):
    """The operator asked to stop before anything flew."""


def _validating(args, operator):
    """_validated with the operator's signals raising at once: nothing is open yet, so a signal
    stops a slow validation step (a large model, a long flight file) within a bytecode."""
    operator.abort = _Interrupted
    try:
        _check_operator(operator)
        return _validated(args, operator)
    finally:
        operator.abort = None


def _check_operator(operator) -> None:
    if operator.stop_requested:
        raise _Interrupted


def _validated(args, operator):
    """The loaded flight (None after --check printed OK); bad arguments raise UserError."""
    _check_operator(operator)
    from crazyflock.station.config import load_flight

    flight = load_flight(args.flight, model=args.model)
    _check_operator(operator)
    if args.lockstep and not args.dry_run:
        raise UserError("--lockstep: only with --dry-run (a simulated clock needs the mock radio)")
    if args.rerun_save and not str(args.rerun_save).endswith(".rrd"):
        raise UserError(f"--rerun-save: {args.rerun_save}: expected a .rrd file name")
    if args.check:
        print(f"{args.flight}: OK ({flight.n} drones, {flight.leader.duration():.1f} s leader "
              f"trajectory, model {flight.model_path})")
        _budget_warnings(args.flight, flight)
        return None
    if flight.spec.simulation_only and not args.dry_run:
        raise UserError(f"{args.flight}:simulation_only: this flight is for the mock radio only; "
                        "run it with --dry-run")
    return flight


def _budget_warnings(path, flight) -> None:
    """--check: each Crazyradio above safety.radio_max_packets_per_s, as the flight would warn
    before it connects (a warning: the file is valid)."""
    from crazyflock.station.link import radio_budget

    limit = flight.spec.safety.radio_max_packets_per_s
    for r in radio_budget(flight.uris, flight.spec.control.rate_hz):
        if r["packets_per_s"] > limit:
            print(f"{path}: warning: Crazyradio {r['radio']}: {r['drones']} drones, about "
                  f"{r['packets_per_s']:.0f} packets/s, above safety.radio_max_packets_per_s "
                  f"{limit:g}: expect late or lost packets; split the drones "
                  "over more Crazyradios")


def _refused(args, flight, operator) -> bool:
    """A real flight asks the operator to type 'fly' (or --yes); True when not confirmed."""
    if not args.dry_run and not args.yes:
        if not sys.stdin.isatty():
            raise UserError("a real flight asks for confirmation: pass --yes when stdin is not a "
                            "terminal (or use --dry-run)")
        print(f"About to fly {flight.n} REAL drones "
              f"({', '.join(f'{lab} {uri}' for lab, uri in zip(flight.labels, flight.uris))}) "
              f"from {args.flight}.\n"
              f"Check the arena is clear and every drone sits at its start. Type 'fly' to go: ",
              end="", flush=True)
        if sys.stdin.readline().strip() != "fly":
            print("not confirmed: nothing flew", file=sys.stderr)
            return True
    _check_operator(operator)
    return False


def _log_folder(args, flight) -> Path:
    """The flight log folder (flights/logs/<time>-<name> by default) with the flight file and the
    trajectories it flies, so that `crazyflock analyze` finds everything there."""
    log_dir = Path(args.log_dir) if args.log_dir else (
        Path(args.flight).parent / "logs" / f"{time.strftime('%Y%m%d-%H%M%S')}-{flight.spec.name}")
    from crazyflock.station.flightlog import check_room

    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log-dir: {log_dir}: cannot create ({exc.strerror})") from None
    check_room(log_dir, flight.n, flight.spec.control.rate_hz, _flight_seconds(flight))
    try:
        (log_dir / "flight.yaml").write_text(flight.log_copy())
        names = flight.copy_trajectories(log_dir)
    except OSError as exc:
        raise UserError(f"--log-dir: {log_dir}: cannot write the flight file's copy "
                        f"({exc.strerror or exc})") from None
    for name in names:
        print(f"crazyflock fly: warning: {name}: outside the flight file's folder, not copied into "
              "the flight log (`crazyflock analyze` of the log will not find it)", file=sys.stderr)
    return log_dir


def _flight_seconds(flight) -> float:
    """An upper bound of the logged flight: setup, takeoff, leader, hover, landing (timeout)."""
    spec = flight.spec
    return (spec.safety.estimator_timeout_s + 10.0 + spec.takeoff_s + flight.leader.duration()
            + spec.hover_s + spec.safety.landing_timeout_s + 10.0)


def _cflib_log(log_dir: Path) -> logging.Handler:
    """cflib's (and rerun's) warnings, e.g. supervisor timeouts: into the log, not the console."""
    handler = logging.FileHandler(log_dir / "cflib.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    return handler


def _mock_radio(args, flight):
    """cflib's drivers; with --dry-run the mock radio with a twin of each drone, installed."""
    import cflib.crtp

    cflib.crtp.init_drivers()
    if not args.dry_run:
        return None
    return dry_run_radio(flight, lockstep=args.lockstep, where=f"{args.flight}:dry_run").install()


def dry_run_radio(flight, *, lockstep: bool, seed: int | None = None, where: str = "dry_run"):
    """The mock radio a dry run of `flight` flies on (not installed): a twin of each drone on its
    start spot with the file's battery and faults, and each Crazyradio's airtime shared among its
    drones at `dry_run.crazyradio_tps` (0: unlimited). `seed`: the file's unless given. The one
    home for `crazyflock fly --dry-run` and the tools that fly a flight file on the twin."""
    from crazyflock.radio import FaultConfig, MockRadio

    spec = flight.spec
    radio = MockRadio(seed=spec.dry_run.seed if seed is None else seed, lockstep=lockstep)
    radio.transport.set_airtime(spec.dry_run.crazyradio_tps or None, radio.tick_s)
    for d in spec.drones:
        faults = FaultConfig.from_dict(flight.faults_for(d.uri), where=where)
        radio.add_drone(d.uri, position=(d.start[0], d.start[1], 0.0), yaw=d.yaw_deg,
                        battery_v=spec.dry_run.battery_v, faults=faults)
    return radio


def _viewer(args, flight, rrd):
    """The rerun logger (live and / or .rrd), None without either."""
    if not (args.rerun or rrd):
        return None
    from crazyflock.viz import FlightViz

    spec = flight.spec
    if args.rerun:
        say(f"warning: the live rerun viewer runs on this machine's {os.cpu_count()} cores beside the "
            "control loop: ticks may come late (the status line counts them); on a small machine "
            "fly without --rerun and open the recorded flight.rrd afterwards")
    try:
        return FlightViz(f"{spec.name}{' (dry run)' if args.dry_run else ''}", flight.labels,
                         live=args.rerun, save=rrd, viz_hz=spec.control.viz_hz)
    except Exception as exc:  # noqa: BLE001 -- no viewer binary, unwritable file, ...
        raise UserError(f"--rerun/--rerun-save: cannot start rerun logging "
                        f"({str(exc).splitlines()[0] if str(exc) else exc!r})") from None


def _runner(args, flight, log_dir, viz, radio, operator):
    from crazyflock.station.clock import LockstepClock
    from crazyflock.station.flight import FlightRunner

    clock = LockstepClock(radio) if args.lockstep else None
    return FlightRunner(flight, log_dir, viz=viz, dry_run=args.dry_run, clock=clock,
                        operator=operator)


def _fly(runner, operator) -> int:
    old = operator.install()          # (already installed by the CLI; here for in-process callers)
    try:
        return runner.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _report(summary: dict, log_dir: Path, rrd) -> None:
    """The pilot's table (crazyflock.report); the full record is summary.json."""
    from crazyflock.report import summary_lines

    for line in summary_lines(summary, log_dir):   # a closed stdout keeps the flight's exit code
        say(line)
    say(f"flight log: {log_dir} (summary.json: every figure)" + (f"  rerun: {rrd}" if rrd else ""))
