"""`crazyflock sim` end to end, and run_trials' two paths agreeing."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from crazyflock.cli import main
from crazyflock.control.expert import ExpertController, expert_action
from crazyflock.errors import UserError
from crazyflock.evaluate import make_controller, run_trials
from crazyflock.world import training_scenario


def test_cli_expert_json_and_plot(tmp_path, capsys):
    out, png = tmp_path / "m.json", tmp_path / "t.png"
    rc = main(["sim", "--controller", "expert", "--n", "6", "--trials", "3", "--steps", "300",
               "--seed", "1", "--json", str(out), "--plot", str(png), "--no-progress"])
    assert rc == 0
    s = json.loads(out.read_text())
    assert list(s) == ["controller", "n", "trials", "steps", "completion_rate", "mae", "v",
                       "tau", "dmin", "robot_steps_per_s"]
    assert s["controller"] == "expert" and s["n"] == 6 and s["trials"] == 3 and s["steps"] == 300
    assert s["completion_rate"] == 1.0 and s["mae"] is None
    assert 0 < s["tau"]["mean"] < 3 and s["dmin"]["mean"] > 0.15 and s["robot_steps_per_s"] > 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "completion C" in capsys.readouterr().out


def test_cli_saber_small(tmp_path):
    out = tmp_path / "s.json"
    assert main(["sim", "--controller", "saber", "--n", "5", "--trials", "2", "--steps", "50",
                 "--json", str(out), "--no-progress"]) == 0
    s = json.loads(out.read_text())
    assert s["controller"] == "saber" and s["mae"] is not None


@pytest.mark.parametrize("argv, msg", [
    (["--n", "1"], "--n"), (["--trials", "0"], "--trials"), (["--steps", "0"], "--steps"),
    (["--controller", "pid"], "unknown 'pid'"), (["--controller", "nope/model.onnx"], "no such"),
    (["--controller", "expert", "--loss", "0.2"], "--loss"),
    (["--controller", "saber", "--latency", "2"], "--latency"), (["--latency", "-1"], "--latency"),
    (["--json", "/no/such/dir/x.json"], "does not exist"), (["--plot", "x.gif"], "--plot"),
    (["--controller", "expert", "--precision", "float64"], "--precision applies to model folders"),
    (["--controller", "models/stgnn_l3.onnx", "--precision", "float64"], "set at export"),
    (["--precision", "float16"], "invalid choice: 'float16'"),
])
def test_cli_bad_arguments_one_line_exit_2(argv, msg, capsys):
    """In this process (one interpreter start for all cases); the test below runs real ones."""
    try:
        code = main(["sim", "--no-progress", *argv])
    except SystemExit as exc:             # argparse's own errors exit like the command would
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert msg in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, msg", [(["--n", "1"], "--n"),
                                       (["--controller", "nope/model.onnx"], "no such")])
def test_cli_bad_arguments_in_a_real_process(argv, msg):
    r = subprocess.run([sys.executable, "-m", "crazyflock.cli", "sim", "--no-progress", *argv],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert msg in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_make_controller():
    assert make_controller("expert").name == "expert"
    assert make_controller("saber").name == "saber"
    with pytest.raises(UserError):
        make_controller("missing_folder/")


class _PlainExpert:
    """The numpy expert through the generic per-tick path (not recognised as the fused expert)."""

    name = "plain-expert"

    def reset(self, scenario, batch, seed):
        pass

    def __call__(self, p, v, p_r, v_r, obstacles):
        return expert_action(p, v, p_r, v_r, obstacles, backend="numpy")


def test_fused_expert_path_equals_generic_path():
    s = dataclasses.replace(training_scenario(8), steps=250)
    fast = run_trials(s, ExpertController(), 3, seed=4, progress=False)
    slow = run_trials(s, _PlainExpert(), 3, seed=4, progress=False)
    for k in ("tau", "dmin", "v"):
        np.testing.assert_allclose(fast.values[k], slow.values[k], rtol=1e-9, err_msg=k)
    assert fast.values["completed"].tolist() == slow.values["completed"].tolist()
    np.testing.assert_allclose(slow.values["mae"], 0.0, atol=1e-12)  # the expert vs its labels
    assert fast.robot_steps == slow.robot_steps == 3 * 8 * 250


def test_seeded_runs_reproduce():
    s = dataclasses.replace(training_scenario(6), steps=60)
    a = run_trials(s, make_controller("saber"), 3, seed=2, progress=False).values
    b = run_trials(s, make_controller("saber"), 3, seed=2, progress=False).values
    c = run_trials(s, make_controller("saber"), 3, seed=3, progress=False).values
    np.testing.assert_array_equal(a["tau"], b["tau"])
    assert not np.allclose(a["tau"], c["tau"])


def test_make_controller_passes_loss_to_onnx(tmp_path, monkeypatch):
    import crazyflock.policy

    seen = {}

    class Fake:
        def __init__(self, path, loss=0.0, latency=0):
            seen.update(path=path, loss=loss, latency=latency)

    monkeypatch.setattr(crazyflock.policy, "OnnxController", Fake)
    f = tmp_path / "m.onnx"
    f.write_bytes(b"")
    assert isinstance(make_controller(str(f), loss=0.25), Fake)
    assert seen == {"path": str(f), "loss": 0.25, "latency": 0}
    make_controller(str(f), latency=2)
    assert seen == {"path": str(f), "loss": 0.0, "latency": 2}
