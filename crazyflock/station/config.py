"""The flight-file schema (pydantic v2) and every check that can be made before a link opens.

`load_flight(path)` reads the YAML with `crazyflock.safe_yaml` (size, nesting, aliases, duplicate
keys), validates strict types, ranges and unknown keys,
then the cross-field rules (duplicate URIs, start positions outside the arena / inside obstacles /
closer than the minimum separation, leader path inside the arena, altitude inside the geofence,
the firmware parameter file and the drone types it must define, the model's dt and Rc against the
control rate and comm range, the poly trajectories of the leader and the takeoff / landing
choreography: station/config_checks.py). All problems are collected and raised as one
`FlightFileError`, one `file:field.path: what is wrong` per line.

Units: metres, seconds, m/s in the WORLD frame (the room) unless a field says policy frame.
Relative paths (model, firmware_params, trajectories) are relative to the flight file's folder.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError, field_validator

from crazyflock.errors import UserError
from crazyflock.limits import CRAZYRADIO_TPS, MAX_DRONES, MAX_LATENCY_TICKS, SEED_MAX, WORLD_LIMIT_M
from crazyflock.safe_yaml import read_yaml
from crazyflock.station.config_checks import (  # noqa: F401 -- LANDING_MARGIN_S re-exported
    LANDING_MARGIN_S,
    Checks,
    arena_problems,
    control_problems,
    leader_problems,
    param_file,
    read_trajectory,
    resolve,
    start_problems,
    trajectory_problems,
)
from crazyflock.station.frames import FrameMap
from crazyflock.station.leader import LeaderPath, TrajectoryLeader
from crazyflock.station.mission import Choreo
from crazyflock.station.params import ParamFile, pydantic_messages

URI_RE = re.compile(r"^radio://(\d+)/(\d+)/(250K|1M|2M)/([0-9A-Fa-f]{10})$")
OTHER_URI_RE = re.compile(r"^(udp://[\w.\-]+:\d+|usb://\d+)$")



def Num(**bounds):  # noqa: N802 -- used as a type
    """A strict, finite float field (bounds: gt, ge, le): a YAML boolean or a quoted string is
    refused where a number is expected (pydantic would read `altitude_m: true` as 1.0); an
    integer is a float's whole number."""
    return Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds)]


def Int(**bounds):  # noqa: N802 -- used as a type
    """A strict integer field: no booleans, no 1.0."""
    return Annotated[int, Field(strict=True, **bounds)]


Finite = Num()
Coord = Num(ge=-WORLD_LIMIT_M, le=WORLD_LIMIT_M)
Vec2 = tuple[Coord, Coord]
Vec3 = tuple[Coord, Coord, Coord]
Seed = Int(ge=0, le=SEED_MAX)


class FlightFileError(UserError):
    """A flight file (or the files it names) failed validation: `.lines`, one problem each."""

    def __init__(self, lines: list[str]):
        self.lines = list(lines)
        super().__init__("\n".join(self.lines))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Drone(_Strict):
    uri: str = Field(description="radio://<dongle>/<channel>/<rate>/<address>, or udp:// for SITL")
    name: Optional[str] = Field(None, pattern=r"^[A-Za-z0-9_\-]{1,16}$")
    start: Vec2 = Field(description="world-frame x, y (m) where the drone sits before takeoff")
    yaw_deg: Finite = 0.0
    type: Optional[str] = Field(None, description="firmware parameter type (firmware_params types:)")

    @field_validator("uri")
    @classmethod
    def _uri(cls, v: str) -> str:
        m = URI_RE.match(v)
        if m:
            if int(m.group(2)) > 125:
                raise ValueError(f"radio channel {m.group(2)} is outside 0..125")
            return v
        if OTHER_URI_RE.match(v):
            return v
        raise ValueError(f"{v!r} is not a Crazyflie URI "
                         "(radio://<dongle>/<channel>/<250K|1M|2M>/<10 hex digits>, "
                         "udp://host:port or usb://n)")

    def label(self, index: int) -> str:
        """What the station prints and logs for drones[index]: its name, else cf01, cf02, ... in
        the flight file's order (not the radio address: a swapped address renames no drone)."""
        return self.name or f"cf{index + 1:02d}"


class Arena(_Strict):
    """The geofence box (world frame). Any drone leaving it during flight lands the flight."""
    min: Vec3
    max: Vec3


class Obstacle(_Strict):
    center: Vec2
    radius: Num(gt=0.0, le=10.0)


class Leader(_Strict):
    """start + waypoints (or direction + duration_s) at speed, or a poly trajectory (its x, y)."""
    start: Optional[Vec2] = None
    speed: Optional[Num(gt=0.0, le=3.0)] = None   # world m/s
    waypoints: list[Vec2] = []
    direction: Vec2 = (1.0, 0.0)
    duration_s: Optional[Num(gt=0.0, le=600.0)] = None
    trajectory: Optional[str] = Field(None, description="Crazyswarm poly CSV; x, y in the world frame")
    timescale: Num(gt=0.0, le=100.0) = 1.0


class Choreography(_Strict):
    """A takeoff or landing flown by each drone's high-level planner on an uploaded trajectory
    (start_trajectory's options, as Crazyswarm2's startTrajectory: relative by default)."""
    trajectory: str = Field(description="Crazyswarm poly CSV (uav_trajectories format)")
    timescale: Num(gt=0.0, le=10.0) = 1.0
    reverse: StrictBool = False            # Crazyswarm2 startTrajectory(reverse=...): flown backwards
    relative: StrictBool = True


class Control(_Strict):
    rate_hz: Num(ge=10.0, le=500.0) = 100.0
    setpoint: Literal["velocity", "position"] = "velocity"
    # velocity mode: vz = k (z* - z)
    altitude_gain: Num(gt=0.0, le=10.0) = 2.0
    # velocity mode: send v_ref + lead * a, a feed-forward through the drones' velocity response
    # (first-order fit of the firmware-PID response on the mock: ~0.25 s; fit yours from ticks.csv)
    velocity_lead_s: Num(ge=0.0, le=1.0) = 0.25
    max_position_lead_m: Num(gt=0.0, le=2.0) = 0.3  # position mode
    # the policy sees each position carried forward by its state age + this (s): the delay until
    # a drone acts on the answer (setpoint transport, attitude loop); see docs/flying.md
    predict_s: Num(ge=0.0, le=0.5) = 0.0
    viz_hz: Num(gt=0.0, le=100.0) = 20.0


class Comm(_Strict):
    """Emulated drone-to-drone radio, in the POLICY frame (must match the model's Rc)."""
    range: Num(gt=0.0, le=100.0) = 1.0
    loss: Num(ge=0.0, le=1.0) = 0.0
    latency_ticks: Int(ge=0, le=MAX_LATENCY_TICKS) = 0
    seed: Seed = 0


class Frame(_Strict):
    """p_world = offset + scale * p_policy (scale: world metres per policy metre)."""
    offset: Vec2 = (0.0, 0.0)
    scale: Num(gt=0.0, le=100.0) = 1.0


class Safety(_Strict):
    min_separation_m: Num(gt=0.0, le=5.0) = 0.2
    collision_distance_m: Num(gt=0.0, le=1.0) = 0.1
    max_speed_mps: Num(gt=0.0, le=5.0) = 1.0
    max_accel_mps2: Num(gt=0.0, le=30.0) = 3.0
    min_battery_v: Num(ge=2.8, le=4.3) = 3.4
    link_timeout_s: Num(gt=0.0, le=10.0) = 0.3
    landing_timeout_s: Num(gt=0.0, le=120.0) = 8.0
    start_tolerance_m: Num(gt=0.0, le=5.0) = 0.3
    max_position_variance: Num(gt=0.0, le=10.0) = 0.01
    min_base_stations: Int(ge=0, le=16) = 1
    estimator_timeout_s: Num(gt=0.0, le=120.0) = 15.0
    # radio transactions per second per Crazyradio above which the station warns before it
    # connects (station/link.py radio_budget): the documented figure of the legacy Crazyradio
    # protocol cflib 0.1.34 speaks (CRAZYRADIO_TPS, 500; sources in docs/radio.md "Airtime"), the
    # figure the dry run's airtime model flies at, so a plan the station passes is one the dry
    # run flies without late or lost packets. A faster dongle / protocol (Crazyradio 2.0 inline mode):
    # raise it; only a warning, never a refusal
    radio_max_packets_per_s: Num(gt=0.0, le=10000.0) = CRAZYRADIO_TPS
    # the measured one-way link delay (half the least echo round trip, station/link.py) above
    # which preflight refuses and a flight lands: the learned flocks breach the separation limit
    # with 40 ms more (docs/flying.md); the dry runs measure 2.5 ms (real time) / 5 ms (lockstep),
    # 20 ms with 20 ms of latency added
    max_link_delay_ms: Num(gt=0.0, le=1000.0) = 30.0
    # a drone whose position estimate is lost: stop its motors where it is (it drops; its last
    # position stays a true obstacle) or land it blind on its drifting estimate
    on_position_lost: Literal["stop", "land"] = "stop"
    # a pair found closer than min_separation_m is held at positions pushed apart (each
    # separation_apart_m away from the other) for separation_apart_s before its land (0: no push)
    separation_apart_s: Num(ge=0.0, le=3.0) = 0.6
    separation_apart_m: Num(ge=0.0, le=1.0) = 0.25
    # a pair is also too close when its gap, carried on at its closing speed for this long plus
    # the pair's measured one-way link delay, would be below min_separation_m (d - max(0, closing
    # speed) * (separation_horizon_s + delay) < min_separation_m): found while there is still room
    # to stop it (docs/flying.md, "The separation landing"); 0: distance only
    separation_horizon_s: Num(ge=0.0, le=1.0) = 0.0


class Faults(_Strict):
    """Mock-radio fault knobs (crazyflock.radio.FaultConfig). Times are mock seconds."""
    uplink_loss: Optional[Num(ge=0.0, le=1.0)] = None
    downlink_loss: Optional[Num(ge=0.0, le=1.0)] = None
    latency_ms: Optional[Num(ge=0.0, le=1000.0)] = None
    jitter_ms: Optional[Num(ge=0.0, le=1000.0)] = None
    latency_at_s: Optional[Num(ge=0.0)] = None
    link_drop_at_s: Optional[Num(ge=0.0)] = None
    lighthouse_dropout_at_s: Optional[Num(ge=0.0)] = None
    lighthouse_dropout_s: Optional[Num(gt=0.0)] = None
    low_battery_at_s: Optional[Num(ge=0.0)] = None
    position_noise_m: Optional[Num(ge=0.0, le=1.0)] = None

    def given(self) -> dict:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class DryRun(_Strict):
    """Only used with --dry-run: the mock radio's seed, battery, airtime and faults (all < drone)."""
    seed: Seed = 0
    battery_v: Num(ge=3.0, le=4.3) = 4.1
    # transactions per second each Crazyradio (the dongle index of radio://<dongle>/...) shares
    # among its drones' links (docs/radio.md, "Airtime"): the legacy protocol's documented 500
    # by default, so a plan over budget falls behind in the dry run as it would in the air (log
    # data ever later in the firmware's TX queue, then lost);
    # 0: unlimited (every link its own radio)
    crazyradio_tps: Num(ge=0.0, le=100000.0) = CRAZYRADIO_TPS
    all: Faults = Faults()
    drones: dict[str, Faults] = {}


class FlightFile(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    description: str = ""
    simulation_only: StrictBool = False
    drones: Annotated[list[Drone], Field(min_length=1, max_length=MAX_DRONES)]
    arena: Arena
    obstacles: list[Obstacle] = []
    leader: Leader
    altitude_m: Num(gt=0.0, le=10.0)
    takeoff_s: Num(gt=0.0, le=30.0) = 2.5
    land_s: Num(gt=0.0, le=30.0) = 2.5
    hover_s: Num(ge=0.0, le=60.0) = 2.0
    takeoff: Optional[Choreography] = None
    land: Optional[Choreography] = None
    model: str
    control: Control = Control()
    comm: Comm = Comm()
    frame: Frame = Frame()
    safety: Safety = Safety()
    firmware_params: Optional[str] = None
    dry_run: DryRun = DryRun()


def _fields_of(model, loc):
    """Allowed keys at a pydantic loc path (for the 'unknown key' message)."""
    cls = model
    for part in loc:
        if isinstance(part, int):
            continue
        f = cls.model_fields.get(part)
        if f is None:
            return None
        ann = f.annotation
        for cand in (ann, *getattr(ann, "__args__", ())):
            inner = getattr(cand, "__args__", ())
            for c in (cand, *inner):
                if isinstance(c, type) and issubclass(c, BaseModel):
                    cls = c
                    break
            else:
                continue
            break
        else:
            return None
    return list(cls.model_fields)


class Flight:
    """A validated flight: the parsed file plus everything derived from it."""

    def __init__(self, path: Path, spec: FlightFile, params: ParamFile | None,
                 model_path: Path, param_path: Path | None, trajs: dict | None = None):
        self.path, self.spec, self.params = path, spec, params
        self.model_path, self.param_path = model_path, param_path
        self.frame = FrameMap(tuple(spec.frame.offset), spec.frame.scale)
        ld = spec.leader
        trajs = dict(trajs or {})
        for key, name in self.trajectory_files().items():     # not read by load_flight (analyze)
            if key not in trajs:
                trajs[key] = _read_or_raise(path, f"{key}.trajectory", name)
        self.leader = (TrajectoryLeader(trajs["leader"], ld.timescale) if ld.trajectory else
                       LeaderPath(ld.start, ld.speed, ld.waypoints, ld.direction, ld.duration_s))
        # takeoff / landing choreography and what the preflight uploads: [(tid, PolyTrajectory)]
        self.uploads, self.takeoff_traj, self.land_traj = _choreography(spec, trajs)
        self.uris = [d.uri for d in spec.drones]
        self.labels = [d.label(i) for i, d in enumerate(spec.drones)]
        self.starts = np.array([d.start for d in spec.drones], dtype=np.float64)
        self.obstacles = np.array([[*o.center, o.radius] for o in spec.obstacles],
                                  dtype=np.float64).reshape(-1, 3)
        self.dt = 1.0 / spec.control.rate_hz
        self.runner = None   # PolicyRunner loaded during validation (reused by the flight)
        self.model_override = False   # model_path came from `fly --model`, not spec.model

    @property
    def n(self) -> int:
        return len(self.spec.drones)

    def trajectory_files(self) -> dict[str, str]:
        """{'leader' | 'takeoff' | 'land': the trajectory file as the flight file names it}."""
        sp = self.spec
        named = {"leader": sp.leader.trajectory, "takeoff": sp.takeoff and sp.takeoff.trajectory,
                 "land": sp.land and sp.land.trajectory}
        return {k: v for k, v in named.items() if v}

    def copy_trajectories(self, log_dir: Path) -> list[str]:
        """Copy the trajectory files next to the log's flight.yaml, under the same relative names,
        so the log folder is complete for `crazyflock analyze`; returns the names it cannot place
        there (outside the flight file's folder). Absolute names need no copy."""
        skipped = []
        for name in sorted(set(self.trajectory_files().values())):
            rel = Path(name)
            if rel.is_absolute() or ".." in rel.parts:
                skipped += [] if rel.is_absolute() else [name]
                continue
            (Path(log_dir) / rel).parent.mkdir(parents=True, exist_ok=True)
            (Path(log_dir) / rel).write_bytes(resolve(self.path.parent, name).read_bytes())
        return skipped

    def log_copy(self) -> str:
        """The flight file's text for the flight log; a header names a `--model` override."""
        text = self.path.read_text()
        if not self.model_override:
            return text
        return (f"# flown with `crazyflock fly --model {self.model_path}`: that model, not the "
                f"model: below\n{text}")

    def params_for(self, i: int) -> dict:
        if self.params is None:
            return {}
        d = self.spec.drones[i]
        return self.params.resolve(d.uri, d.type)

    def faults_for(self, uri: str) -> dict:
        f = dict(self.spec.dry_run.all.given())
        f.update(self.spec.dry_run.drones.get(uri, None).given() if uri in self.spec.dry_run.drones
                 else {})
        return f


def _choreography(spec, trajs: dict):
    """(uploads [(tid, PolyTrajectory)], takeoff Choreo, land Choreo); one id per distinct file,
    so a landing that flies the takeoff file reversed uploads it once."""
    uploads, ids, out = [], {}, []
    for key in ("takeoff", "land"):
        ch = getattr(spec, key)
        if ch is None:
            out.append(None)
            continue
        if ch.trajectory not in ids:
            ids[ch.trajectory] = len(uploads) + 1
            uploads.append((ids[ch.trajectory], trajs[key]))
        out.append(Choreo(Path(ch.trajectory).name, ids[ch.trajectory],
                          trajs[key].duration * ch.timescale, ch.timescale, ch.relative, ch.reverse))
    return uploads, *out


def load_flight(path, *, load_model: bool = True, model=None) -> Flight:
    """Validate a flight file completely. Raises FlightFileError (a UserError) listing every problem.
    `model` (`crazyflock fly --model`): fly this ONNX file instead of the file's `model:`, checked
    the same way; its errors name `--model`."""
    path = Path(path)
    spec = _parse(path)
    chk = Checks(path, spec)
    arena_problems(chk)
    start_problems(chk)
    trajs = trajectory_problems(chk)
    leader_problems(chk)
    control_problems(chk)
    params, param_path = param_file(chk)
    model_path = _model_path(chk, model, load_model)
    if chk.errors:
        raise FlightFileError(chk.errors)
    flight = Flight(path, spec, params, model_path, param_path, trajs)
    flight.model_override = model is not None
    if load_model:
        flight.runner = _policy_runner(flight)
    return flight


def _model_path(chk: Checks, model, load_model: bool) -> Path:
    """The ONNX file to fly: `--model` when given, else the file's `model:` (must exist when it
    is to be loaded)."""
    model_path = resolve(chk.base, chk.spec.model) if model is None else Path(model).expanduser()
    if load_model and not model_path.is_file() and model is None:
        chk.err("model", f"{model_path}: no such file")
    elif load_model and not model_path.is_file():
        chk.errors.append(f"--model: {model_path}: no such file")
    return model_path


def _parse(path: Path) -> FlightFile:
    """The YAML file through the schema: types, ranges, unknown keys."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise FlightFileError([f"{path}: expected a mapping of flight settings, "
                               f"got {type(data).__name__ if data is not None else 'an empty file'}"])
    try:
        return FlightFile.model_validate(data)
    except ValidationError as exc:
        msgs = pydantic_messages(exc, lambda loc: _fields_of(FlightFile, loc))
        raise FlightFileError([f"{path}:{p}: {m}" for p, m in msgs]) from None


def _policy_runner(flight: Flight):
    """The model's PolicyRunner, checked against the flight's rate and comm settings."""
    from crazyflock.policy import PolicyRunner

    c = flight.spec.comm
    try:
        return PolicyRunner.load(flight.model_path, dt=flight.dt, rc=c.range, n_drones=flight.n,
                                 loss=c.loss, latency=c.latency_ticks, seed=c.seed)
    except UserError as exc:
        where = "--model" if flight.model_override else f"{flight.path}:model"
        raise FlightFileError([f"{where}: {line}" for line in str(exc).splitlines()]) from None


def _read_or_raise(path: Path, field: str, name: str):
    """A trajectory of a flight file not checked by load_flight (a flight log's copy)."""
    lines = []
    traj = read_trajectory(path.parent, field, name, lambda f, m: lines.append(f"{path}:{f}: {m}"))
    if traj is None:
        raise FlightFileError(lines)
    return traj
