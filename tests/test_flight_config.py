"""Flight-file validation through the CLI: each bad file gives its exact `file:field: what` line,
exit 2, no traceback, and no link opened (validation runs before cflib is even initialised)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from test_fly import PARAMS, SIX, linear_policy  # noqa: E402

from crazyflock.cli import main  # noqa: E402
from crazyflock.station.config import load_flight  # noqa: E402
from crazyflock.station.link import radio_budget  # noqa: E402

pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return linear_policy(tmp_path_factory.mktemp("cfg") / "lin.onnx")


def base(model):
    spec = yaml.safe_load(SIX.read_text())
    spec["model"] = str(model)
    spec["firmware_params"] = str(PARAMS)
    return spec


def write(tmp_path, spec, name="f.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def errors_of(capsys, path):
    code = main(["fly", str(path), "--dry-run", "--check"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, [line.removeprefix("crazyflock fly: error: ") for line in err.splitlines()]


U1, U3 = "radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E703"

CASES = [
    ("unknown top-level key", lambda d: d.update(speeed=1),
     "speeed: unknown key (expected one of: name, description, simulation_only, drones, arena, "
     "obstacles, leader, altitude_m, takeoff_s, land_s, hover_s, takeoff, land, model, control, "
     "comm, frame, safety, firmware_params, dry_run)"),
    ("unknown nested key", lambda d: d["safety"].update(max_sped=1),
     "safety.max_sped: unknown key (expected one of: min_separation_m, collision_distance_m, "
     "max_speed_mps, max_accel_mps2, min_battery_v, link_timeout_s, landing_timeout_s, "
     "start_tolerance_m, max_position_variance, min_base_stations, estimator_timeout_s, "
     "radio_max_packets_per_s, max_link_delay_ms, on_position_lost, separation_apart_s, separation_apart_m, "
     "separation_horizon_s)"),
    ("missing key", lambda d: d.pop("leader"), "leader: required key is missing"),
    ("wrong type", lambda d: d["control"].update(rate_hz="fast"),
     "control.rate_hz: Input should be a valid number (got 'fast')"),
    ("a boolean for a number", lambda d: d.update(altitude_m=True),
     "altitude_m: Input should be a valid number (got True)"),
    ("a boolean for a whole number", lambda d: d["comm"].update(latency_ticks=True),
     "comm.latency_ticks: Input should be a valid integer (got True)"),
    ("a quoted number", lambda d: d.update(land_s="2.5"),
     "land_s: Input should be a valid number (got '2.5')"),
    ("a number for a boolean", lambda d: d.update(simulation_only=1),
     "simulation_only: Input should be a valid boolean (got 1)"),
    ("a negative separation horizon", lambda d: d.setdefault("safety", {}).update(separation_horizon_s=-0.1),
     "safety.separation_horizon_s: Input should be greater than or equal to 0 (got -0.1)"),
    ("negative comm seed", lambda d: d["comm"].update(seed=-1),
     "comm.seed: Input should be greater than or equal to 0 (got -1)"),
    ("negative dry-run seed", lambda d: d["dry_run"].update(seed=-3),
     "dry_run.seed: Input should be greater than or equal to 0 (got -3)"),
    ("seed past 32 bits", lambda d: d["dry_run"].update(seed=2**40),
     f"dry_run.seed: Input should be less than or equal to {2**32 - 1} (got {2**40})"),
    ("a fractional seed", lambda d: d["comm"].update(seed=1.5),
     "comm.seed: Input should be a valid integer (got 1.5)"),
    ("an arena of 1e300 m", lambda d: d["arena"].update(min=[-1e300, -1e300, 0.0]),
     "arena.min[0]: Input should be greater than or equal to -100 (got -1e+300)"),
    ("a frame offset far away", lambda d: d["frame"].update(offset=[0.0, 1e6]),
     "frame.offset[1]: Input should be less than or equal to 100 (got 1000000.0)"),
    ("landing longer than its timeout", lambda d: d.update(land_s=20.0),
     "safety.landing_timeout_s: 8 s is too short for the landing it guards: land_s (20 s) + 2 s "
     "to confirm the drones down = 22 s at least"),
    ("a one-second landing timeout", lambda d: d["safety"].update(landing_timeout_s=1.0),
     "safety.landing_timeout_s: 1 s is too short for the landing it guards: land_s (2.5 s) + 2 s "
     "to confirm the drones down = 4.5 s at least"),
    ("out of range", lambda d: d["safety"].update(min_battery_v=5.0),
     "safety.min_battery_v: Input should be less than or equal to 4.3 (got 5.0)"),
    ("bad enum", lambda d: d["control"].update(setpoint="thrust"),
     "control.setpoint: Input should be 'velocity' or 'position'"),
    ("too few numbers", lambda d: d["drones"][1].update(start=[-1.8]),
     "drones[1].start: too few values"),
    ("non-finite", lambda d: d["obstacles"][0].update(radius=float("nan")),
     "obstacles[0].radius: Input should be a finite number"),
    ("bad uri", lambda d: d["drones"][2].update(uri="radio://0/80/2M/XYZ"),
     "drones[2].uri: 'radio://0/80/2M/XYZ' is not a Crazyflie URI (radio://<dongle>/<channel>/"
     "<250K|1M|2M>/<10 hex digits>, udp://host:port or usb://n)"),
    ("bad channel", lambda d: d["drones"][2].update(uri="radio://0/180/2M/E7E7E7E703"),
     "drones[2].uri: radio channel 180 is outside 0..125"),
    ("duplicate uri", lambda d: d["drones"][2].update(uri=U1, name="third"),
     f"drones[2].uri: duplicate URI {U1} (also drones[0])"),
    ("start outside arena", lambda d: d["drones"][2].update(start=[3.0, 0.0]),
     "drones[2].start: (3, 0) is outside the arena (x [-2.5, 2.5], y [-2.5, 2.5])"),
    ("start inside obstacle", lambda d: d["drones"][1].update(start=[0.0, 0.1]),
     "drones[1].start: (0, 0.1) is inside obstacles[0] (centre (0, 0), radius 0.3; keep 0.075 m "
     "clear of its edge)"),
    ("starts too close", lambda d: d["drones"][1].update(start=[-1.8, -0.25]),
     "drones[1].start: 0.050 m from drones[0] (safety.min_separation_m is 0.15)"),
    ("altitude above the fence", lambda d: d.update(altitude_m=2.0),
     "altitude_m: 2 m is outside the arena's z range (0, 1.6)"),
    ("leader outside", lambda d: d["leader"].update(waypoints=[[3.0, 0.0]]),
     "leader.waypoints[0]: (3, 0) is outside the arena (x [-2.5, 2.5], y [-2.5, 2.5])"),
    ("leader too fast", lambda d: d["leader"].update(speed=0.9),
     "leader.speed: 0.9 m/s must be below safety.max_speed_mps (0.8) or the flock cannot follow"),
    ("endless leader", lambda d: d["leader"].update(waypoints=[]),
     "leader: give waypoints, or a direction with duration_s (the leader must stop)"),
    ("rate not a log period", lambda d: d["control"].update(rate_hz=60),
     "control.rate_hz: 60 Hz: the firmware logs in 10 ms steps, so the period must be a multiple "
     "of 10 ms (100, 50, 25, 20 or 10 Hz)"),
    ("unknown drone type", lambda d: d["drones"][0].update(type="cf21bl"),
     f"drones[0].type: 'cf21bl' is not a type in {PARAMS} (types: cf21_lighthouse)"),
    ("fault for a stranger", lambda d: d["dry_run"]["drones"].update(
        {"radio://0/80/2M/E7E7E7E799": {"uplink_loss": 0.1}}),
     "dry_run.drones.radio://0/80/2M/E7E7E7E799: not one of this flight's drones"),
    ("negative airtime", lambda d: d["dry_run"].update(crazyradio_tps=-1),
     "dry_run.crazyradio_tps: Input should be greater than or equal to 0 (got -1)"),
    ("a quoted airtime", lambda d: d["dry_run"].update(crazyradio_tps="500"),
     "dry_run.crazyradio_tps: Input should be a valid number (got '500')"),
    ("airtime without a bound", lambda d: d["dry_run"].update(crazyradio_tps=float("inf")),
     "dry_run.crazyradio_tps: Input should be a finite number"),
    ("unknown dry-run key", lambda d: d["dry_run"].update(crazyradio=500),
     "dry_run.crazyradio: unknown key (expected one of: seed, battery_v, crazyradio_tps, all, drones)"),
    ("unknown fault", lambda d: d["dry_run"]["all"].update(uplink_los=0.1),
     "dry_run.all.uplink_los: unknown key (expected one of: uplink_loss, downlink_loss, "
     "latency_ms, jitter_ms, latency_at_s, link_drop_at_s, lighthouse_dropout_at_s, lighthouse_dropout_s, "
     "low_battery_at_s, position_noise_m)"),
]


@pytest.mark.parametrize("what,mutate,expected", CASES, ids=[c[0] for c in CASES])
def test_invalid_flight_file(capsys, tmp_path, model, what, mutate, expected):
    spec = base(model)
    mutate(spec)
    path = write(tmp_path, spec)
    code, lines = errors_of(capsys, path)
    assert code == 2
    assert f"{path}:{expected}" in lines, lines


def test_every_problem_is_reported_at_once(capsys, tmp_path, model):
    spec = base(model)
    spec["drones"][2]["start"] = [3.0, 0.0]
    spec["drones"][3]["uri"] = U3
    path = write(tmp_path, spec)
    code, lines = errors_of(capsys, path)
    assert code == 2 and len(lines) >= 2
    assert any("drones[2].start" in line for line in lines)
    assert any("drones[3].uri: duplicate URI" in line for line in lines)


def test_model_dt_and_rc_mismatch(capsys, tmp_path, model):
    spec = base(model)
    spec["control"]["rate_hz"] = 50
    code, lines = errors_of(capsys, write(tmp_path, spec, "dt.yaml"))
    assert code == 2
    assert lines == [f"{tmp_path / 'dt.yaml'}:model: {model}:metadata.dt: the policy was trained "
                     "for dt = 0.01 s, this run uses 0.02 s"]
    spec = base(model)
    spec["comm"]["range"] = 2.0
    code, lines = errors_of(capsys, write(tmp_path, spec, "rc.yaml"))
    assert lines == [f"{tmp_path / 'rc.yaml'}:model: {model}:metadata.rc: the policy was trained "
                     "for rc = 1 m, this run uses 2 m"]


def test_missing_model_and_param_files(capsys, tmp_path, model):
    spec = base(model)
    spec["model"] = "nope.onnx"
    spec["firmware_params"] = "nope.yaml"
    path = write(tmp_path, spec)
    code, lines = errors_of(capsys, path)
    assert code == 2
    assert f"{path}:firmware_params: {tmp_path / 'nope.yaml'}: no such file" in lines
    assert f"{path}:model: {tmp_path / 'nope.onnx'}: no such file" in lines


@pytest.mark.parametrize("text,expected,problem", [
    ("name: [unclosed\n", ":2:1: YAML syntax error: ", "expected ',' or ']'"),   # LibYAML: "did
    ("- just\n- a list\n", ": expected a mapping of flight settings, got list", ""),  # not find"
    ("", ": expected a mapping of flight settings, got an empty file", ""),
])
def test_not_a_flight_file(capsys, tmp_path, text, expected, problem):
    p = tmp_path / "x.yaml"
    p.write_text(text)
    code, lines = errors_of(capsys, p)
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"{p}{expected}"), lines
    assert problem in lines[0]


def test_yaml_tags_are_not_executed(capsys, tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("name: !!python/object/apply:os.system ['echo pwned']\n")
    code, lines = errors_of(capsys, p)
    assert code == 2 and "YAML error" in lines[0] and "python/object/apply" in lines[0]


def yaml_text(model) -> str:
    return yaml.safe_dump(base(model), sort_keys=False)


@pytest.mark.parametrize("what, make, expected", [
    ("duplicate key", lambda t: t + "altitude_m: 1.0\n",
     "YAML error: duplicate key 'altitude_m' (first given on line"),
    ("50,000 nested brackets", lambda t: "name: " + "[" * 50_000 + "]" * 50_000 + "\n" + t,
     "nested more than 32 levels deep"),
    ("an alias bomb in name", lambda t: "\n".join(
        ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
        + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)])
        + "\nname: *a9\n", "YAML nodes once aliases are expanded"),
    ("a binary file", lambda t: "\0\x01\x02" * 100, "not a text file (a NUL byte at offset 0)"),
])
def test_yaml_limits_before_parsing(capsys, tmp_path, model, what, make, expected):
    """One line naming the file (and where), exit 2: no MemoryError, no RecursionError."""
    p = tmp_path / "x.yaml"
    p.write_text(make(yaml_text(model)))
    code, lines = errors_of(capsys, p)
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"{p}:") and expected in lines[0], lines


def test_check_warns_of_a_crazyradio_over_its_budget(capsys, tmp_path, model):
    """`--check` passes a file whose six drones share one Crazyradio (valid: only a warning, a
    faster dongle may carry it) and prints the warning the flight prints before it connects; the
    shipped split (three per radio) gets none."""
    spec = base(model)
    assert main(["fly", str(write(tmp_path, spec)), "--dry-run", "--check"]) == 0
    assert "warning" not in capsys.readouterr().out
    for d in spec["drones"]:
        d["uri"] = "radio://0/80/2M/" + d["uri"].rsplit("/", 1)[1]
    path = write(tmp_path, spec, "one.yaml")
    assert main(["fly", str(path), "--dry-run", "--check"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1] == (f"{path}: warning: Crazyradio 0: 6 drones, about 660 packets/s, above "
                      "safety.radio_max_packets_per_s 500: expect late or lost packets; split the drones "
                      "over more Crazyradios"), out


def test_missing_flight_file(capsys, tmp_path):
    code, lines = errors_of(capsys, tmp_path / "none.yaml")
    assert code == 2 and lines == [f"{tmp_path / 'none.yaml'}: no such file"]


@pytest.mark.parametrize("name", ["six_obstacle", "hover_check", "swarm20_sim", "six_choreo"])
def test_shipped_flights_are_valid(name):
    fl = load_flight(SIX.parent / f"{name}.yaml", load_model=False)
    assert fl.n == {"six_obstacle": 6, "hover_check": 1, "swarm20_sim": 20, "six_choreo": 6}[name]
    assert fl.leader.duration() > 0
    # each Crazyradio within the station's budget (so within the dry run's airtime, both 500 /s):
    # at most 4 drones at 100 Hz on a dongle, one channel per dongle
    assert fl.spec.dry_run.crazyradio_tps == fl.spec.safety.radio_max_packets_per_s == 500.0
    for r in radio_budget(fl.uris, fl.spec.control.rate_hz):
        assert r["packets_per_s"] <= fl.spec.safety.radio_max_packets_per_s, (name, r)
        assert len(r["channels"]) == 1, (name, r)


def test_frame_mapping_scales_positions_velocities_and_obstacles(tmp_path, model):
    import numpy as np

    spec = base(model)
    spec["frame"] = {"offset": [1.0, -0.5], "scale": 0.5}
    fl = load_flight(write(tmp_path, spec), load_model=False)
    fm = fl.frame
    assert np.allclose(fm.pos_to_policy([1.5, 0.0]), [1.0, 1.0])
    assert np.allclose(fm.pos_to_world(fm.pos_to_policy([0.3, 0.7])), [0.3, 0.7])
    assert np.allclose(fm.vec_to_policy([0.5, 0.0]), [1.0, 0.0])     # 0.5 m/s world = 1 m/s policy
    assert np.allclose(fm.vec_to_world([2.0, 0.0]), [1.0, 0.0])      # accelerations scale too
    assert np.allclose(fm.obstacles_to_policy([[1.0, -0.5, 0.3]]), [[0.0, 0.0, 0.6]])
