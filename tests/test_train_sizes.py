"""Training on several swarm sizes (`crazyflock train --n 4 6`) and warm starts (`--init`):
the per-size data container, fit's batches of one size, the CLI's record, reproducibility."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from crazyflock.learn.dagger import DaggerConfig, expert_dataset, share, train_policy
from crazyflock.learn.data import FORMAT, Dataset, Mix, collect
from crazyflock.learn.models import build
from crazyflock.learn.train import FitConfig, fit, set_normalization
from crazyflock.world import training_scenario

TWO_SIZES = ("--model", "stgnn", "--L", "1", "--n", "6", "4", "--steps", "60", "--expert-episodes", "12",
             "--iterations", "1", "--episodes-per-iter", "3", "--epochs", "1", "--dagger-epochs", "1",
             "--hidden", "16", "--quiet", "--threads", "1", "--device", "cpu")


@pytest.fixture(scope="module")
def two():
    """Expert data at N = 4 and N = 6 (6 episodes of 40 ticks each) and their scenarios."""
    scenarios = [training_scenario(n, steps=40) for n in (4, 6)]
    return scenarios, Mix([collect(s, 6, seed=3 + i) for i, s in enumerate(scenarios)])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A two-size training through the CLI, with its expert data cached: (folder, cache)."""
    tmp = tmp_path_factory.mktemp("two_sizes")
    r = _cli(*TWO_SIZES, "--out", str(tmp / "a"), "--data", str(tmp / "expert.npz"))
    assert r.returncode == 0, r.stderr
    return tmp / "a", tmp / "expert.npz"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "crazyflock.cli", "train", *args], capture_output=True,
                          text=True, timeout=300)


def _weights(folder):
    return torch.load(folder / "weights.pt", weights_only=True)


def _equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_share_splits_evenly_and_rotates_the_remainder():
    assert share(12, 2) == [6, 6] and share(7, 3) == [3, 2, 2] and share(5, 1) == [5]
    assert [share(1, 2, first=k) for k in range(3)] == [[1, 0], [0, 1], [1, 0]]
    assert share(4, 3, first=2) == [1, 1, 2] and share(5, 3, first=2) == [2, 1, 2]


def test_mix_aggregates_by_size_and_round_trips(two, tmp_path):
    _, mix = two
    assert mix.sizes == [4, 6] and mix.episodes == 12
    grown = mix + Mix([mix.parts[1].subset([0, 1])])
    assert grown.sizes == [4, 6] and [p.episodes for p in grown.parts] == [6, 8]
    assert (Mix([mix.parts[1]]) + mix.parts[0]).sizes == [4, 6]      # a new size joins in order
    back = Mix.load(mix.save(tmp_path / "mix.npz"))
    assert back.sizes == [4, 6]
    assert all(np.array_equal(a.X, b.X) and a.scenario == b.scenario for a, b in zip(mix.parts, back.parts))
    with pytest.raises(Exception, match="one swarm size"):
        Dataset.load(tmp_path / "mix.npz")
    one = Mix([mix.parts[0]]).save(tmp_path / "one.npz")           # one size: the plain format
    with np.load(one, allow_pickle=False) as z:
        assert json.loads(str(z["meta"]))["format"] == FORMAT
    assert np.array_equal(Dataset.load(one).U, mix.parts[0].U)


def test_expert_cache_keys_on_the_sizes(tmp_path):
    """The --data cache is used only for the same sizes (in any order given); another set of
    sizes rebuilds it. The smallest size of a mix is drawn as a one-size training draws it."""
    s4, s6 = training_scenario(4, steps=30), training_scenario(6, steps=30)
    cache, logs = tmp_path / "expert.npz", []
    a = expert_dataset([s6, s4], 12, 0, cache=cache, log=logs.append)
    b = expert_dataset([s4, s6], 12, 0, cache=cache, log=logs.append)
    assert a.sizes == b.sizes == [4, 6] and str(cache) in logs[-1]
    assert all(np.array_equal(p.X, q.X) for p, q in zip(a.parts, b.parts))
    one = expert_dataset(s4, 6, 0, cache=cache, log=logs.append)
    assert str(cache) not in logs[-1] and Mix.load(cache).sizes == [4]
    assert isinstance(one, Dataset) and np.array_equal(one.X, a.parts[0].X)
    assert np.array_equal(one.U, a.parts[0].U)


def test_fit_batches_hold_one_size_and_draw_every_size(two):
    """Every training batch stacks windows of one N; each epoch draws both sizes, as many
    batches of each as its ticks fill, interleaved rather than one size after the other."""
    _, mix = two
    model = build("stgnn", 1, hidden=16)
    set_normalization(model, mix)
    seen = []
    forward = model.forward_window

    def spy(X, adj, reset=None):
        if model.training:
            assert X.shape[2] == adj.shape[2] == adj.shape[3]
            seen.append(int(X.shape[2]))
        return forward(X, adj, reset)

    model.forward_window = spy
    cfg = FitConfig(epochs=2, stride=4, batch=8, patience=100)
    rec = fit(model, mix, cfg, progress=False)
    per_epoch = len(seen) // 2
    assert rec["epochs"] == 2 and rec["gradient_steps"] == len(seen)
    for n in (4, 6):     # 5 training episodes x 10 ticks (every 4th of 40, any phase) / 8 per batch
        assert seen[:per_epoch].count(n) == 7
    first = seen[:per_epoch]
    assert set(first[:len(first) // 2]) == {4, 6}                     # interleaved
    assert rec["val_episodes"] == 2                                    # one held out per size
    lo, hi = min(rec["val_by_n"].values()), max(rec["val_by_n"].values())  # kept weights, per size
    assert set(rec["val_by_n"]) == {"4", "6"} and lo - 1e-9 <= rec["best_val"] <= hi + 1e-9


def test_one_size_through_the_mix_is_the_one_size_training(two):
    """train_policy on a Dataset and on the Mix of that one size: the same weights."""
    scenarios, mix = two
    fast = FitConfig(epochs=1, stride=4, batch=16)
    cfg = DaggerConfig(expert_episodes=6, iterations=1, episodes_per_iter=2, fit0=fast, fit_k=fast)
    a, meta_a = train_policy("tgnn", 1, scenarios[0], cfg, data=mix.parts[0], log=lambda m: None,
                             progress=False, hidden=16)
    b, meta_b = train_policy("tgnn", 1, [scenarios[0]], cfg, data=Mix([mix.parts[0]]),
                             log=lambda m: None, progress=False, hidden=16)
    assert _equal(a.state_dict(), b.state_dict())
    assert meta_a["training_scenario"]["sizes"] == [4] and meta_a["dataset"] == meta_b["dataset"]


def test_cli_two_sizes_records_both_and_is_reproducible(trained, tmp_path, train_here):
    """Two sizes through the CLI: the recipe, the scenario record, the data and every DAgger
    iteration name both; the same arguments again (expert data from the --data cache, which
    holds both sizes; in this process, `trained` in a real one) give identical weights."""
    a, cache = trained
    assert train_here(*TWO_SIZES, "--out", str(tmp_path / "b"), "--data", str(cache)) == 0
    assert _equal(_weights(a), _weights(tmp_path / "b"))
    assert "expert.npz (12 episodes" in (tmp_path / "b" / "train.log").read_text()
    meta = json.loads((a / "metadata.json").read_text())
    assert meta["recipe"]["n"] == [4, 6] and meta["training_scenario"]["sizes"] == [4, 6]
    assert [s["n"] for s in meta["training_scenarios"]] == [4, 6]
    by_n = meta["dataset"]["by_n"]              # 6 expert episodes each, DAgger's 3 split 2 / 1
    assert {n: (d["episodes"], d["expert_episodes"]) for n, d in by_n.items()} == {"4": (8, 6),
                                                                                 "6": (7, 6)}
    assert {n: d["episodes"] for n, d in meta["dagger"][0]["by_n"].items()} == {"4": 2, "6": 1}
    assert Mix.load(cache).sizes == [4, 6]


def test_cli_init_starts_from_the_given_weights(trained, tmp_path, train_here):
    """--init with 0 epochs and 0 iterations writes the init's weights; the metadata names the
    folder and its weights' sha256; a DAgger refit on another size keeps the normalization.
    Both runs in this process (`trained` ran in a real one)."""
    base, _ = trained
    assert train_here(*TWO_SIZES, "--out", str(tmp_path / "same"), "--init", str(base),
                 "--epochs", "0", "--iterations", "0") == 0
    assert _equal(_weights(base), _weights(tmp_path / "same"))
    meta = json.loads((tmp_path / "same" / "metadata.json").read_text())
    assert meta["init"]["folder"] == str(base) and meta["recipe"]["init"] == str(base)
    assert meta["init"]["weights_sha256"] == hashlib.sha256((base / "weights.pt").read_bytes()).hexdigest()
    assert [f["stop"] for f in meta["fits"]] == ["no epochs"] and np.isfinite(meta["validation_loss"])
    assert train_here(*TWO_SIZES[:4], "--n", "8", *TWO_SIZES[7:], "--out", str(tmp_path / "tuned"),
                 "--init", str(base), "--epochs", "0", "--expert-episodes", "6") == 0
    w0, w1 = _weights(base), _weights(tmp_path / "tuned")
    assert all(torch.equal(w0[k], w1[k]) for k in ("obs_mean", "obs_std", "u_scale"))
    assert not _equal(w0, w1)


def test_cli_refuses_bad_sizes_and_mismatched_init(tmp_path, cli_here):
    init = tmp_path / "init"
    model = build("stgnn", 1, hidden=16)
    from crazyflock.learn import checkpoint

    checkpoint.save(init, model, {"dt": 0.01, "rc": 1.0})
    tiny = ("--hidden", "16", "--out", str(tmp_path / "x"))
    for argv, msg in (
            (["--model", "tgnn", "--L", "1", "--init", str(init)],
             "architecture kind is 'stgnn' there, --model asks 'tgnn'"),
            (["--model", "stgnn", "--L", "2", "--init", str(init)], "architecture L is 1 there, --L asks 2"),
            (["--model", "stgnn", "--L", "1", "--aggr", "sum", "--init", str(init)],
             "architecture aggr is 'mean'"),
            (["--model", "stgnn", "--init", str(tmp_path / "none")], "--init: "),
            (["--model", "stgnn", "--epochs", "0"], "--epochs: expected >= 1 (0 only with --init)"),
            (["--model", "stgnn", "--n", "20", "20"], "--n: each size once"),
            (["--model", "stgnn", "--n", "20", "50", "--expert-episodes", "8"], "12 for --n 20 50")):
        code, err = cli_here("train", *argv, *tiny)
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert not (tmp_path / "x").exists()
