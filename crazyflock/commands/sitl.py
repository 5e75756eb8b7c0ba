"""`crazyflock sitl`: serve simulated Crazyflies over UDP for any unmodified cflib client.

Drone i answers on udp://HOST:PORT+i (cflib's UdpDriver / CrazySim convention). Start
positions come from a flight file's `drones:` list or a row along x. Ctrl-C stops it.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

from crazyflock.errors import UserError
from crazyflock.limits import SITL_MAX_DRONES, WORLD_LIMIT_M, check_number, check_seed

LOG_LEVELS = ("debug", "info", "warning", "error")
FAULT_FLAGS = [  # flag, FaultConfig field, type, help
    ("--uplink-loss", "uplink_loss", float, "probability a packet to a drone is lost"),
    ("--downlink-loss", "downlink_loss", float, "probability a packet from a drone is lost"),
    ("--latency-ms", "latency_ms", float, "added one-way latency (ms)"),
    ("--jitter-ms", "jitter_ms", float, "extra one-way delay, uniform in [0, J] ms"),
    ("--latency-at", "latency_at_s", float,
     "latency / jitter start S seconds after the link opened (default: from the start)"),
    ("--link-drop-at", "link_drop_at_s", float, "drone goes silent S seconds after its link opened"),
    ("--lighthouse-dropout-at", "lighthouse_dropout_at_s", float,
     "Lighthouse lost S seconds after the link opened (estimate freezes, variance grows)"),
    ("--lighthouse-dropout-s", "lighthouse_dropout_s", float,
     "how long the dropout lasts (default: for good)"),
    ("--low-battery-at", "low_battery_at_s", float, "battery sags below pm.lowVoltage at S seconds"),
    ("--position-noise", "position_noise_m", float,
     "Lighthouse estimate noise, 1 sigma (m, default 0.002)"),
]


def add_arguments(parser):
    parser.add_argument("flight", nargs="?", help="flight file: start positions from its drones: list")
    parser.add_argument("--layout", default=None, metavar="FILE",
                        help="start positions from a layout file (YAML: a list of [x, y] / [x, y, z], "
                             "or of {start, uri, yaw_deg}, or a flight file's drones: list)")
    parser.add_argument("--n", type=int, default=None,
                        help="number of drones (default 6, or the flight file's)")
    parser.add_argument("--port", type=int, default=19850, help="UDP port of drone 0 (default 19850)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1: loopback only)")
    parser.add_argument("--seed", type=int, default=0, help="noise / loss seed")
    parser.add_argument("--spacing", type=float, default=0.5, help="x spacing of the default row (m)")
    parser.add_argument("--auto-arm", action="store_true",
                        help="drones arm themselves (no arming request needed)")
    parser.add_argument("--fault-drones", default=None,
                        help="comma-separated drone indices the fault flags apply to (default: all)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--log-level", default="warning", choices=LOG_LEVELS,
                        help="what the server logs to stderr (default warning: malformed packets, "
                             "rate-limited, and errors)")
    for flag, _, typ, help_text in FAULT_FLAGS:
        parser.add_argument(flag, type=typ, default=None, help=help_text)


def read_start_positions(path: str) -> list[tuple[str, tuple[float, float, float], float]]:
    """Only the `drones:` list of a flight file (uri, start, optional yaw_deg); the station owns
    the full schema (and its dry_run faults, which `crazyflock fly --dry-run` applies)."""
    from crazyflock.safe_yaml import read_yaml

    doc = read_yaml(path)
    drones = doc.get("drones") if isinstance(doc, dict) else None
    if not isinstance(drones, list) or not 1 <= len(drones) <= SITL_MAX_DRONES:
        raise UserError(f"{path}:drones: must be a list of 1..{SITL_MAX_DRONES} drones")
    out = []
    for k, d in enumerate(drones):
        where = f"{path}:drones[{k}]"
        if not isinstance(d, dict):
            raise UserError(f"{where}: must be a mapping with uri and start")
        uri, start = d.get("uri"), d.get("start")
        if not isinstance(uri, str) or not uri:
            raise UserError(f"{where}.uri: must be a URI string")
        if not isinstance(start, (list, tuple)) or len(start) not in (2, 3):
            raise UserError(f"{where}.start: must be [x, y] or [x, y, z] in metres")
        for j, x in enumerate(start):
            check_number(x, f"{where}.start[{j}]", -WORLD_LIMIT_M, WORLD_LIMIT_M)
        yaw = check_number(d.get("yaw_deg", 0.0), f"{where}.yaw_deg", -360.0, 360.0)
        out.append((uri, tuple(float(x) for x in start) + (0.0,) * (3 - len(start)), float(yaw)))
    return out


def read_layout(path: str) -> list[tuple[str, tuple[float, float, float], float]]:
    """A layout file: a YAML list of start positions ([x, y] or [x, y, z], drone i on
    radio://0/80/2M/E7E7E7E7<i+1>), or of mappings {start, optional uri and yaw_deg}, or a mapping
    with a drones: list as a flight file has."""
    from crazyflock.safe_yaml import read_yaml     # the one reader of user YAML (limits, duplicates)

    doc = read_yaml(path)
    if isinstance(doc, dict):
        return read_start_positions(path)
    if not isinstance(doc, list) or not doc or len(doc) > 100:
        raise UserError(f"{path}: must be a list of 1 to 100 start positions ([x, y] or [x, y, z])")
    out = []
    for k, item in enumerate(doc):
        where = f"{path}[{k}]"
        entry = item if isinstance(item, dict) else {"start": item}
        start, uri = entry.get("start"), entry.get("uri", f"radio://0/80/2M/E7E7E7E7{k + 1:02X}")
        if (not isinstance(start, (list, tuple)) or len(start) not in (2, 3)
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) < 1e4
                           for x in start)):
            raise UserError(f"{where}: must be [x, y] or [x, y, z] in metres")
        if not isinstance(uri, str) or not uri:
            raise UserError(f"{where}.uri: must be a URI string")
        yaw = entry.get("yaw_deg", 0.0)
        if not isinstance(yaw, (int, float)) or isinstance(yaw, bool):
            raise UserError(f"{where}.yaw_deg: must be a number (degrees)")
        out.append((uri, tuple(float(x) for x in start) + (0.0,) * (3 - len(start)), float(yaw)))
    return out


def run(args) -> int:
    """Start positions -> faults -> UDP ports bound -> mock radio and its drones -> serve until
    Ctrl-C / SIGTERM / --duration. A busy port fails before the simulation is built (its numba
    warm-up is most of the start)."""
    from crazyflock.radio import FaultConfig, MockRadio

    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops the server even when this process inherited SIGINT ignored (a shell's `&`
        # job, a CI runner's background step), where Python installs no handler of its own
        signal.signal(signal.SIGINT, signal.default_int_handler)
    _check(args)
    _logging(args.log_level)
    starts = _starts(args)
    faults, targets = _faults(args, len(starts))
    server, radio, events, code = None, None, None, 0
    try:                    # from here on a Ctrl-C, however early, closes what was started
        server = _bind(args, starts)
        radio = MockRadio(seed=args.seed)
        for k, (uri, pos, yaw) in enumerate(starts):
            radio.add_drone(uri, position=pos, yaw=yaw,
                            faults=faults if k in targets else FaultConfig(), auto_arm=args.auto_arm)
        server.start(radio)
        _announce(server, starts)
        events = _Events(radio)
        code = _serve(args.duration, server, events)
    except KeyboardInterrupt:
        code = 130
    finally:
        _close(server, radio)
        (events or _Events(radio)).summary()
    print("sitl stopped", file=sys.stderr, flush=True)
    return code


def _close(server, radio) -> None:
    """Stop serving, then the simulation: a second Ctrl-C while one closes still closes the other."""
    for part in (server, radio):
        if part is None:
            continue
        try:
            part.close()
        except KeyboardInterrupt:
            pass


def _check(args) -> None:
    """The numeric flags bounded as a flight file's fields are (crazyflock.limits)."""
    check_seed(args.seed, "--seed")
    check_number(args.spacing, "--spacing", 0.0, WORLD_LIMIT_M / SITL_MAX_DRONES, lo_open=True)
    if args.duration is not None:
        check_number(args.duration, "--duration", 0.0, 7 * 24 * 3600.0, lo_open=True)


def _starts(args) -> list:
    """[(uri, start position, yaw)]: the drones of --flight, or --n in a row --spacing apart."""
    if args.flight and args.layout:
        raise UserError("--layout: give a flight file or a layout file, not both")
    if args.layout:
        starts = read_layout(args.layout)
        if args.n is not None and args.n != len(starts):
            raise UserError(f"--n: {args.n} drones asked but {args.layout} lists {len(starts)}")
    elif args.flight:
        starts = read_start_positions(args.flight)
        if args.n is not None and args.n != len(starts):
            raise UserError(f"--n: {args.n} drones asked but {args.flight} lists {len(starts)}")
    else:
        n = 6 if args.n is None else args.n
        if not 1 <= n <= SITL_MAX_DRONES:
            raise UserError(f"--n: must be between 1 and {SITL_MAX_DRONES}, got {n}")
        starts = [(f"radio://0/80/2M/E7E7E7E7{i + 1:02X}", (args.spacing * i, 0.0, 0.0), 0.0)
                  for i in range(n)]
    if not 1 <= args.port <= 65535 - len(starts):
        raise UserError(f"--port: {args.port} leaves no room for {len(starts)} ports")
    return starts


def _faults(args, n: int):
    """(FaultConfig from the fault flags, the drone indices it applies to)."""
    from crazyflock.radio import FaultConfig

    fault_kw = {field: getattr(args, flag[2:].replace("-", "_"))
                for flag, field, _, _ in FAULT_FLAGS
                if getattr(args, flag[2:].replace("-", "_")) is not None}
    faults = FaultConfig.from_dict(fault_kw, where="sitl flags")
    if not args.fault_drones:
        return faults, set(range(n))
    try:
        targets = {int(x) for x in args.fault_drones.split(",")}
    except ValueError:
        raise UserError("--fault-drones: expected comma-separated indices, "
                        f"got {args.fault_drones!r}") from None
    bad = [k for k in targets if not 0 <= k < n]
    if bad:
        raise UserError(f"--fault-drones: no drone {bad[0]} (have 0..{n - 1})")
    return faults, targets


def _bind(args, starts):
    """The UDP server, one port per drone, bound (not yet serving): a busy port is a UserError."""
    from crazyflock.radio.udp import SitlServer

    try:
        return SitlServer(None, host=args.host, base_port=args.port, count=len(starts))
    except OSError as exc:
        raise UserError(f"--port: cannot bind {args.host}:{args.port}..{args.port + len(starts) - 1}: "
                        f"{exc.strerror or exc}") from None


def _announce(server, starts) -> None:
    for (uri, pos, _), addr in zip(starts, server.addresses):
        print(f"{addr}  <- {uri}  start {list(pos)}", flush=True)
    print(f"serving {len(starts)} simulated Crazyflies; Ctrl-C to stop", flush=True)


def _logging(level: str) -> None:
    """The server's own messages (crazyflock.radio) to stderr at `level`."""
    import logging
    logger = logging.getLogger("crazyflock.radio")
    if not any(getattr(h, "_sitl", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("sitl %(levelname)s %(name)s: %(message)s"))
        handler._sitl = True
        logger.addHandler(handler)
    logger.setLevel(getattr(logging, level.upper()))


class _Events:
    """The supervisor events (crashes, locks) of the served drones, printed as they come."""

    def __init__(self, radio):
        self.radio, self.seen = radio, 0

    def report(self) -> None:
        radio = self.radio
        if radio is None:
            return
        events = radio.events[self.seen:]
        for t, i, line in events:
            print(f"sitl: t={t:.2f} s drone {i} ({radio.drones[i].uri}): {line}", flush=True)
        self.seen += len(events)

    def summary(self) -> None:
        """One line at the end: which drones crashed or locked while served."""
        if self.radio is None:
            return
        self.report()
        ev = self.radio.events
        crashed = sorted({i for _, i, line in ev if "Crashed" in line}) or "none"
        locked = sorted({i for _, i, line in ev if "Locked" in line}) or "none"
        print(f"sitl summary: {len(self.radio.drones)} drones, crashed: {crashed}, locked: {locked}",
              flush=True)


def _serve(duration, server=None, events=None) -> int:
    """Block until SIGTERM, Ctrl-C (KeyboardInterrupt) or `duration` seconds (0); or until the
    server's thread died (1, after one line saying why)."""
    stop = threading.Event()
    on_main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set()) if on_main else None
    try:
        t_end = None if duration is None else time.monotonic() + duration
        while not stop.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                break
            if events is not None:
                events.report()
            if server is not None and server.failed is not None:
                exc = server.failed
                print(f"sitl: the server thread stopped, no drone is served: {type(exc).__name__}: {exc}",
                      file=sys.stderr, flush=True)
                return 1
            stop.wait(0.2)
        return 0
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
