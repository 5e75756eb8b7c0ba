"""The flight-file schema (pydantic v2) and every check that can be made before a link opens.

`load_flight(path)` reads the YAML with `yaml.safe_load`, validates types, ranges and unknown keys,
then the cross-field rules (duplicate URIs, start positions outside the arena / inside obstacles /
closer than the minimum separation, leader path inside the arena, altitude inside the geofence,
the firmware parameter file and the drone types it must define, the model's dt and Rc against the
control rate and comm range). All problems are collected and raised as one `FlightFileError`,
one `file:field.path: what is wrong` per line.

Units: metres, seconds, m/s in the WORLD frame (the room) unless a field says policy frame.
Relative paths (model, firmware_params) are relative to the flight file's folder.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from crazyflock.errors import UserError
from crazyflock.station.frames import FrameMap
from crazyflock.station.leader import LeaderPath
from crazyflock.station.params import ParamFile, load_param_file, pydantic_messages, read_yaml

URI_RE = re.compile(r"^radio://(\d+)/(\d+)/(250K|1M|2M)/([0-9A-Fa-f]{10})$")
OTHER_URI_RE = re.compile(r"^(udp://[\w.\-]+:\d+|usb://\d+)$")

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = tuple[Finite, Finite]
Vec3 = tuple[Finite, Finite, Finite]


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

    def label(self) -> str:
        if self.name:
            return self.name
        m = URI_RE.match(self.uri)
        return f"cf{m.group(4)[-2:].lower()}" if m else self.uri.rsplit(":", 1)[-1]


class Arena(_Strict):
    """The geofence box (world frame). Any drone leaving it during flight lands the flight."""
    min: Vec3
    max: Vec3


class Obstacle(_Strict):
    center: Vec2
    radius: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)]


class Leader(_Strict):
    start: Vec2
    speed: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=3.0, description="world m/s")]
    waypoints: list[Vec2] = []
    direction: Vec2 = (1.0, 0.0)
    duration_s: Optional[Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=600.0)]] = None


class Control(_Strict):
    rate_hz: Annotated[float, Field(allow_inf_nan=False, ge=10.0, le=500.0)] = 100.0
    setpoint: Literal["velocity", "position"] = "velocity"
    # velocity mode: vz = k (z* - z)
    altitude_gain: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)] = 2.0
    # velocity mode: send v_ref + lead * a, a feed-forward through the drones' velocity response
    # (first-order fit of the firmware-PID response on the mock: ~0.25 s; fit yours from ticks.csv)
    velocity_lead_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.25
    max_position_lead_m: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=2.0)] = 0.3  # position mode
    viz_hz: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)] = 20.0


class Comm(_Strict):
    """Emulated drone-to-drone radio, in the POLICY frame (must match the model's Rc)."""
    range: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)] = 1.0
    loss: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.0
    latency_ticks: Annotated[int, Field(ge=0, le=100)] = 0
    seed: int = 0


class Frame(_Strict):
    """p_world = offset + scale * p_policy (scale: world metres per policy metre)."""
    offset: Vec2 = (0.0, 0.0)
    scale: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)] = 1.0


class Safety(_Strict):
    min_separation_m: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 0.2
    collision_distance_m: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1.0)] = 0.1
    max_speed_mps: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 1.0
    max_accel_mps2: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=30.0)] = 3.0
    min_battery_v: Annotated[float, Field(allow_inf_nan=False, ge=2.8, le=4.3)] = 3.4
    link_timeout_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)] = 0.3
    landing_timeout_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=120.0)] = 8.0
    start_tolerance_m: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 0.3
    max_position_variance: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)] = 0.01
    min_base_stations: Annotated[int, Field(ge=0, le=16)] = 1
    estimator_timeout_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=120.0)] = 15.0
    radio_max_packets_per_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10000.0)] = 800.0
    # a drone whose position estimate is lost: stop its motors where it is (it drops; its last
    # position stays a true obstacle) or land it blind on its drifting estimate
    on_position_lost: Literal["stop", "land"] = "stop"


class Faults(_Strict):
    """Mock-radio fault knobs (crazyflock.radio.FaultConfig). Times are mock seconds."""
    uplink_loss: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]] = None
    downlink_loss: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]] = None
    latency_ms: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1000.0)]] = None
    jitter_ms: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1000.0)]] = None
    link_drop_at_s: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0)]] = None
    lighthouse_dropout_at_s: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0)]] = None
    lighthouse_dropout_s: Optional[Annotated[float, Field(allow_inf_nan=False, gt=0.0)]] = None
    low_battery_at_s: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0)]] = None
    position_noise_m: Optional[Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]] = None

    def given(self) -> dict:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class DryRun(_Strict):
    """Only used with --dry-run: the mock radio's seed, battery and faults (all < drone)."""
    seed: int = 0
    battery_v: Annotated[float, Field(allow_inf_nan=False, ge=3.0, le=4.3)] = 4.1
    all: Faults = Faults()
    drones: dict[str, Faults] = {}


class FlightFile(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    description: str = ""
    simulation_only: bool = False
    drones: Annotated[list[Drone], Field(min_length=1, max_length=64)]
    arena: Arena
    obstacles: list[Obstacle] = []
    leader: Leader
    altitude_m: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)]
    takeoff_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=30.0)] = 2.5
    land_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=30.0)] = 2.5
    hover_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=60.0)] = 2.0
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
                 model_path: Path, param_path: Path | None):
        self.path, self.spec, self.params = path, spec, params
        self.model_path, self.param_path = model_path, param_path
        self.frame = FrameMap(tuple(spec.frame.offset), spec.frame.scale)
        ld = spec.leader
        self.leader = LeaderPath(ld.start, ld.speed, ld.waypoints, ld.direction, ld.duration_s)
        self.uris = [d.uri for d in spec.drones]
        self.labels = [d.label() for d in spec.drones]
        self.starts = np.array([d.start for d in spec.drones], dtype=np.float64)
        self.obstacles = np.array([[*o.center, o.radius] for o in spec.obstacles],
                                  dtype=np.float64).reshape(-1, 3)
        self.dt = 1.0 / spec.control.rate_hz
        self.runner = None   # PolicyRunner loaded during validation (reused by the flight)

    @property
    def n(self) -> int:
        return len(self.spec.drones)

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


def _resolve(base: Path, p: str) -> Path:
    q = Path(p).expanduser()
    return q if q.is_absolute() else Path(os.path.normpath(base / q))


def load_flight(path, *, load_model: bool = True) -> Flight:
    """Validate a flight file completely. Raises FlightFileError (a UserError) listing every problem."""
    path = Path(path)
    f = str(path)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise FlightFileError([f"{f}: expected a mapping of flight settings, "
                               f"got {type(data).__name__ if data is not None else 'an empty file'}"])
    try:
        spec = FlightFile.model_validate(data)
    except ValidationError as exc:
        msgs = pydantic_messages(exc, lambda loc: _fields_of(FlightFile, loc))
        raise FlightFileError([f"{f}:{p}: {m}" for p, m in msgs]) from None

    errors: list[str] = []
    err = lambda field, msg: errors.append(f"{f}:{field}: {msg}")  # noqa: E731
    s = spec.safety
    lo, hi = np.array(spec.arena.min), np.array(spec.arena.max)
    for k, axis in enumerate("xyz"):
        if lo[k] >= hi[k]:
            err("arena", f"min {axis} ({lo[k]:g}) must be below max {axis} ({hi[k]:g})")

    def inside(p):
        return lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]

    arena_txt = f"x [{lo[0]:g}, {hi[0]:g}], y [{lo[1]:g}, {hi[1]:g}]"
    seen_uri, seen_name = {}, {}
    for i, d in enumerate(spec.drones):
        if d.uri in seen_uri:
            err(f"drones[{i}].uri", f"duplicate URI {d.uri} (also drones[{seen_uri[d.uri]}])")
        seen_uri.setdefault(d.uri, i)
        if d.label() in seen_name:
            err(f"drones[{i}].name", f"duplicate name {d.label()!r} (also drones[{seen_name[d.label()]}])")
        seen_name.setdefault(d.label(), i)
        p = d.start
        if not inside(p):
            err(f"drones[{i}].start", f"({p[0]:g}, {p[1]:g}) is outside the arena ({arena_txt})")
        for k, o in enumerate(spec.obstacles):
            dist = math.dist(p, o.center)
            if dist <= o.radius + s.min_separation_m / 2:
                what = "inside" if dist <= o.radius else "too close to"
                err(f"drones[{i}].start", f"({p[0]:g}, {p[1]:g}) is {what} obstacles[{k}] "
                    f"(centre ({o.center[0]:g}, {o.center[1]:g}), radius {o.radius:g}; "
                    f"keep {s.min_separation_m / 2:g} m clear of its edge)")
        for j in range(i):
            dist = math.dist(p, spec.drones[j].start)
            if dist < s.min_separation_m:
                err(f"drones[{i}].start", f"{dist:.3f} m from drones[{j}] "
                    f"(safety.min_separation_m is {s.min_separation_m:g})")
    for k, o in enumerate(spec.obstacles):
        if not inside(o.center):
            err(f"obstacles[{k}].center", f"({o.center[0]:g}, {o.center[1]:g}) is outside the arena "
                f"({arena_txt})")

    ld = spec.leader
    if not ld.waypoints and ld.duration_s is None:
        err("leader", "give waypoints, or a direction with duration_s (the leader must stop)")
    if ld.waypoints and ld.duration_s is not None:
        err("leader.duration_s", "not used with waypoints (the path's length sets the duration)")
    if math.hypot(*ld.direction) < 1e-9:
        err("leader.direction", "must be a non-zero vector")
    if not inside(ld.start):
        err("leader.start", f"({ld.start[0]:g}, {ld.start[1]:g}) is outside the arena ({arena_txt})")
    for k, w in enumerate(ld.waypoints):
        if not inside(w):
            err(f"leader.waypoints[{k}]", f"({w[0]:g}, {w[1]:g}) is outside the arena ({arena_txt})")
    if ld.speed >= s.max_speed_mps:
        err("leader.speed", f"{ld.speed:g} m/s must be below safety.max_speed_mps "
            f"({s.max_speed_mps:g}) or the flock cannot follow")
    if not errors and not ld.waypoints and ld.duration_s is not None:
        end = LeaderPath(ld.start, ld.speed, (), ld.direction, ld.duration_s).points[-1]
        if not inside(end):
            err("leader.duration_s", f"the leader ends at ({end[0]:.2f}, {end[1]:.2f}), outside the "
                f"arena ({arena_txt})")

    if not lo[2] < spec.altitude_m < hi[2]:
        err("altitude_m", f"{spec.altitude_m:g} m is outside the arena's z range "
            f"({lo[2]:g}, {hi[2]:g})")
    per_ms = 1000.0 / spec.control.rate_hz
    if abs(per_ms / 10.0 - round(per_ms / 10.0)) > 1e-6:
        err("control.rate_hz", f"{spec.control.rate_hz:g} Hz: the firmware logs in 10 ms steps, "
            "so the period must be a multiple of 10 ms (100, 50, 25, 20 or 10 Hz)")
    if s.collision_distance_m >= s.min_separation_m:
        err("safety.collision_distance_m", f"{s.collision_distance_m:g} must be below "
            f"safety.min_separation_m ({s.min_separation_m:g})")
    uris = {d.uri for d in spec.drones}
    for uri in spec.dry_run.drones:
        if uri not in uris:
            err(f"dry_run.drones.{uri}", "not one of this flight's drones")

    params = None
    param_path = None
    if spec.firmware_params is not None:
        param_path = _resolve(path.parent, spec.firmware_params)
        if not param_path.is_file():
            err("firmware_params", f"{param_path}: no such file")
        try:
            params = load_param_file(param_path) if param_path.is_file() else None
        except UserError as exc:
            errors.extend(str(exc).splitlines())
        if params is not None:
            for i, d in enumerate(spec.drones):
                if d.type is not None and d.type not in params.types:
                    err(f"drones[{i}].type", f"{d.type!r} is not a type in {param_path} "
                        f"(types: {', '.join(params.types) or 'none'})")
    else:
        for i, d in enumerate(spec.drones):
            if d.type is not None:
                err(f"drones[{i}].type", "a type needs a firmware_params file that defines it")

    model_path = _resolve(path.parent, spec.model)
    if load_model and not model_path.is_file():
        err("model", f"{model_path}: no such file")
    if errors:
        raise FlightFileError(errors)
    flight = Flight(path, spec, params, model_path, param_path)
    if load_model:
        from crazyflock.policy import PolicyRunner
        try:
            flight.runner = PolicyRunner.load(
                model_path, dt=flight.dt, rc=spec.comm.range, n_drones=flight.n,
                loss=spec.comm.loss, latency=spec.comm.latency_ticks, seed=spec.comm.seed)
        except UserError as exc:
            raise FlightFileError([f"{f}:model: {line}" for line in str(exc).splitlines()]) from None
    return flight
