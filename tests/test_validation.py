"""Issue 20 item 7 through the CLI: a model's metadata and shape checked at load, `fly --model`,
`sim` and `sitl` arguments bounded, drone names from the flight file. Each bad input: one line
naming the file or flag, the field and the problem, exit 2, no traceback."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from test_fly import PARAMS, SIX, fly_here, linear_policy, rows, test_flight  # noqa: E402, F401

from crazyflock.cli import main  # noqa: E402
from crazyflock.station.config import load_flight  # noqa: E402

onnx = pytest.importorskip("onnx")
from onnx import helper, numpy_helper  # noqa: E402


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    return {"ok": linear_policy(d / "lin.onnx"),
            "dt_nan": linear_policy(d / "dt_nan.onnx", dt=float("nan")),
            "rc_inf": linear_policy(d / "rc_inf.onnx", rc=float("inf")),
            "dt_02": linear_policy(d / "dt_02.onnx", dt=0.02),
            "fits_3": _wrap_u(linear_policy(d / "fits_3.onnx"), "Reshape", [3, 2]),
            "nan_out": _wrap_u(linear_policy(d / "nan_out.onnx"), "Sqrt")}


def _wrap_u(path: Path, op: str, shape=None) -> Path:
    """The graph's `u` passed through one more node: Reshape to a fixed `shape` (the graph then
    runs only for shape[0] drones, the 3 of the load-time smoke test; the shape is made from the
    input data, times 0, so that no shape inference sees it) or Sqrt (finite at the smoke
    test's zero input, NaN for any negative output)."""
    model = onnx.load(str(path))
    g = model.graph
    for node in g.node:
        node.output[:] = ["u_pre" if o == "u" else o for o in node.output]
    inputs = ["u_pre"]
    if shape is not None:
        g.initializer.extend([numpy_helper.from_array(np.array(shape, np.int64), "u_shape0"),
                              numpy_helper.from_array(np.array(0.0, np.float32), "zero")])
        g.node.extend([helper.make_node("ReduceSum", ["inbox_mask"], ["m_all"], keepdims=0),
                       helper.make_node("Mul", ["m_all", "zero"], ["m_zero"]),
                       helper.make_node("Cast", ["m_zero"], ["m_int"], to=onnx.TensorProto.INT64),
                       helper.make_node("Add", ["u_shape0", "m_int"], ["u_shape"])])
        inputs.append("u_shape")
    g.node.append(helper.make_node(op, inputs, ["u"]))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def flight_file(tmp_path, model, name="f.yaml", **over) -> Path:
    spec = yaml.safe_load(SIX.read_text())
    spec.update(model=str(model), firmware_params=str(PARAMS), **over)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def one_line(code, err, prefix: str, *words):
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert prefix in err, err
    for w in words:
        assert w in err, err


# ------------------------------------------------------------------ the model, at load
@pytest.mark.parametrize("key, value, field", [
    ("dt_nan", "'nan'", "metadata.dt: expected a finite float in (0, 10]"),
    ("rc_inf", "'inf'", "metadata.rc: expected a finite float in (0, 1000]"),
])
def test_non_finite_model_metadata_is_refused(cli_here, tmp_path, models, key, value, field):
    path = flight_file(tmp_path, models[key])
    code, err = cli_here("fly", path, "--dry-run", "--check")
    one_line(code, err, f"{path}:model: {models[key]}:{field}", f"got {value}")
    code, err = cli_here("sim", "--controller", models[key], "--n", 4, "--trials", 1, "--steps", 3,
                         "--no-progress")
    one_line(code, err, f"{models[key]}:{field}")


def test_model_that_fits_only_some_drone_counts(cli_here, tmp_path, models):
    """The smoke test's 3 drones pass; six_obstacle's 6 (and 1..5, as drones drop out) fail."""
    path = flight_file(tmp_path, models["fits_3"])
    code, err = cli_here("fly", path, "--dry-run", "--check")
    one_line(code, err, f"{path}:model: {models['fits_3']}: the graph fails for ",
             "drones", "this flight needs it to run for 1..6")


def test_fly_model_overrides_the_flight_files_model(cli_here, tmp_path, models, capsys):
    path = flight_file(tmp_path, tmp_path / "absent.onnx")
    code, err = cli_here("fly", path, "--dry-run", "--check")
    one_line(code, err, f"{path}:model: {tmp_path / 'absent.onnx'}: no such file")
    assert main(["fly", str(path), "--dry-run", "--check", "--model", str(models["ok"])]) == 0
    assert f"model {models['ok']})" in capsys.readouterr().out
    flight = load_flight(path, model=models["ok"])
    assert flight.model_path == models["ok"] and flight.runner is not None
    assert flight.log_copy().startswith(f"# flown with `crazyflock fly --model {models['ok']}`")
    assert flight.log_copy().endswith(path.read_text())
    code, err = cli_here("fly", path, "--dry-run", "--check", "--model", tmp_path / "nope.onnx")
    one_line(code, err, f"--model: {tmp_path / 'nope.onnx'}: no such file")
    code, err = cli_here("fly", path, "--dry-run", "--check", "--model", models["dt_02"])
    one_line(code, err, f"--model: {models['dt_02']}:metadata.dt: the policy was trained for "
             "dt = 0.02 s, this run uses 0.01 s")
    code, err = cli_here("fly", path, "--dry-run", "--check", "--model", models["fits_3"])
    one_line(code, err, f"--model: {models['fits_3']}: the graph fails for ")


# ------------------------------------------------------------------ sim
@pytest.mark.parametrize("args, words", [
    (["--seed", "-1"], ["--seed: a seed is a whole number in 0..4294967295, got -1"]),
    (["--seed", str(2**40)], ["--seed: a seed is a whole number in 0..4294967295"]),
    (["--trials", "1000000000"], ["--trials: episodes in 1..10000, got 1000000000"]),
    (["--trials", "1e9"], ["argument --trials: invalid int value: '1e9'"]),
    (["--n", "100000"], ["--n: robots per swarm in 2..1000, got 100000"]),
    (["--n", "1000", "--trials", "100"], ["--trials: 100 episodes of 1000 robots hold "
                                          "100,000,000 robot pairs per step; at most 20,000,000"]),
    (["--steps", "10000000"], ["--steps: ticks per episode in 1..100000"]),
    (["--latency", "1000"], ["--latency: ticks in 0..100, got 1000"]),
    (["--loss", "nan"], ["--loss: a probability in [0, 1), got nan"]),
])
def test_sim_arguments_are_bounded(cli_here, args, words):
    code, err = cli_here("sim", "--no-progress", *args)
    assert code == 2 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_sim_with_a_nan_output_model(cli_here, models):
    code, err = cli_here("sim", "--controller", models["nan_out"], "--n", 4, "--trials", 2,
                         "--steps", 20, "--no-progress")
    one_line(code, err, f"{models['nan_out']}: the policy's output u is not finite at tick 0",
             "cannot be simulated or flown")


# ------------------------------------------------------------------ sitl
@pytest.mark.parametrize("content, words", [
    (b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)), ["not a text file (a NUL byte at offset 7)"]),
    (b"drones: " + b"[" * 50_000 + b"]" * 50_000, ["nested more than 32 levels deep"]),
    (b"drones:\n  - {uri: radio://0/80/2M/E7E7E7E701, start: [1.0e300, 0]}\n",
     ["drones[0].start[0]: expected a finite number in [-100, 100], got 1e+300"]),
    (b"drones:\n  - {uri: radio://0/80/2M/E7E7E7E701, start: [true, 0]}\n",
     ["drones[0].start[0]: expected a finite number", "got True"]),
    (b"drones:\n  - {uri: a, start: [0, 0]}\n  - {uri: b, start: [1, 0], uri: c}\n",
     ["duplicate key 'uri'"]),
])
def test_sitl_flight_file_is_read_safely(cli_here, tmp_path, content, words):
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    code, err = cli_here("sitl", path)
    one_line(code, err, str(path), *words)


@pytest.mark.parametrize("args, words", [
    (["--seed", "-1"], ["--seed: a seed is a whole number in 0..4294967295, got -1"]),
    (["--spacing", "nan"], ["--spacing: expected a finite number in (0, 1]"]),
    (["--spacing", "1e300"], ["--spacing: expected a finite number in (0, 1]"]),
    (["--duration", "inf"], ["--duration: expected a finite number"]),
    (["--n", "100000"], ["--n: must be between 1 and 100, got 100000"]),
])
def test_sitl_arguments_are_bounded(cli_here, args, words):
    code, err = cli_here("sitl", *args)
    one_line(code, err, words[0].split(":")[0], *words)


# ------------------------------------------------------------------ drone names
def test_drone_names_follow_the_flight_files_order(tmp_path, models):
    """cf01, cf02, ... by position in drones: (or the drone's name:), whatever the address."""
    spec = yaml.safe_load(SIX.read_text())
    addresses = ["E7E7E7E7A0", "E7E7E7E710", "E7E7E7E701", "E7E7E7E7FF", "E7E7E7E705", "E7E7E7E702"]
    for d, a in zip(spec["drones"], addresses):
        d["uri"] = f"{d['uri'].rsplit('/', 1)[0]}/{a}"     # the same Crazyradio, another address
    spec["drones"][3]["name"] = "left_wing"
    p = flight_file(tmp_path, models["ok"], drones=spec["drones"])
    flight = load_flight(p, load_model=False)
    assert flight.labels == ["cf01", "cf02", "cf03", "left_wing", "cf05", "cf06"]
    spec["drones"][0]["name"] = "cf02"              # the name drones[1] has by its order
    code = main(["fly", str(flight_file(tmp_path, models["ok"], "dup.yaml", drones=spec["drones"])),
                 "--dry-run", "--check"])
    assert code == 2


def test_a_dry_run_prints_and_logs_the_names(tmp_path, models, fly_here):  # noqa: F811
    """Addresses out of order, one drone named, that drone's link dropped mid-flight: ticks.csv,
    the events and the summary say cf01.. / left_wing, never a bare radio address."""
    addresses = ["E7E7E7E7A0", "E7E7E7E710", "E7E7E7E701", "E7E7E7E7FF", "E7E7E7E705", "E7E7E7E702"]
    spec = yaml.safe_load(SIX.read_text())
    drones = [dict(d, uri=f"{d['uri'].rsplit('/', 1)[0]}/{a}") for d, a in zip(spec["drones"], addresses)]
    drones[3]["name"] = "left_wing"
    lost = drones[3]["uri"]
    path = test_flight(tmp_path, models["ok"], name="names", drones=drones,
                       dry_run={"drones": {lost: {"link_drop_at_s": 12.5}}})
    log = tmp_path / "log"
    r = fly_here([path, "--dry-run", "--no-rerun-save", "--log-dir", log], tmp_path / "toc")
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    names = ["cf01", "cf02", "cf03", "left_wing", "cf05", "cf06"]
    assert {row["drone"] for row in rows(log)} == set(names)
    s = yaml.safe_load((log / "summary.json").read_text())
    assert s["dropped_drones"] == ["left_wing"]
    assert any(e["text"].startswith(f"left_wing ({lost}): link lost") for e in s["events"])
    assert not any(e["text"].startswith("radio://") for e in s["events"])


def test_parameter_file_goes_through_the_same_reader(cli_here, tmp_path, models):
    params = tmp_path / "p.yaml"
    params.write_text("all:\n  stabilizer.estimator: 2\n  stabilizer.estimator: 3\n")
    path = flight_file(tmp_path, models["ok"])
    spec = yaml.safe_load(path.read_text())
    spec["firmware_params"] = str(params)
    for d in spec["drones"]:
        d.pop("type", None)
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    code, err = cli_here("fly", path, "--dry-run", "--check")
    one_line(code, err, f"{params}:3:3: YAML error: duplicate key 'stabilizer.estimator' "
             "(first given on line 2)")
