"""`crazyflock export` and the exported policy against the torch model it came from.

Uses a randomly initialised STGNN L3 saved as a model folder in tmp (no training, no shipped
files needed); the last tests check the shipped models/stgnn_l3.onnx when it exists.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from crazyflock.cli import main  # noqa: E402
from crazyflock.learn import checkpoint, models  # noqa: E402
from crazyflock.learn.export import trajectory_parity  # noqa: E402
from crazyflock.policy import FORMAT, OBS_SPEC, PolicyRunner, load_session  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models"


def _random_folder(path, kind="stgnn", L=3, seed=0):
    torch.manual_seed(seed)
    model = models.build(kind, L)
    checkpoint.save(path, model, {"dt": 0.01, "rc": 1.0, "note": "random init, for tests"})
    return path


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    folder = _random_folder(root / "stgnn_l3")
    out = root / "stgnn_l3.onnx"
    assert main(["export", str(folder), "--out", str(out)]) == 0
    return folder, out


def test_export_writes_a_checked_onnx_with_metadata(exported, capsys):
    folder, out = exported
    model = onnx.load(str(out))
    onnx.checker.check_model(model, full_check=True)
    props = {p.key: p.value for p in model.metadata_props}
    assert props["format"] == FORMAT and props["kind"] == "stgnn" and props["L"] == "3"
    assert float(props["dt"]) == 0.01 and float(props["rc"]) == 1.0
    assert props["observation_spec"] == OBS_SPEC
    assert props["inputs"] == "obs,memory,inbox,inbox_mask"
    assert props["outputs"] == "u,message,memory_out"
    assert (props["message_dim"], props["memory_dim"]) == ("24", "258")
    assert json.loads(props["source"])["note"] == "random init, for tests"
    dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]
            for i in model.graph.input}
    assert dims["obs"] == ["drones", 18] and dims["inbox"] == ["drones", "neighbours", 24]


def test_parity_per_drone_onnx_vs_torch_batched_on_expert_flight(exported):
    """N = 20 recorded expert flight, loss 0: ONNX through the runner (radio + observe + one
    call per tick) equals the torch batched training form (forward_window) within 1e-4."""
    folder, out = exported
    model, _ = checkpoint.load(folder)
    r = trajectory_parity(model, out, n=20, ticks=120)
    print("parity:", r)
    assert r["u_rms"] > 1e-2                       # comparing real commands, not zeros
    assert r["max_abs_err_trajectory"] <= 1e-4


def _chain_roll(runner, n, ticks, bump=None):
    """Drones on a line 0.9 m apart (each hears only its two neighbours), fixed positions;
    bump = (drone, from_tick): that drone's velocity changes from that tick on."""
    p = np.stack([0.9 * np.arange(n), np.zeros(n)], 1)
    runner.reset()
    out = []
    for t in range(ticks):
        v = np.zeros((n, 2))
        v[:, 0] = 0.3
        if bump is not None and t >= bump[1]:
            v[bump[0]] += (0.7, -0.4)
        out.append(runner.step(p, v, np.array([3.0, 0.5]), np.array([1.0, 0.0]), np.zeros((0, 3))))
    return np.array(out)


@pytest.mark.parametrize("which", ["random", "shipped"])
def test_information_flow_cone_on_the_exported_model(exported, which):
    """u_0 sees drone h (h hops away) only after h-1 ticks (1 hop by sensing in X, then one
    radio hop per tick), and never if h > L + 1: bit-identical outputs otherwise."""
    out = exported[1] if which == "random" else _shipped("stgnn_l3")[1]
    n, ticks = 8, 12
    r = PolicyRunner.load(out, dt=0.01, rc=1.0, n_drones=n)
    assert r.metadata["L"] == 3
    base = _chain_roll(r, n, ticks)
    for h, t0 in ((2, 3), (3, 3), (4, 2)):
        pert = _chain_roll(r, n, ticks, bump=(h, t0))
        arrive = t0 + h - 1
        assert np.array_equal(base[:arrive, 0], pert[:arrive, 0]), h
        assert not np.array_equal(base[arrive:, 0], pert[arrive:, 0]), h
    for h in (5, 6, 7):                             # outside the L = 3 cone: never
        pert = _chain_roll(r, n, ticks, bump=(h, 0))
        assert np.array_equal(base[:, 0], pert[:, 0]), h
        assert not np.array_equal(base[:, h], pert[:, h])


def _sim(controller, tmp_path, tag, extra=()):
    out = tmp_path / f"{tag}.json"
    assert main(["sim", "--controller", str(controller), "--n", "20", "--trials", "3",
                 "--steps", "60", "--seed", "3", "--no-progress", "--json", str(out),
                 *extra]) == 0
    return json.loads(out.read_text())


def test_sim_same_metrics_through_torch_folder_and_onnx(exported, tmp_path, capsys):
    folder, out = exported
    a, b = _sim(folder, tmp_path, "torch", ("--backend", "torch")), _sim(out, tmp_path, "onnx")
    assert a["completion_rate"] == b["completion_rate"]
    assert a["mae"]["mean"] is not None
    assert abs(a["mae"]["mean"] - b["mae"]["mean"]) <= 1e-3


def test_runtime_does_not_import_torch(exported):
    _, out = exported
    code = ("import sys, numpy as np\n"
            "from crazyflock.policy import PolicyRunner\n"
            f"r = PolicyRunner.load({str(out)!r}, dt=0.01, rc=1.0, n_drones=4)\n"
            "p = np.array([[0, 0], [0.5, 0], [1, 0], [1.5, 0.]])\n"
            "for _ in range(3): u = r.step(p, 0 * p, p[0], p[0], np.zeros((0, 3)))\n"
            "assert u.shape == (4, 2) and 'torch' not in sys.modules, sorted(sys.modules)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


def _cli_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_export_bad_input(capsys, tmp_path):
    assert "no such model folder" in _cli_error(capsys, ["export", str(tmp_path / "none")])
    (tmp_path / "empty").mkdir()
    assert "metadata.json" in _cli_error(capsys, ["export", str(tmp_path / "empty")])
    folder = _random_folder(tmp_path / "m")
    err = _cli_error(capsys, ["export", str(folder), "--out", str(tmp_path / "m.txt")])
    assert "expected a file name ending in .onnx" in err
    assert "not both" in _cli_error(capsys, ["export", str(folder), "--all", str(tmp_path)])
    torch.save({"weights": [1, 2]}, folder / "weights.pt")       # not a plain state_dict
    err = _cli_error(capsys, ["export", str(folder), "--out", str(tmp_path / "m.onnx")])
    assert "weights.pt" in err and "state_dict" in err
    assert not (tmp_path / "m.onnx").exists()


def test_export_that_fails_its_checks_leaves_the_old_file(exported, capsys, monkeypatch):
    """The gate, not the tracer, is under test: torch.onnx.export hands back the graph the
    fixture exported from this very folder (a dynamo export costs ~8 s; the fixture and
    test_export_every_kind run real ones), marked so that a file written anyway would differ;
    the checks that follow it are the real ones."""
    folder, out = exported
    before = out.read_bytes()
    traced = []

    def same_graph(*args, **kwargs):
        traced.append(kwargs.get("dynamo"))
        proto = onnx.load(str(out))
        proto.doc_string = "traced again"
        return type("Program", (), {"model_proto": proto})()

    monkeypatch.setattr(torch.onnx, "export", same_graph)
    err = _cli_error(capsys, ["export", str(folder), "--out", str(out), "--tolerance", "1e-12"])
    assert traced == [True]
    assert str(out) in err and "not written" in err and "1e-12" in err
    assert out.read_bytes() == before and not out.with_name(out.name + ".partial").exists()


@pytest.mark.slow
@pytest.mark.parametrize("kind, L", [("dgnn", 3), ("tgnn", 3), ("stgnn", 1)])
def test_export_every_kind(tmp_path, capsys, kind, L):
    """`--all` exports each folder (a broken one is reported, the others still exported); the
    export itself gates on both parity checks."""
    _random_folder(tmp_path / f"{kind}_l{L}", kind, L)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "metadata.json").write_text("{not json")
    assert main(["export", "--all", str(tmp_path), "--json"]) == 2
    out, err = capsys.readouterr()
    assert "broken/metadata.json: not valid JSON" in err and "1 of 2 models not exported" in err
    report = json.loads(out.strip().splitlines()[-1])
    assert report["kind"] == kind and report["max_abs_err_trajectory"] <= 1e-4
    r = PolicyRunner.load(tmp_path / f"{kind}_l{L}.onnx", dt=0.01, rc=1.0, n_drones=5)
    assert r.metadata["L"] == L


# ---- the shipped models ---------------------------------------------------------------

def _shipped(name):
    """The shipped folder and its .onnx; fails (does not skip) if the .onnx is stale."""
    folder, out = SHIPPED / name, SHIPPED / f"{name}.onnx"
    if not (folder / "weights.pt").is_file() or not out.is_file():
        pytest.skip(f"{name} not shipped yet")
    meta = json.loads((folder / "metadata.json").read_text())
    src = load_session(out)[1].get("source")
    assert src == json.loads(json.dumps(meta, sort_keys=True, default=str)), (
        f"{out} was not exported from the current {folder}: run "
        f"`crazyflock export --all {folder.parent.relative_to(ROOT)}`")
    return folder, out


def test_shipped_stgnn_l3_onnx_is_the_shipped_weights(capsys):
    folder, out = _shipped("stgnn_l3")          # checks the .onnx carries this folder's metadata
    model, meta = checkpoint.load(folder)
    PolicyRunner.load(out, dt=meta["dt"], rc=meta["rc"], n_drones=20)
    p = trajectory_parity(model, out, n=20, ticks=100)
    print("shipped parity:", p)
    assert p["max_abs_err_trajectory"] <= 1e-4


@pytest.mark.slow
def test_shipped_stgnn_l3_sim_parity(tmp_path, capsys):
    """N = 20, 20 trials, same seed, 150 ticks: the horizon over which float32 rounding has not
    yet been amplified by the closed loop (tests/test_onnx_closed_loop.py shows the growth)."""
    folder, out = _shipped("stgnn_l3")
    extra = ("--trials", "20", "--steps", "150", "--seed", "0")
    a = _sim(folder, tmp_path, "torch", (*extra, "--backend", "torch"))
    b = _sim(out, tmp_path, "onnx", extra)
    assert a["completion_rate"] == b["completion_rate"]
    assert abs(a["mae"]["mean"] - b["mae"]["mean"]) <= 1e-3


def test_lossy_radio_same_through_torch_and_onnx(exported):
    """With loss 0.3 and latency 1 the deployed ONNX path and the torch controller draw the same
    seeded losses and fly the same episodes (the comm model is shared, not re-implemented)."""
    from crazyflock.evaluate import run_trials
    from crazyflock.learn.controller import TorchController
    from crazyflock.policy import OnnxController
    from crazyflock.world.scenario import training_scenario

    folder, out = exported
    s = training_scenario(20, steps=40)
    a = run_trials(s, TorchController(folder, loss=0.3, latency=1, backend="torch"), 2, seed=5,
                   progress=False)
    b = run_trials(s, OnnxController(out, loss=0.3, latency=1), 2, seed=5, progress=False)
    assert np.array_equal(a.values["completed"], b.values["completed"])
    np.testing.assert_allclose(a.values["mae"], b.values["mae"], atol=1e-3, rtol=0)
    c = run_trials(s, OnnxController(out, loss=0.0), 2, seed=5, progress=False)
    assert not np.allclose(b.values["mae"], c.values["mae"], atol=1e-6)   # the loss mattered


SHIPPED_ONNX = sorted(str(p.relative_to(SHIPPED).with_suffix("")) for p in SHIPPED.rglob("*.onnx"))


@pytest.mark.parametrize("name", SHIPPED_ONNX or ["none"])
def test_every_shipped_onnx_is_current_and_loads(name):
    if name == "none":
        pytest.skip("no models/*.onnx shipped yet")
    folder, out = _shipped(name)
    meta = json.loads((folder / "metadata.json").read_text())
    r = PolicyRunner.load(out, dt=meta["dt"], rc=meta["rc"], n_drones=6)
    assert (r.metadata["kind"], r.metadata["L"]) == (meta["kind"], meta["L"])
    assert r.metadata.get("aggregation", "mean") == meta["architecture"].get("aggr", "mean")


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED_ONNX or ["none"])
def test_every_shipped_onnx_parity(name):
    if name == "none":
        pytest.skip("no models/*.onnx shipped yet")
    folder, out = _shipped(name)
    model, _ = checkpoint.load(folder)
    assert trajectory_parity(model, out, n=20, ticks=100)["max_abs_err_trajectory"] <= 1e-4
