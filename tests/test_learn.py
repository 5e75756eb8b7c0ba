"""Learning pipeline on tiny cases: datasets (npz, no pickle), fitting, DAgger, the torch
controller and `crazyflock train`."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from crazyflock.control.expert import expert_action
from crazyflock.errors import UserError
from crazyflock.learn import checkpoint
from crazyflock.learn.controller import TorchController
from crazyflock.learn.dagger import DaggerConfig, train_policy
from crazyflock.learn.data import Dataset, collect
from crazyflock.learn.models import build
from crazyflock.learn.train import FitConfig, evaluate_loss, fit, set_normalization, split
from crazyflock.observe import observe
from crazyflock.world import World, training_scenario


@pytest.fixture(scope="module")
def tiny():
    scenario = training_scenario(5, steps=40)
    return scenario, collect(scenario, 6, seed=3)


def test_dataset_round_trip_without_pickle(tiny, tmp_path):
    scenario, data = tiny
    assert data.X.shape == (6, 40, 5, 18) and data.U.shape == (6, 40, 5, 2)
    assert data.scenario["n"] == 5 and data.scenario["obstacles"]
    path = data.save(tmp_path / "d.npz")
    with np.load(path, allow_pickle=False) as z:  # loads without pickle
        assert all(z[k].dtype != object for k in z.files)
    back = Dataset.load(path)
    assert np.array_equal(back.X, data.X) and back.scenario == data.scenario
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(UserError, match="bad.npz"):
        Dataset.load(tmp_path / "bad.npz")


def test_labels_are_the_expert_on_visited_states(tiny):
    scenario, data = tiny
    w = World(scenario, 6, seed=3)
    for t in range(5):
        p_r, v_r = w.leader()
        u = expert_action(w.p, w.v, p_r, v_r, w.obstacles, scenario.rc, umax=scenario.umax)
        np.testing.assert_allclose(data.U[:, t], u, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(data.X[:, t], observe(w.p, w.v, p_r, v_r, w.obstacles),
                                   rtol=1e-6, atol=1e-5)
        w.step(u)


def test_windows_flag_ticks_before_the_episode():
    data = Dataset(np.arange(10, dtype=np.float32)[None, :, None, None] * np.ones((1, 10, 2, 18),
                   np.float32), np.zeros((1, 10, 2, 2), bool), np.zeros((1, 10, 2, 2), np.float32),
                   np.ones((1, 10), bool), np.zeros(1, int), np.ones(1))
    X, adj, reset, U = data.windows(np.array([0, 0]), np.array([1, 7]), 3)
    assert X[:, :, 0, 0].tolist() == [[0, 0, 0, 1], [4, 5, 6, 7]]
    assert reset.tolist() == [[True, True, True, False], [False] * 4]


@pytest.mark.parametrize("kind", ["stgnn", "dgnn", "tgnn"])
def test_training_reduces_loss(tiny, kind):
    _, data = tiny
    torch.manual_seed(0)
    model = build(kind, 2, hidden=32)
    set_normalization(model, data)
    train_e, _ = split(data, 6)
    before = evaluate_loss(model, data, train_e, stride=2)
    rec = fit(model, data, FitConfig(epochs=15, stride=2, batch=16, patience=100), progress=False)
    after = evaluate_loss(model, data, train_e, stride=2)
    assert rec["epochs"] == 15 and after < 0.7 * before


def test_dagger_tiny(tiny):
    scenario, data = tiny
    fast = FitConfig(epochs=2, stride=4, batch=16)
    cfg = DaggerConfig(expert_episodes=6, iterations=2, episodes_per_iter=6, beta0=0.5,
                       beta_decay=0.5, fit0=fast, fit_k=fast)
    model, meta = train_policy("stgnn", 1, scenario, cfg, data=data, log=lambda m: None,
                               progress=False)
    assert meta["dataset"]["episodes"] == 18 and meta["dataset"]["expert_episodes"] == 6
    assert [d["beta"] for d in meta["dagger"]] == [0.5, 0.25]
    assert len(meta["fits"]) == 3 and meta["epochs"] == 6


def test_metadata_names_the_commit_the_training_started_on(tiny, monkeypatch):
    """A commit landing while a training runs does not change the code it runs (imported at the
    start): metadata.json must name the commit of the start."""
    import crazyflock.learn.dagger as dagger

    commits = iter(["c0", "c1", "c2", "c3"])
    monkeypatch.setattr(dagger, "git_state", lambda folder=None: {"commit": next(commits),
                                                                  "dirty": False})
    scenario, data = tiny
    fast = FitConfig(epochs=1, stride=4, batch=16)
    cfg = DaggerConfig(expert_episodes=6, iterations=1, episodes_per_iter=2, fit0=fast, fit_k=fast)
    _, meta = train_policy("tgnn", 1, scenario, cfg, data=data, log=lambda m: None,
                           progress=False, hidden=16)
    assert meta["git"] == {"commit": "c0", "dirty": False} and meta["git_commit"] == "c0"


def test_mixture_rollout_flies_the_learner_and_labels_with_the_expert(tiny):
    scenario, expert = tiny
    model = build("tgnn", 1, hidden=16)
    set_normalization(model, expert)
    with torch.no_grad():
        model.u_scale.fill_(5.0)
    learner = collect(scenario, 6, seed=3, policy=TorchController.from_model(model), beta=0.0)
    assert not np.allclose(learner.X[:, 5:], expert.X[:, 5:])   # different states visited
    np.testing.assert_array_equal(learner.X[:, 0], expert.X[:, 0])  # same initial swarms
    assert learner.beta.tolist() == [0.0] * 6


def test_torch_controller_protocol_and_mismatch(tiny, tmp_path):
    scenario, data = tiny
    model = build("stgnn", 2, hidden=16)
    set_normalization(model, data)
    checkpoint.save(tmp_path / "m", model, {"dt": scenario.dt, "rc": scenario.rc})
    ctrl = TorchController(tmp_path / "m")
    ctrl.reset(scenario, 3, seed=0)
    w = World(scenario, 3, seed=1)
    p_r, v_r = w.leader()
    u = ctrl(w.p, w.v, p_r, v_r, w.obstacles)
    assert u.shape == (3, 5, 2) and u.dtype == np.float64 and np.isfinite(u).all()
    with pytest.raises(UserError, match="dt"):
        ctrl.reset(replace(scenario, dt=0.02), 3, seed=0)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "crazyflock.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_train_writes_a_model_folder(tmp_path, train_here):
    """In this process; test_cli_train_is_reproducible runs the same command in a real one."""
    out = tmp_path / "tgnn_l2"
    assert train_here("--model", "tgnn", "--L", "2", "--n", "4", "--steps", "30",
                       "--expert-episodes", "6", "--iterations", "1", "--episodes-per-iter", "6",
                       "--epochs", "2", "--dagger-epochs", "1", "--out", str(out), "--quiet",
                       "--threads", "1", "--hidden", "32") == 0
    meta = json.loads((out / "metadata.json").read_text())
    for key in ("architecture", "kind", "L", "dt", "rc", "observation_spec", "training_scenario",
                "dataset", "epochs", "validation_loss", "git_commit", "message_dim",
                "memory_dim"):
        assert key in meta
    assert meta["kind"] == "tgnn" and meta["L"] == 2 and meta["training_scenario"]["n"] == 4
    assert (out / "train.log").read_text().count("epoch") >= 3
    model, _ = checkpoint.load(out)
    assert model.L == 2 and model.hidden == 32 and meta["architecture"]["hidden"] == 32


TINY_TRAIN = ("--model", "stgnn", "--L", "1", "--n", "4", "--steps", "30", "--expert-episodes", "6",
              "--iterations", "1", "--episodes-per-iter", "6", "--epochs", "2", "--dagger-epochs", "1",
              "--hidden", "16", "--quiet", "--threads", "1", "--device", "cpu")


def _weights(folder):
    return torch.load(folder / "weights.pt", weights_only=True)


def test_cli_train_is_reproducible(tmp_path, train_here):
    """Same arguments and seed: bit-identical weights; another seed: other weights. The recipe,
    the device and the code's commit are recorded. Run a is a real process, b and c run in this
    one (after other tests' torch work): a == b also shows that nothing left in a process, nor
    its hash seed, changes the weights."""
    r = _cli("train", *TINY_TRAIN, "--seed", "0", "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    runs = {"a": _weights(tmp_path / "a")}
    for name, seed in (("b", "0"), ("c", "1")):
        assert train_here(*TINY_TRAIN, "--seed", seed, "--out", str(tmp_path / name)) == 0
        runs[name] = _weights(tmp_path / name)
    assert runs["a"].keys() == runs["b"].keys()
    assert all(torch.equal(runs["a"][k], runs["b"][k]) for k in runs["a"])
    assert not all(torch.equal(runs["a"][k], runs["c"][k]) for k in runs["a"])
    meta = json.loads((tmp_path / "a" / "metadata.json").read_text())
    assert meta["recipe"]["seed"] == 0 and meta["recipe"]["epochs"] == 2
    assert meta["recipe"]["device"] == "cpu" and meta["device"] == "cpu"
    assert meta["recipe"]["max_minutes"] is None and meta["time_capped_fits"] == 0
    assert [f["stop"] for f in meta["fits"]] == ["max epochs"] * 2 and meta["gradient_steps"] > 0
    assert set(meta["git"]) == {"commit", "dirty"}


def test_git_state_outside_a_checkout(tmp_path):
    from crazyflock.learn.dagger import git_commit, git_state

    assert git_state(tmp_path) == {"commit": None, "dirty": None}
    assert git_commit(tmp_path) is None


def test_time_cap_is_reported_not_a_budget(tiny):
    _, data = tiny
    model = build("tgnn", 1, hidden=16)
    set_normalization(model, data)
    rec = fit(model, data, FitConfig(epochs=50, stride=4, batch=16, patience=100, max_seconds=0.0),
              progress=False)
    assert rec["stop"] == "time cap" and rec["epochs"] == 1


def test_cli_train_device(tmp_path, cli_here):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: --device cuda would train")
    code, err = cli_here("train", *TINY_TRAIN, "--device", "cuda", "--out", str(tmp_path / "x"))
    assert code == 2 and "--device: cuda requested" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_cli_train_bad_arguments(tmp_path, cli_here):
    r = _cli("train", "--model", "stgnn", "--L", "0", "--out", str(tmp_path / "x"))   # a real process
    assert r.returncode == 2 and "--L" in r.stderr and "Traceback" not in r.stderr
    for argv, msg in ((["--model", "gcn"], "invalid choice: 'gcn'"),
                      (["--model", "stgnn", "--hidden", "30"], "--hidden: expected a multiple of 4"),
                      (["--model", "stgnn", "--max-minutes", "0"], "--max-minutes: expected > 0")):
        code, err = cli_here("train", *argv, "--out", str(tmp_path / "x"))
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert not (tmp_path / "x").exists()                    # refused before anything is written
