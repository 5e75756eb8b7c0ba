"""The one closed-loop rollout (crazyflock.rollout) against the loops it replaced, written out
here as references: evaluation's and DAgger's collection fly the same trajectories, episodes that
have collided skip the policy, the loop ends when every episode has, and a model folder's ORT
and torch step backends agree."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from crazyflock.control.expert import expert_action  # noqa: E402
from crazyflock.evaluate import make_controller, run_trials  # noqa: E402
from crazyflock.learn import checkpoint  # noqa: E402
from crazyflock.learn.controller import TorchController  # noqa: E402
from crazyflock.learn.data import collect  # noqa: E402
from crazyflock.learn.models import build  # noqa: E402
from crazyflock.learn.train import set_normalization  # noqa: E402
from crazyflock.metrics import FlockMetrics  # noqa: E402
from crazyflock.observe import observe  # noqa: E402
from crazyflock.world import World, training_scenario  # noqa: E402

SCENARIO = training_scenario(6, steps=400)


def _tiny_folder(path, scale: float):
    """A tiny random STGNN (seed 1) with action scale `scale`: at 3, three of 4 episodes of
    seed 2 collide within 400 ticks (at ticks 19, 221, 320) and one completes; at 10, all four
    collide early."""
    data = collect(training_scenario(6, steps=120), 6, seed=1)
    torch.manual_seed(1)
    model = build("stgnn", 2, hidden=16)
    set_normalization(model, data)
    with torch.no_grad():
        model.u_scale.fill_(scale)
    checkpoint.save(path, model, {"dt": SCENARIO.dt, "rc": SCENARIO.rc})
    return path


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return _tiny_folder(tmp_path_factory.mktemp("m") / "mixed", 3.0)


@pytest.fixture(scope="module")
def crashy(tmp_path_factory):
    return _tiny_folder(tmp_path_factory.mktemp("m") / "crashy", 10.0)


def reference_trials(scenario, ctrl, trials, seed):
    """The evaluation loop as it was: every episode, every tick, through the controller."""
    world = World(scenario, trials, seed)
    ctrl.reset(scenario, trials, seed)
    metrics = FlockMetrics((trials,), scenario.min_dist)
    traj, steps = [world.p.copy()], 0
    for _ in range(scenario.steps):
        p_r, v_r = world.leader()
        u = np.clip(ctrl(world.p, world.v, p_r, v_r, world.obstacles), -scenario.umax,
                    scenario.umax)
        u_e = expert_action(world.p, world.v, p_r, v_r, world.obstacles, scenario.rc,
                            umax=scenario.umax)
        live = (world.collided_at < 0) | (world.collided_at == world.t)
        metrics.update(world.p, world.v, p_r, v_r, u, u_e, live, world.obstacles)
        steps += int(world.alive.sum()) * scenario.n
        world.step(u)
        traj.append(world.p.copy())
    p_r, v_r = world.leader()
    live = (world.collided_at < 0) | (world.collided_at == world.t)
    metrics.update(world.p, world.v, p_r, v_r, alive=live, obstacles=world.obstacles)
    return np.array(traj), metrics.episode_values(), steps


def reference_collect(scenario, batch, seed, policy=None, beta=1.0, kick=0.0, kick_every=100):
    """DAgger's collection loop as it was (X, U, alive)."""
    world = World(scenario, batch, seed)
    kicks = np.random.default_rng([seed, 7])
    X, U, alive = [], [], []
    if policy is not None and beta < 1:
        policy.reset(scenario, batch, seed)
    for t in range(scenario.steps):
        if kick > 0 and t > 0 and t % kick_every == 0:
            world.v = np.where(world.alive[:, None, None],
                               world.v + kicks.normal(0.0, kick, world.v.shape), world.v)
        p_r, v_r = world.leader()
        X.append(observe(world.p, world.v, p_r, v_r, world.obstacles, scenario.rc))
        ue = expert_action(world.p, world.v, p_r, v_r, world.obstacles, scenario.rc,
                           umax=scenario.umax)
        U.append(ue)
        alive.append(world.alive.copy())
        u = ue if policy is None or beta >= 1 else beta * ue + (1 - beta) * policy(
            world.p, world.v, p_r, v_r, world.obstacles)
        world.step(u)
    return (np.stack(X, 1).astype(np.float32), np.stack(U, 1).astype(np.float32),
            np.stack(alive, 1))


def test_evaluation_flies_what_the_old_loop_flew(folder):
    ref_traj, ref_values, ref_steps = reference_trials(
        SCENARIO, TorchController(folder, backend="torch"), 4, seed=2)
    res = run_trials(SCENARIO, make_controller(str(folder), backend="torch"), 4, seed=2,
                     record=True, progress=False)
    assert 0 < ref_values["completed"].sum() < 4             # the skipping is exercised
    assert res.traj.shape == ref_traj.shape
    # float tolerance: once episodes have collided the policy runs on fewer rows, and a GEMM of
    # another size may round the last bit differently (~1e-7 m had been seen after 600 ticks;
    # bit-identical over these 400 with torch 2.13)
    np.testing.assert_allclose(res.traj, ref_traj, atol=1e-5, rtol=0)
    for key in ("mae", "tau", "dmin", "v"):
        np.testing.assert_allclose(res.values[key], ref_values[key], atol=1e-5, rtol=1e-5,
                                   equal_nan=True)
    assert np.array_equal(res.values["completed"], ref_values["completed"])
    assert res.robot_steps == ref_steps and res.extra["backend"] == "torch"


def test_finished_episodes_skip_the_policy_and_the_loop_ends_early(crashy):
    ctrl = TorchController(crashy, backend="torch")
    rows, inner = [], ctrl._backend

    def spy(obs, memory, inbox, mask):
        rows.append(len(obs))
        return inner(obs, memory, inbox, mask)

    ctrl._backend = spy
    long = training_scenario(6, steps=3000)
    res = run_trials(long, ctrl, 4, seed=2, record=True, progress=False)
    assert not res.values["completed"].any()                 # all collide well before 3000
    assert rows[:2] == [6, 5]                                # PolicyRunner's warm-up ticks
    rows = rows[2:]
    assert rows[0] == 4 * 6 and rows == sorted(rows, reverse=True) and rows[-1] < 4 * 6
    assert len(rows) < 3000                                  # the loop stopped
    assert res.traj.shape[0] == 3001                         # frozen positions to the end
    assert np.array_equal(res.traj[-1], res.traj[len(rows) + 1])


def test_expert_collection_with_kicks_is_unchanged():
    s = training_scenario(6, steps=150)
    X, U, alive = reference_collect(s, 3, seed=4, kick=0.5, kick_every=20)
    data = collect(s, 3, seed=4, kick=0.5, kick_every=20)
    assert np.array_equal(data.alive, alive)
    np.testing.assert_array_equal(data.X[alive], X[alive])
    np.testing.assert_array_equal(data.U[alive], U[alive])


def test_dagger_mixture_collection_is_unchanged(crashy):
    X, U, alive = reference_collect(SCENARIO, 4, 6, TorchController(crashy, backend="torch"),
                                    beta=0.4)
    data = collect(SCENARIO, 4, seed=6, policy=TorchController(crashy, backend="torch"), beta=0.4)
    assert np.array_equal(data.alive, alive)
    np.testing.assert_allclose(data.X[alive], X[alive], atol=1e-5, rtol=0)
    np.testing.assert_allclose(data.U[alive], U[alive], atol=1e-5, rtol=0)
    assert data.beta.tolist() == [0.4] * 4


def test_ort_and_torch_backends_agree(folder):
    ort = TorchController(folder)                            # auto: ONNX Runtime for float32
    assert ort.backend_name == "ort" and ort.backend_note is None
    s = training_scenario(6, steps=40)
    a = run_trials(s, ort, 3, seed=0, record=True, progress=False)
    b = run_trials(s, TorchController(folder, backend="torch"), 3, seed=0, record=True,
                   progress=False)
    assert a.extra["backend"] == "ort" and b.extra["backend"] == "torch"
    np.testing.assert_allclose(a.traj, b.traj, atol=1e-4, rtol=0)
    assert TorchController(folder, precision="float64").backend_name == "torch"


def test_the_fused_expert_leaves_torch_single_threaded():
    """numba's prange kernel (evaluate's ExpertController cells) must not change torch's thread
    count for the tests that run after it: with numba's OpenMP layer it became 2, and every later
    torch test ran 10-60x slower on the loaded 2-core machine (tests/conftest.py)."""
    from crazyflock.control.expert import expert_rollout

    assert torch.get_num_threads() == 1, "an earlier test left torch's threads changed"
    s = training_scenario(6, steps=20)
    expert_rollout(s, World(s, 2, 0).p, np.zeros((2, 6, 2)))
    assert torch.get_num_threads() == 1, "numba's prange kernel changed torch's threads"


def _load_tool(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_diagnostic_tools_fly_the_one_rollout(crashy):
    """tools/collision_kinds.py and tools/label_saturation.py fly through crazyflock.rollout:
    the collisions they report are the rollout's (tick and episode), saturation is counted over
    exactly the live robot-ticks, and the recorded states are the rollout's trajectory."""
    from crazyflock.control.expert import ExpertGains
    from crazyflock.rollout import rollout

    long = training_scenario(6, steps=3000)
    ref = rollout(long, 4, 2, TorchController(crashy, backend="torch"), record=True)
    assert (ref.world.collided_at > 0).all()                 # all four collide early
    events, hit, total = _load_tool("collision_kinds").fly(
        long, TorchController(crashy, backend="torch"), 4, 2, ExpertGains(), detail=True)
    assert sorted((b, t) for b, t, *_ in events) == [(b, int(ref.world.collided_at[b]))
                                                      for b in range(4)]
    assert all(kind in ("pair", "obstacle") and len(hist) == min(50, t)
               for _, t, kind, _, _, hist in events)
    assert total == 2 * 6 * int(ref.world.collided_at.sum()) and 0 <= hit <= total
    states = _load_tool("label_saturation").visited_states(
        TorchController(crashy, backend="torch"), 6, 4, 2, every=7, steps=3000)
    ticks = np.arange(0, ref.world.collided_at.max(), 7)     # while an episode was running
    np.testing.assert_array_equal(states["p"], ref.traj[ticks])
    np.testing.assert_array_equal(states["alive"], ticks[:, None] < ref.world.collided_at)


def test_sim_backend_flag(folder, capsys):
    """In this process (crazyflock.cli.main): test_sim_cli runs `sim`'s errors in a real one."""
    from crazyflock.cli import main

    assert main(["sim", "--controller", str(folder), "--n", "6", "--trials", "2", "--steps", "5",
                 "--backend", "torch", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["sim", "--controller", "saber", "--backend", "ort", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--backend applies to model folders only" in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_bench_sim_policy_smoke():
    """tools/bench_sim.py --policy runs each cell in a child process, on this checkout at each
    --threads and on a git revision's code side by side, and prints one line per row.

    The plumbing is under test, not the kernels' speed: numba runs them uncompiled here
    (NUMBA_DISABLE_JIT, inherited by the cells). numba caches by the source file's path, so the
    baseline's fresh `git archive` copy compiled every kernel again on each run (~10 CPU s of
    the test's ~20 s); the compiled kernels are exercised by the rest of the suite."""
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / "models" / "stgnn_l3.onnx").is_file():
        pytest.skip("models/stgnn_l3.onnx not shipped")
    def bench(*args):
        return subprocess.run([sys.executable, str(root / "tools" / "bench_sim.py"), "--policy",
                               "--sizes", "6", "--trials", "1", "--steps", "5", "--repeat", "1",
                               "--onnx-only", "--before", "HEAD", *args],
                              capture_output=True, text=True, timeout=300,
                              env=dict(os.environ, NUMBA_DISABLE_JIT="1"))

    r = bench("--threads", "1", "2", "--baseline-model", str(root / "models" / "stgnn_l1"))
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.splitlines() if line.startswith("stgnn_l3.onnx")]
    assert [row[:3] for row in rows] == [["stgnn_l3.onnx", "6", "1"], ["stgnn_l3.onnx", "6", "2"]]
    for row in rows:        # this checkout and the baseline: rates > 0, backend, two ratios
        assert row[6] == row[10] == "ort" and float(row[3]) > 0 and float(row[7]) > 0
        assert row[-1].endswith("x") and row[-2].endswith("x")
    assert "GEMM bound (stgnn_l3.onnx)" in r.stdout and "baseline: git HEAD" in r.stdout
    assert "flying stgnn_l1" in r.stdout
    r = bench("--baseline-model", str(root / "models" / "nope"))
    assert r.returncode != 0 and "nope.onnx" in r.stderr      # the baseline flies the model named
