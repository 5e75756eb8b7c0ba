"""STGNN / DGNN / TGNN: shapes, the DroneStep <-> batched-window parity, permutation
equivariance, the locality cone, and checkpoint loading (plain state_dicts only)."""

import json

import numpy as np
import pytest
import torch

from crazyflock.comm import Radio, in_range
from crazyflock.errors import UserError
from crazyflock.learn import checkpoint
from crazyflock.learn.models import build

CASES = [("stgnn", 1, "mean"), ("stgnn", 2, "mean"), ("stgnn", 3, "mean"), ("dgnn", 3, "mean"),
         ("tgnn", 3, "mean"), ("stgnn", 3, "sum"), ("dgnn", 3, "sum"), ("tgnn", 3, "sum")]


def _model(kind, L, seed=0, aggr="mean"):
    torch.manual_seed(seed)
    m = build(kind, L, aggr=aggr)
    with torch.no_grad():  # non-trivial normalization so the buffers are exercised
        m.obs_mean.uniform_(-0.5, 0.5)
        m.obs_std.uniform_(0.5, 2.0)
        m.u_scale.fill_(3.0)
    return m.eval()


def _unroll(model, X, P, rc=1.0, deploy=False):
    """Run DroneStep through the comm emulator: X (T,N,18), P (T,N,2) -> u (T,N,2)."""
    T, N, _ = X.shape
    step = model.drone_step(deploy)
    radio = Radio(N, step.message_dim, rc=rc)
    mem = torch.zeros(N, step.memory_dim)
    out = []
    with torch.no_grad():
        for t in range(T):
            inbox, mask = radio.receive(P[t])
            u, msg, mem = step(torch.as_tensor(X[t]), mem, torch.as_tensor(inbox),
                               torch.as_tensor(mask))
            radio.send(msg.numpy())
            out.append(u.numpy())
    return np.stack(out)


def _chain(N=7, T=9, seed=0):
    """Robots on a line 0.9 m apart (Rc = 1): a chain graph; random observations."""
    rng = np.random.default_rng(seed)
    P = np.zeros((T, N, 2))
    P[:, :, 0] = 0.9 * np.arange(N)
    X = rng.normal(size=(T, N, 18)).astype(np.float32)
    return X, P


@pytest.mark.parametrize("kind,L,aggr", CASES)
def test_shapes_and_attributes(kind, L, aggr):
    m = _model(kind, L, aggr=aggr)
    step = m.drone_step()
    for d, k in [(1, 1), (5, 3)]:
        u, msg, mem = step(torch.randn(d, 18), torch.zeros(d, step.memory_dim),
                           torch.randn(d, k, step.message_dim), torch.ones(d, k))
        assert u.shape == (d, 2) and msg.shape == (d, step.message_dim)
        assert mem.shape == (d, step.memory_dim)
    assert step.message_dim == m.message_dim > 0 and step.memory_dim == m.memory_dim > 0
    X, adj = torch.randn(3, L + 1, 6, 18), torch.rand(3, L + 1, 6, 6) < 0.5
    assert m.forward_window(X, adj).shape == (3, 6, 2)


@pytest.mark.parametrize("kind,L,aggr", CASES)
def test_window_equals_unrolled_drone_step_through_comm(kind, L, aggr):
    """The batched training form == DroneStep unrolled per drone over the emulated radio."""
    m = _model(kind, L, aggr=aggr)
    rng = np.random.default_rng(1)
    T, N = 8, 9
    P = np.cumsum(rng.normal(scale=0.15, size=(T, N, 2)), 0) + rng.uniform(0, 2, (1, N, 2))
    X = rng.normal(size=(T, N, 18)).astype(np.float32)
    u_step = _unroll(m, X, P)
    adj = in_range(P, 1.0)
    assert 0 < adj.mean() < 1  # a non-trivial, time-varying graph
    with torch.no_grad():
        for t in range(T):
            lo = max(0, t - L)
            u_win = m.forward_window(torch.as_tensor(X[None, lo:t + 1]),
                                     torch.as_tensor(adj[None, lo:t + 1]))[0].numpy()
            np.testing.assert_allclose(u_win, u_step[t], atol=1e-5, rtol=0)


@pytest.mark.parametrize("kind,L,aggr", CASES)
def test_deploy_form_equals_training_form(kind, L, aggr):
    """The form `crazyflock export` writes (EncoderLayer._deploy) computes the same u, messages
    and memory as the training form, from reset (masked memory slots) on."""
    m = _model(kind, L, aggr=aggr)
    rng = np.random.default_rng(2)
    T, N = 6, 9
    P = np.cumsum(rng.normal(scale=0.15, size=(T, N, 2)), 0) + rng.uniform(0, 2, (1, N, 2))
    X = rng.normal(size=(T, N, 18)).astype(np.float32)
    u_train, u_deploy = _unroll(m, X, P), _unroll(m, X, P, deploy=True)
    assert np.abs(u_train).max() > 0.1
    np.testing.assert_allclose(u_deploy, u_train, atol=1e-5, rtol=0)
    a, b = m.drone_step(), m.drone_step(deploy=True)
    args = (torch.randn(5, 18), torch.rand(5, a.memory_dim).round(), torch.randn(5, 3, a.message_dim),
            torch.ones(5, 3))
    with torch.no_grad():
        for x, y in zip(a(*args), b(*args)):
            torch.testing.assert_close(y, x, atol=1e-5, rtol=0)


@pytest.mark.parametrize("kind,L,aggr", CASES)
def test_permutation_equivariance(kind, L, aggr):
    m = _model(kind, L, aggr=aggr)
    X, adj = torch.randn(2, L + 1, 8, 18), torch.rand(2, L + 1, 8, 8) < 0.4
    perm = torch.randperm(8)
    with torch.no_grad():
        u = m.forward_window(X, adj)
        up = m.forward_window(X[:, :, perm], adj[:, :, perm][:, :, :, perm])
    torch.testing.assert_close(up, u[:, perm], atol=1e-5, rtol=0)


@pytest.mark.parametrize("kind,L,aggr", CASES)
def test_locality_cone_hops(kind, L, aggr):
    """On a chain, a robot more than `hops` away cannot change u_0 (bit-identical), a robot
    exactly `hops` away does. hops = L with the spatial branch, 1 with the temporal one only."""
    m = _model(kind, L, aggr=aggr)
    X, P = _chain()
    hops = L if kind != "tgnn" else 1
    base = _unroll(m, X, P)[-1, 0]
    far = X.copy()
    far[:, hops + 1:] += 5.0
    assert np.array_equal(_unroll(m, far, P)[-1, 0], base)
    near = X.copy()
    near[:, hops] += 5.0
    assert not np.array_equal(_unroll(m, near, P)[-1, 0], base)


@pytest.mark.parametrize("kind,L,aggr", CASES)
def test_locality_cone_ticks(kind, L, aggr):
    """Anything observed before tick T-L cannot change u(T) (bit-identical); X(T-L) of a
    neighbour can."""
    m = _model(kind, L, aggr=aggr)
    X, P = _chain()
    T = X.shape[0] - 1
    base = _unroll(m, X, P)[-1]
    old = X.copy()
    old[:T - L] += 5.0
    assert np.array_equal(_unroll(m, old, P)[-1], base)
    edge = X.copy()
    edge[T - L, 1] += 5.0   # robot 1, a neighbour of robot 0, L ticks ago
    assert not np.array_equal(_unroll(m, edge, P)[-1, 0], base[0])


def test_sum_aggregation_counts_neighbours_mean_does_not():
    """Two or four identical messages: the mean cannot tell them apart, the sum can."""
    for aggr, differs in (("mean", False), ("sum", True)):
        step = _model("dgnn", 1, aggr=aggr).drone_step()
        obs, mem = torch.randn(1, 18), torch.zeros(1, step.memory_dim)
        msg = torch.randn(1, 1, step.message_dim).expand(1, 4, -1)
        with torch.no_grad():
            u2 = step(obs, mem, msg, torch.tensor([[1.0, 1.0, 0.0, 0.0]]))[0]
            u4 = step(obs, mem, msg, torch.ones(1, 4))[0]
        assert (not torch.equal(u2, u4)) == differs, aggr


def test_checkpoint_round_trip(tmp_path):
    m = _model("stgnn", 2)
    checkpoint.save(tmp_path / "m", m, {"dt": 0.01, "rc": 1.0})
    m2, meta = checkpoint.load(tmp_path / "m")
    assert meta["kind"] == "stgnn" and meta["L"] == 2 and meta["message_dim"] == m.message_dim
    for k, v in m.state_dict().items():
        assert torch.equal(v, m2.state_dict()[k])


def test_loading_refuses_pickled_module(tmp_path):
    m = _model("tgnn", 3)
    folder = checkpoint.save(tmp_path / "m", m, {})
    torch.save(m, folder / checkpoint.WEIGHTS)  # a whole pickled module, not a state_dict
    with pytest.raises(UserError, match="not a plain state_dict"):
        checkpoint.load(folder)
    torch.save({"weights": m.state_dict(), "epoch": 3}, folder / checkpoint.WEIGHTS)
    with pytest.raises(UserError, match="not a plain state_dict"):
        checkpoint.load(folder)
    (folder / checkpoint.WEIGHTS).write_bytes(b"not a torch file")
    with pytest.raises(UserError, match="weights.pt"):
        checkpoint.load(folder)


def test_loading_refuses_bad_metadata(tmp_path):
    folder = checkpoint.save(tmp_path / "m", _model("dgnn", 3), {})
    meta = json.loads((folder / checkpoint.METADATA).read_text())
    meta["architecture"]["L"] = 2
    (folder / checkpoint.METADATA).write_text(json.dumps(meta))
    with pytest.raises(UserError, match="does not match"):
        checkpoint.load(folder)
    meta["architecture"].update(L=3, hidden=30)                  # 4 heads do not divide 30
    (folder / checkpoint.METADATA).write_text(json.dumps(meta))
    with pytest.raises(UserError, match=r"architecture: hidden: expected a multiple of heads \(4\)"):
        checkpoint.load(folder)
    (folder / checkpoint.METADATA).write_text("{")
    with pytest.raises(UserError, match="not valid JSON"):
        checkpoint.load(folder)
    with pytest.raises(UserError, match="not a model folder"):
        checkpoint.load(tmp_path / "nope")
