"""The ONNX policy runner (crazyflock.policy) on a tiny hand-built DroneStep graph.

The graph is built with onnx.helper, so these tests need no trained model and no torch:
message = tanh([obs, mean(inbox)] W1), u = [obs, mean(inbox), memory] W2,
memory_out = tanh([obs, mean(inbox), memory] W3) -- a real one-hop-per-tick recurrent policy.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from crazyflock.cli import main  # noqa: E402
from crazyflock.errors import UserError  # noqa: E402
from crazyflock.policy import FORMAT, OBS_SPEC, PerDrone, PolicyRunner  # noqa: E402

S, M = 4, 3


def tiny_policy(path, *, names=("obs", "memory", "inbox", "inbox_mask"), obs_dim=18,
                drones="D", meta=None, drop=(), seed=0, u_gain=1.0, u_width=2, u_bias=0.0,
                dtype=np.float32):
    """Write a DroneStep-shaped ONNX graph with crazyflock metadata to `path`."""
    rng = np.random.default_rng(seed)
    n_obs, n_mem, n_inbox, n_mask = names
    w1 = rng.normal(0, 0.3, (obs_dim + S, S)).astype(dtype)
    w2 = (u_gain * rng.normal(0, 0.3, (obs_dim + S + M, u_width))).astype(dtype)
    w3 = rng.normal(0, 0.3, (obs_dim + S + M, M)).astype(dtype)
    inits = [numpy_helper.from_array(w1, "W1"), numpy_helper.from_array(w2, "W2"),
             numpy_helper.from_array(w3, "W3"),
             numpy_helper.from_array(np.array([1], np.int64), "ax1"),
             numpy_helper.from_array(np.array([2], np.int64), "ax2"),
             numpy_helper.from_array(np.array(1.0, dtype), "one"),
             numpy_helper.from_array(np.array(u_bias, dtype), "u_bias")]
    nodes = [
        helper.make_node("Unsqueeze", [n_mask, "ax2"], ["m3"]),
        helper.make_node("Mul", [n_inbox, "m3"], ["masked"]),
        helper.make_node("ReduceSum", ["masked", "ax1"], ["agg"], keepdims=0),
        helper.make_node("ReduceSum", [n_mask, "ax1"], ["deg"], keepdims=1),
        helper.make_node("Max", ["deg", "one"], ["deg1"]),
        helper.make_node("Div", ["agg", "deg1"], ["mean"]),
        helper.make_node("Concat", [n_obs, "mean"], ["om"], axis=1),
        helper.make_node("MatMul", ["om", "W1"], ["pre_msg"]),
        helper.make_node("Tanh", ["pre_msg"], ["message"]),
        helper.make_node("Concat", [n_obs, "mean", n_mem], ["h"], axis=1),
        helper.make_node("MatMul", ["h", "W2"], ["u_raw"]),
        helper.make_node("Add", ["u_raw", "u_bias"], ["u"]),
        helper.make_node("MatMul", ["h", "W3"], ["pre_mem"]),
        helper.make_node("Tanh", ["pre_mem"], ["memory_out"]),
    ]
    f = TensorProto.DOUBLE if dtype == np.float64 else TensorProto.FLOAT
    inputs = [helper.make_tensor_value_info(n_obs, f, [drones, obs_dim]),
              helper.make_tensor_value_info(n_mem, f, [drones, M]),
              helper.make_tensor_value_info(n_inbox, f, [drones, "K", S]),
              helper.make_tensor_value_info(n_mask, f, [drones, "K"])]
    outputs = [helper.make_tensor_value_info("u", f, [drones, 2]),
               helper.make_tensor_value_info("message", f, [drones, S]),
               helper.make_tensor_value_info("memory_out", f, [drones, M])]
    graph = helper.make_graph(nodes, "tiny_drone_step", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    props = {"format": FORMAT, "kind": "tiny", "L": "1", "dt": "0.01", "rc": "1.0",
             "observation_spec": OBS_SPEC, "message_dim": str(S), "memory_dim": str(M),
             "inputs": "obs,memory,inbox,inbox_mask", "outputs": "u,message,memory_out"}
    props.update(meta or {})
    for key in drop:
        props.pop(key)
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


@pytest.fixture
def tiny(tmp_path):
    return tiny_policy(tmp_path / "tiny.onnx")


def swarm(n, seed=0, spread=None):
    rng = np.random.default_rng(seed)
    side = spread or 0.5 * np.sqrt(n)
    p = rng.uniform(0, side, (n, 2))
    v = rng.normal(0, 0.3, (n, 2))
    return p, v


LEADER = (np.array([1.0, 1.0]), np.array([1.0, 0.0]))
NO_OBS = np.zeros((0, 3))


def roll(runner, ps, vs, obstacles=NO_OBS, active=None):
    """Open loop: feed given states tick by tick, collect u and last_heard."""
    runner.reset()
    us, heard = [], []
    for p, v in zip(ps, vs):
        us.append(runner.step(p, v, *LEADER, obstacles, active=active))
        heard.append(runner.last_heard.copy())
    return np.array(us), np.array(heard)


def drift(n, ticks, seed=0):
    p, v = swarm(n, seed)
    ps = np.array([p + 0.01 * t * v for t in range(ticks)])
    return ps, np.broadcast_to(v, ps.shape).copy()


# ---- the per-tick pipeline --------------------------------------------------------------

def test_step_shapes_metadata_and_message_size(tiny):
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=6)
    p, v = swarm(6)
    u = r.step(p, v, *LEADER, NO_OBS)
    assert u.shape == (6, 2) and u.dtype == np.float64
    assert r.last_heard.shape == (6, 6) and not r.last_heard.any()   # tick 0: nothing sent yet
    r.step(p, v, *LEADER, NO_OBS)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    assert np.array_equal(r.last_heard, (d <= 1.0) & ~np.eye(6, dtype=bool))
    assert r.metadata["kind"] == "tiny" and r.metadata["L"] == 1 and r.metadata["dt"] == 0.01
    assert r.message_bytes == {"fp32": 4 * S, "fp16": 2 * S}
    ub = r.step(np.stack([p, p + 1]), np.stack([v, v]), *LEADER, NO_OBS)   # batch changes: reset
    assert ub.shape == (2, 6, 2)


def counting(backend, rows: list):
    """`backend`, recording how many drone rows each call gets."""
    def counted(obs, memory, inbox, mask):
        rows.append(len(obs))
        return backend(obs, memory, inbox, mask)
    return counted


def test_one_batched_call_equals_one_call_per_drone(tiny):
    """Rows never mix: the batched ORT call gives every drone what its own call gives."""
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=12)
    calls = []
    counted = counting(r.backend, calls)
    ps, vs = drift(12, 8)
    u_batched, _ = roll(r, ps, vs)
    r.backend = PerDrone(counted)
    u_single, _ = roll(r, ps, vs)
    assert calls == [1] * (12 * 8)
    np.testing.assert_allclose(u_batched, u_single, atol=1e-6, rtol=0)


def test_inactive_drones_skip_the_backend(tiny):
    """Inactive rows are not run: the backend sees only the active drones, which get what a
    swarm of only them gets."""
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=8)
    seen = []
    r.backend = counting(r.backend, seen)
    ps, vs = drift(8, 5)
    active = np.arange(8) % 3 != 0
    u, _ = roll(r, ps, vs, active=active)
    assert seen == [int(active.sum())] * 5 and not u[:, ~active].any()
    alone = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=int(active.sum()))
    u_alone, _ = roll(alone, ps[:, active], vs[:, active])
    np.testing.assert_allclose(u[:, active], u_alone, atol=1e-6, rtol=0)


def test_batch_of_swarms_equals_swarms_one_by_one(tiny):
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=8)
    runs = [drift(8, 6, seed=s) for s in range(3)]
    alone = np.array([roll(r, ps, vs)[0] for ps, vs in runs])           # (3, T, N, 2)
    ps = np.stack([x[0] for x in runs], 1)
    vs = np.stack([x[1] for x in runs], 1)                             # (T, 3, N, 2)
    together, heard = roll(r, ps, vs)
    assert heard.shape == (6, 3, 8, 8)
    np.testing.assert_allclose(together.transpose(1, 0, 2, 3), alone, atol=1e-6, rtol=0)


def test_hop_cone_is_bit_identical(tiny):
    """A chain 0.9 m apart: drone 0 hears only drone 1. A change to drone h at tick t0 reaches
    drone 0 through sensing (1 hop, same tick) then one hop per tick over the radio, so u_0 is
    bit-identical until tick t0 + h - 1 and differs from then on."""
    n, h, t0, ticks = 6, 4, 3, 10
    p = np.stack([0.9 * np.arange(n), np.zeros(n)], 1)
    ps = np.broadcast_to(p, (ticks, n, 2)).copy()
    vs = np.zeros_like(ps)
    vs[:, :, 0] = 0.2
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=n)
    base, heard = roll(r, ps, vs)
    assert heard[1:, 0].sum(-1).tolist() == [1] * (ticks - 1)
    vs2 = vs.copy()
    vs2[t0:, h] += 0.5                       # drone h changes from tick t0 on
    pert, _ = roll(r, ps, vs2)
    arrive = t0 + h - 1
    assert np.array_equal(base[:arrive, 0], pert[:arrive, 0])          # bit-identical
    assert not np.array_equal(base[arrive:, 0], pert[arrive:, 0])


def test_far_drone_never_changes_a_cluster(tiny):
    """A drone > Rc from everyone, moved around arbitrarily: the others' u bit-identical."""
    n, ticks = 7, 12
    ps, vs = drift(n - 1, ticks, seed=3)
    far = np.array([50.0, 50.0])
    base_p = np.concatenate([ps, np.broadcast_to(far, (ticks, 1, 2))], 1)
    base_v = np.concatenate([vs, np.zeros((ticks, 1, 2))], 1)
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=n)
    base, _ = roll(r, base_p, base_v)
    rng = np.random.default_rng(1)
    moved_p = base_p.copy()
    moved_p[:, -1] += rng.uniform(-20, 20, (ticks, 2))
    moved_v = base_v.copy()
    moved_v[:, -1] = rng.normal(0, 3, (ticks, 2))
    moved, _ = roll(r, moved_p, moved_v)
    assert np.array_equal(base[:, :-1], moved[:, :-1])
    assert not np.array_equal(base[:, -1], moved[:, -1])


def test_inactive_drones_are_neither_heard_nor_commanded(tiny):
    n, ticks, off = 8, 6, 2
    ps, vs = drift(n, ticks, seed=5)
    ps[:, off] = ps[:, 3] + 0.2              # right next to drone 3: would be its neighbour
    active = np.ones(n, bool)
    active[off] = False
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=n)
    u, heard = roll(r, ps, vs, active=active)
    assert np.all(u[:, off] == 0.0)
    assert not heard[:, :, off].any() and not heard[:, off, :].any()
    keep = np.flatnonzero(active)            # the same as a swarm without that drone
    r7 = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=n - 1)
    u7, _ = roll(r7, ps[:, keep], vs[:, keep])
    np.testing.assert_allclose(u[:, keep], u7, atol=1e-6, rtol=0)


def test_drone_that_comes_back(tiny):
    """Off at ticks 2-3, back at 4: it is not heard at 4 (it sent nothing at 3), hears nobody at
    4, restarts from zero memory; another drone going off later does not touch it."""
    n, ticks = 8, 12
    ps, vs = drift(4, ticks, seed=6)
    far = ps + 40.0                          # a second cluster, far out of range of the first
    ps, vs = np.concatenate([ps, far], 1), np.concatenate([vs, vs], 1)
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=n)

    def run(offs):
        r.reset()
        us, heard = [], []
        for t in range(ticks):
            active = np.ones(n, bool)
            for drone, t0, t1 in offs:
                active[drone] = not t0 <= t <= t1
            us.append(r.step(ps[t], vs[t], *LEADER, NO_OBS, active=active))
            heard.append(r.last_heard.copy())
        return np.array(us), np.array(heard)

    u1, h1 = run([(1, 2, 3), (5, 8, 9)])
    u2, h2 = run([(1, 2, 3)])
    assert np.array_equal(u1[:, :4], u2[:, :4])      # drone 5's outage never reaches drone 1
    assert not h1[4, :, 1].any() and not h1[4, 1, :].any()
    assert h1[5, :, 1].any() and h1[5, 1, :].any()
    fresh, _ = roll(r, ps[4:5], vs[4:5])             # tick 0 of a new flight from that state
    np.testing.assert_allclose(u1[4, 1], fresh[0, 1], atol=1e-6, rtol=0)  # zero memory, no inbox
    assert not np.allclose(u1[4, 0], fresh[0, 0], atol=1e-6)            # the others kept theirs


def test_loss_is_seeded_and_only_drops_links(tiny):
    ps, vs = drift(10, 30, seed=2)
    lossless = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=10)
    _, h0 = roll(lossless, ps, vs)
    runs = []
    for seed in (7, 7, 8):
        r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=10, loss=0.5, seed=seed)
        runs.append(roll(r, ps, vs))
    (ua, ha), (ub, hb), (uc, hc) = runs
    assert np.array_equal(ua, ub) and np.array_equal(ha, hb)           # same seed, same flight
    assert not np.array_equal(ha, hc)                                   # another seed differs
    assert not (ha & ~h0).any()                                         # never beyond range
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=10, loss=1.0)
    _, h1 = roll(r, ps, vs)
    assert not h1.any()


def test_latency_delays_what_is_heard(tiny):
    ps, vs = drift(6, 8, seed=4)
    r0 = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=6)
    r2 = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=6, latency=2)
    _, h0 = roll(r0, ps, vs)
    _, h2 = roll(r2, ps, vs)
    assert h0[1].any() and not h2[:3].any() and h2[3].any()


def test_onnx_controller_runs_the_sim(tiny, capsys):
    """`crazyflock sim --controller x.onnx` goes through the same runner (small, no damage)."""
    tiny_policy(tiny, u_gain=0.0)            # u = 0: the swarm coasts, no collision in 5 ticks
    rc = main(["sim", "--controller", str(tiny), "--n", "6", "--trials", "2", "--steps", "5",
               "--no-progress", "--loss", "0.2"])
    out = capsys.readouterr().out
    assert rc == 0 and "tiny" in out and "completion C" in out


def test_ort_threads_split_the_work_not_the_results():
    """Two ONNX Runtime threads compute the shipped model's rows bit for bit as one does, at
    row counts that split (a batch of episodes) and that do not (one swarm), so
    CRAZYFLOCK_ORT_THREADS is a speed knob only; the second thread sleeps between runs."""
    from crazyflock.policy import load_session

    model = Path(__file__).resolve().parents[1] / "models" / "stgnn_l3.onnx"
    if not model.is_file():
        pytest.skip("models/stgnn_l3.onnx not shipped")
    one, meta = load_session(model, threads=1)
    two, _ = load_session(model, threads=2)
    opts = two.get_session_options()
    assert opts.intra_op_num_threads == 2
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    rng = np.random.default_rng(3)
    for d in (5, 400):
        feed = {"obs": rng.normal(0, 1, (d, 18)), "memory": rng.normal(0, 1, (d, meta["memory_dim"])),
                "inbox": rng.normal(0, 1, (d, 6, meta["message_dim"])),
                "inbox_mask": (rng.random((d, 6)) < 0.7).astype(float)}
        feed = {k: v.astype(np.float32) for k, v in feed.items()}
        feed["memory"][:, :2] = 1.0                  # the temporal slots' valid flags
        for a, b in zip(one.run(None, feed), two.run(None, feed)):
            assert np.array_equal(a, b)


def test_ort_threads_from_the_environment(tiny, monkeypatch, capsys):
    """$CRAZYFLOCK_ORT_THREADS sets a sim's threads; a bad value is one line, exit 2."""
    from crazyflock.policy import OnnxController, ort_threads

    monkeypatch.setenv("CRAZYFLOCK_ORT_THREADS", "2")
    assert ort_threads() == 2 and ort_threads(1) == 1
    assert OnnxController(tiny).session.get_session_options().intra_op_num_threads == 2
    for bad in ("two", "0", "-1", ""):
        monkeypatch.setenv("CRAZYFLOCK_ORT_THREADS", bad)
        err = _cli_error(capsys, ["sim", "--controller", str(tiny), "--n", "6", "--trials", "1",
                                  "--steps", "2", "--no-progress"])
        assert "$CRAZYFLOCK_ORT_THREADS: expected a whole number >= 1" in err and repr(bad) in err


# ---- bad input: one clear line, non-zero exit ---------------------------------------------

def _cli_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


SIM = ["sim", "--n", "6", "--trials", "1", "--steps", "2", "--no-progress", "--controller"]


def test_missing_file(capsys, tmp_path):
    err = _cli_error(capsys, SIM + [str(tmp_path / "nope.onnx")])
    assert "nope.onnx" in err and "no such" in err
    with pytest.raises(UserError, match="nope.onnx: no such file"):
        PolicyRunner.load(tmp_path / "nope.onnx", dt=0.01, rc=1.0, n_drones=6)


@pytest.mark.parametrize("content", [b"hello, not a model\n", bytes(range(256)) * 4, b""])
def test_not_onnx(capsys, tmp_path, content):
    bad = tmp_path / "junk.onnx"
    bad.write_bytes(content)
    err = _cli_error(capsys, SIM + [str(bad)])
    assert "junk.onnx" in err and ("not an ONNX model" in err or "cannot load" in err)


@pytest.mark.parametrize("kwargs, words", [
    (dict(names=("x", "memory", "inbox", "inbox_mask")), ["inputs are", "'x'", "expected"]),
    (dict(obs_dim=17), ["'obs'", "[D, 17]", "expected [D, 18]"]),
    (dict(drones=5), ["'obs'", "[5, 18]", "dynamic"]),
    (dict(meta={"memory_dim": "9"}), ["'memory'", "expected [D, 9]"]),
])
def test_wrong_inputs(capsys, tmp_path, kwargs, words):
    path = tiny_policy(tmp_path / "shape.onnx", **kwargs)
    err = _cli_error(capsys, SIM + [str(path)])
    assert "shape.onnx" in err
    for w in words:
        assert w in err, err


@pytest.mark.parametrize("kwargs, words", [
    (dict(meta={"dt": "0.02"}), ["metadata.dt", "0.02", "0.01"]),
    (dict(meta={"rc": "1.5"}), ["metadata.rc", "1.5"]),
    (dict(meta={"observation_spec": "other/9"}), ["metadata.observation_spec", "other/9"]),
    (dict(drop=("L", "dt")), ["metadata: missing L, dt"]),
    (dict(meta={"L": "three"}), ["metadata.L", "'three'"]),
    (dict(meta={"format": "something-else"}), ["metadata.format"]),
])
def test_mismatched_or_missing_metadata(capsys, tmp_path, kwargs, words):
    path = tiny_policy(tmp_path / "meta.onnx", **kwargs)
    err = _cli_error(capsys, SIM + [str(path)])
    assert "meta.onnx" in err
    for w in words:
        assert w in err, err


@pytest.mark.parametrize("kwargs, words", [
    (dict(u_width=3), ["'u'", "expected [D, 2]"]),
    (dict(u_bias=float("nan")), ["'u'", "not finite"]),
])
def test_graph_that_misbehaves_when_run(capsys, tmp_path, kwargs, words):
    """Declared right, computes wrong: caught by a test run at load, before any flight."""
    path = tiny_policy(tmp_path / "liar.onnx", **kwargs)
    err = _cli_error(capsys, SIM + [str(path)])
    assert "liar.onnx" in err
    for w in words:
        assert w in err, err


def test_no_metadata_at_all(capsys, tmp_path):
    path = tiny_policy(tmp_path / "bare.onnx")
    model = onnx.load(str(path))
    del model.metadata_props[:]
    onnx.save(model, str(path))
    err = _cli_error(capsys, SIM + [str(path)])
    assert "bare.onnx" in err and "no crazyflock metadata" in err


def test_flight_dt_and_rc_mismatch_refused_before_running(tiny):
    with pytest.raises(UserError, match=r"tiny.onnx:metadata.dt: .* 0.01 s, this run uses 0.02"):
        PolicyRunner.load(tiny, dt=0.02, rc=1.0, n_drones=6)
    with pytest.raises(UserError, match=r"tiny.onnx:metadata.rc"):
        PolicyRunner.load(tiny, dt=0.01, rc=2.0, n_drones=6)
    with pytest.raises(UserError, match="loss"):
        PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=6, loss=1.5)


def test_cli_exit_code_in_a_real_process(tmp_path):
    bad = tmp_path / "junk.onnx"
    bad.write_text("not onnx")
    proc = subprocess.run([sys.executable, "-m", "crazyflock.cli", *SIM, str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"crazyflock sim: error: {bad}: not an ONNX model (could not parse it as ONNX)"]



def test_non_finite_state_needs_the_drone_marked_inactive(tiny):
    r = PolicyRunner.load(tiny, dt=0.01, rc=1.0, n_drones=4)
    p, v = swarm(4)
    p[2] = np.nan                            # e.g. a lost Lighthouse track
    with pytest.raises(ValueError, match=r"drone\(s\) \[2\]"):
        r.step(p, v, *LEADER, NO_OBS)
    u = r.step(p, v, *LEADER, NO_OBS, active=np.array([True, True, False, True]))
    assert np.isfinite(u).all() and np.all(u[2] == 0)
    with pytest.raises(ValueError, match="active"):
        r.step(p, v, *LEADER, NO_OBS, active=np.ones(3, bool))


# ---- precision ---------------------------------------------------------------------------

def test_float64_policy_runs_in_float64_and_matches_float32(tmp_path):
    """A float64 export (metadata.precision) runs with float64 observations, memory and
    messages; the same weights in float32 give the same u to float32 rounding."""
    f64 = tiny_policy(tmp_path / "f64.onnx", dtype=np.float64, meta={"precision": "float64"})
    f32 = tiny_policy(tmp_path / "f32.onnx")
    ps, vs = drift(8, 6)
    r64 = PolicyRunner.load(f64, dt=0.01, rc=1.0, n_drones=8)
    u64, h64 = roll(r64, ps, vs)
    u32, h32 = roll(PolicyRunner.load(f32, dt=0.01, rc=1.0, n_drones=8), ps, vs)
    assert r64.dtype == np.float64 and r64.memory.dtype == np.float64
    assert r64.radio._sent[-1].dtype == np.float64 and "float64" in r64.describe()
    assert np.array_equal(h64, h32) and h64[1:].any()
    assert 0 < np.abs(u64 - u32).max() < 1e-5


def test_precision_must_match_the_graph(tmp_path):
    doubles = tiny_policy(tmp_path / "d.onnx", dtype=np.float64)          # no precision key
    with pytest.raises(UserError, match=r"input 'obs' is tensor\(double\), expected "
                                        r"tensor\(float\) \(metadata.precision = float32\)"):
        PolicyRunner.load(doubles, dt=0.01, rc=1.0, n_drones=3)
    half = tiny_policy(tmp_path / "h.onnx", meta={"precision": "float16"})
    with pytest.raises(UserError, match=r"h.onnx:metadata.precision: expected one of float32, "
                                        r"float64, got 'float16'"):
        PolicyRunner.load(half, dt=0.01, rc=1.0, n_drones=3)


def test_bench_attention_forms_agree():
    """tools/bench_attention.py: the deploy form's attention core and ORT's fused contrib op,
    which docs/policy.md compares, compute the same thing (else the timing compares nothing)."""
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, str(root / "tools" / "bench_attention.py"),
                          "--drones", "2", "5", "--calls", "3"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = [line.split() for line in res.stdout.splitlines() if line.split()[:1] in (["2"], ["5"])]
    assert len(rows) == 4                                   # D = 2, 5 x all queries / last query
    assert all(float(r[-1]) < 1e-5 for r in rows), res.stdout


def test_profile_policy_reports_op_shares():
    """tools/profile_policy.py (docs/policy.md quotes its shares) runs on the shipped model."""
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, str(root / "tools" / "profile_policy.py"),
                          "--drones", "2", "--runs", "3"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    shares = {line.split()[0]: float(line.split()[-1].rstrip("%"))
              for line in res.stdout.splitlines() if line.endswith("%")}
    assert "Gemm" in shares and abs(sum(shares.values()) - 100.0) < 1.0, res.stdout


def test_profile_policy_counts_gemm_multiply_adds(tiny):
    """tools/profile_policy.py --flops (docs/notes/policy-speed.md quotes its counts) counts each
    MatMul's multiply-adds per drone: the tiny graph's W1 (22 x 4), W2 and W3 (25 x 2, 25 x 3)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tools" / "profile_policy.py"
    spec = importlib.util.spec_from_file_location("profile_policy", path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.gemm_macs(tiny, drones=7, neighbours=3) == {"W1": 88, "W2": 50, "W3": 75}
    assert tool.gemm_rate(rows=8, width=16, runs=5) > 0
