"""The centralized expert (paper Eq. 4-9): potential spacing, consensus, beta agents, safety, numba."""

import dataclasses

import numpy as np
import pytest

from crazyflock.control.expert import ExpertGains, expert_action, expert_rollout
from crazyflock.world import Leader, Scenario, World, sample_initial, training_scenario
from crazyflock.world.obstacles import beta_agents
from crazyflock.world.termination import inside_obstacle

ALPHA_ONLY = ExpertGains(ca=1.0, cb=0.0, cg=0.0, c1=1.0)


def _run(scenario, p0, v0, gains, steps):
    w = World(scenario, p0.shape[0], p0=p0, v0=v0)
    for _ in range(steps):
        p_r, v_r = w.leader()
        w.step(expert_action(w.p, w.v, p_r, v_r, w.obstacles, scenario.rc, gains))
    return w


@pytest.mark.parametrize("start", [0.5, 1.6])
def test_two_robots_settle_at_potential_minimum(start):
    # U = 1/r^2 + log r^2 has its minimum at r = 1; with Rc = 2 both the push (r < 1) and the
    # pull (1 < r <= Rc) act, and the consensus term damps the relative velocity
    s = Scenario("pair", 2, 3000, Leader(speed=0.0), rc=2.0)
    p0 = np.array([[[0.0, 0.0], [start, 0.0]]])
    w = _run(s, p0, np.zeros_like(p0), ALPHA_ONLY, 3000)
    assert np.linalg.norm(w.p[0, 0] - w.p[0, 1]) == pytest.approx(1.0, abs=1e-3)
    np.testing.assert_allclose(w.v, 0.0, atol=1e-4)


def test_velocity_consensus_over_all_robots():
    # robots 10 m apart: no potential acts, only -sum_j (v_i - v_j)
    s = Scenario("far", 3, 500, Leader(speed=0.0))
    p0 = np.array([[[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]])
    v0 = np.array([[[1.0, 0.0], [0.0, 2.0], [-0.4, 0.1]]])
    u = expert_action(p0, v0, np.zeros(2), np.zeros(2), np.zeros((0, 3)), 1.0, ALPHA_ONLY)
    np.testing.assert_allclose(u[0, 0], -(3 * v0[0, 0] - v0[0].sum(0)))
    w = _run(s, p0, v0, ALPHA_ONLY, 500)
    np.testing.assert_allclose(w.v[0], np.broadcast_to(v0[0].mean(0), (3, 2)), atol=1e-6)


def test_beta_agent_projection_hand_computed():
    p = np.array([[2.0, 0.0]])
    v = np.array([[1.0, 1.0]])
    p_hat, v_hat, rb = beta_agents(p, v, np.array([[0.0, 0.0, 1.0]]))
    # mu = 1/2, a = (1, 0), P v = (0, 1): p_hat on the rim, v_hat along its tangent
    np.testing.assert_allclose(p_hat[0, 0], [1.0, 0.0])
    np.testing.assert_allclose(v_hat[0, 0], [0.0, 0.5])
    assert rb[0, 0] == pytest.approx(1.0)
    # the expert's beta term for that robot: -(v - v_hat) + (2/r^4 - 2/r^2)(p - p_hat) at r = 1
    g = ExpertGains(ca=0.0, cb=1.0, cg=0.0)
    u = expert_action(p, v, np.zeros(2), np.zeros(2), np.array([[0.0, 0.0, 1.0]]), 1.0, g)
    np.testing.assert_allclose(u[0], [-1.0, -0.5])


def test_leader_term():
    g = ExpertGains(ca=0.0, cb=0.0, cg=1.0, c1=4.0)
    u = expert_action(np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]), np.zeros(2),
                      np.array([1.0, 0.0]), np.zeros((0, 3)), 1.0, g)
    np.testing.assert_allclose(u[0], [-4.0 + 2.0, -2.0])  # -c1 e - sqrt(c1) (v - v_r)


@pytest.mark.parametrize("umax", [10.0, None])
def test_numba_backend_equals_numpy(umax):
    s = training_scenario(15)
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 5, (6, 15, 2))
    p[:, :, 1] = rng.uniform(0, 2.5, (6, 15))  # some robots near the obstacles' rims
    v = rng.normal(size=p.shape)
    p_r, v_r = rng.normal(size=(6, 2)), np.array([1.0, 0.0])
    ref = expert_action(p, v, p_r, v_r, s.obstacles, umax=umax, backend="numpy")
    fast = expert_action(p, v, p_r, v_r, s.obstacles, umax=umax, backend="numba")
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-10)
    assert np.abs(ref).max() > 10.0 or umax is not None  # the raw law does exceed the clip


def test_batched_equals_single_swarm():
    s = training_scenario(12)
    p, _ = sample_initial(s, 3, np.random.default_rng(1))
    v = np.random.default_rng(2).normal(size=p.shape)
    p_r = np.array([[1.0, 1.0], [0.5, 0.2], [2.0, 1.0]])
    v_r = np.array([1.0, 0.0])
    u = expert_action(p, v, p_r, v_r, s.obstacles, backend="numpy")
    for b in range(3):
        np.testing.assert_allclose(u[b], expert_action(p[b], v[b], p_r[b], v_r, s.obstacles))


def test_seeded_expert_run_never_enters_an_obstacle():
    s = training_scenario(20)
    p0, v0 = sample_initial(s, 8, np.random.default_rng(0))
    out = expert_rollout(s, p0, v0, record=True)
    assert (out["failed_at"] == -1).all()
    assert not inside_obstacle(out["traj"], s.obstacles).any()
    # and the flock actually went past the obstacles with the leader
    assert out["traj"][-1, :, :, 0].mean() > s.obstacles[:, 0].max() + 1.0


def test_numba_rollout_equals_numpy_world():
    s = dataclasses.replace(training_scenario(10), steps=400)
    p0, v0 = sample_initial(s, 3, np.random.default_rng(5))
    v0 = np.random.default_rng(6).normal(scale=0.3, size=p0.shape)
    w = World(s, 3, p0=p0, v0=v0)
    traj = [w.p.copy()]
    for _ in range(s.steps):
        p_r, v_r = w.leader()
        w.step(expert_action(w.p, w.v, p_r, v_r, w.obstacles, backend="numpy"))
        traj.append(w.p.copy())
    out = expert_rollout(s, p0, v0, record=True)
    np.testing.assert_allclose(out["traj"], np.array(traj), atol=1e-8)
    np.testing.assert_allclose(out["v"], w.v, atol=1e-8)
    np.testing.assert_array_equal(out["failed_at"] >= 0, ~w.alive)


def test_chunked_rollout_equals_one_call():
    s = dataclasses.replace(training_scenario(7), steps=120)
    p0, v0 = sample_initial(s, 4, np.random.default_rng(9))
    seen = []
    one = expert_rollout(s, p0, v0, record=True)
    many = expert_rollout(s, p0, v0, record=True, chunks=7, on_chunk=seen.append)
    assert seen[-1] == s.steps + 1 and len(seen) == 7
    for k in ("p", "v", "traj", "failed_at"):
        np.testing.assert_array_equal(one[k], many[k])
    np.testing.assert_array_equal(one["stats"], many["stats"])


def test_expert_does_its_job_on_the_training_scenario():
    from crazyflock.control.expert import ExpertController
    from crazyflock.evaluate import run_trials

    s = run_trials(training_scenario(20), ExpertController(), 20, seed=0, progress=False).summary()
    assert s["completion_rate"] == 1.0
    assert s["v"]["mean"] < 0.05             # the swarm moves with the leader at the end
    assert 0.8 < s["tau"]["mean"] < 1.4      # paper: 0.97 at N = 20
    assert s["dmin"]["mean"] > 0.3


# ---- named gain sets, the gains a model was trained with, label saturation -----------------

def test_gain_sets_by_name():
    from crazyflock.control.expert import DEFAULT_GAIN_SET, GAIN_SETS, gain_set, gain_set_name
    from crazyflock.errors import UserError

    assert gain_set("stiff") == ExpertGains()   # what the shipped models were trained with
    assert DEFAULT_GAIN_SET in GAIN_SETS
    assert all(gain_set_name(g) == name for name, g in GAIN_SETS.items())
    assert gain_set_name(ExpertGains(ca=3.0)) is None
    with pytest.raises(UserError, match=r"unknown set 'wobbly' \(expected one of .*stiff"):
        gain_set("wobbly")


def test_trained_gains_read_from_folder_and_onnx_metadata():
    from crazyflock.control.expert import trained_gains
    from crazyflock.errors import UserError

    rec = {"ca": 0.5, "cb": 0.25, "cg": 2.0, "c1": 3.0}
    assert trained_gains({"expert": rec}) == ExpertGains(**rec)            # metadata.json
    assert trained_gains({"source": {"expert": rec}}) == ExpertGains(**rec)  # ONNX source
    assert trained_gains({}) == trained_gains(None) == ExpertGains()      # recorded none
    assert trained_gains({"source": "not json"}) == ExpertGains()
    with pytest.raises(UserError, match="expert gains"):
        trained_gains({"expert": {"ca": 1.0}})


def test_saturation_counts_live_components_beyond_the_clip():
    from crazyflock.control.expert import saturation

    u = np.zeros((2, 3, 2, 2))           # (T, B, N, 2)
    u[0, 0, 0] = [10.5, -3.0]            # one saturated component
    u[1, 0, 1] = [-11.0, 10.0]           # one more (10.0 is at the clip, not beyond it)
    u[:, 2] = 50.0                       # episode 2 is dead: never counted
    alive = np.array([[True, True, False], [True, True, False]])
    assert saturation(u, alive, 10.0) == (2, 2 * 2 * 2 * 2)


def test_mae_is_measured_against_the_models_own_expert():
    """run_trials labels a learned controller's states with the gains in its metadata: a
    controller that is exactly the soft-gains expert has MAE 0 against itself, not against
    the stiff one."""
    from crazyflock.evaluate import run_trials

    soft = ExpertGains(ca=0.5, cb=0.25, cg=2.0, c1=3.0)

    class Clone:
        name = "clone"

        def __init__(self, gains, recorded):
            self.gains, self.metadata = gains, {"expert": dataclasses.asdict(recorded)}

        def reset(self, scenario, batch, seed):
            self.sc = scenario

        def __call__(self, p, v, p_r, v_r, obstacles):
            return expert_action(p, v, p_r, v_r, obstacles, self.sc.rc, self.gains, self.sc.umax)

    s = dataclasses.replace(training_scenario(8), steps=60)
    own = run_trials(s, Clone(soft, soft), 2, 0, progress=False).summary()
    other = run_trials(s, Clone(soft, ExpertGains()), 2, 0, progress=False).summary()
    assert own["mae"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert other["mae"]["mean"] > 0.1


def test_train_with_a_named_gain_set_labels_with_it_and_records_it(tmp_path, train_here):
    """`crazyflock train --expert-gains soft`: the data's labels are the soft expert's, the
    folder records the set, and sim's MAE is then measured against it; a bad name is one line.
    The training runs in this process (the train_here fixture), the bad name in a real one."""
    import json
    import subprocess
    import sys

    pytest.importorskip("torch")

    from crazyflock.control.expert import gain_set
    from crazyflock.learn.data import Dataset

    tiny = ("--model", "stgnn", "--L", "1", "--n", "4", "--steps", "30", "--expert-episodes", "6",
            "--iterations", "1", "--episodes-per-iter", "6", "--epochs", "1", "--dagger-epochs",
            "1", "--hidden", "16", "--quiet", "--device", "cpu")
    out, data = tmp_path / "m", tmp_path / "d.npz"
    argv = [*tiny, "--out", str(out), "--data", str(data)]
    assert train_here(*argv, "--expert-gains", "soft") == 0
    meta = json.loads((out / "metadata.json").read_text())
    soft = gain_set("soft")
    assert meta["expert_gains"] == "soft" and meta["recipe"]["expert_gains"] == "soft"
    assert meta["expert"] == dataclasses.asdict(soft)
    d = Dataset.load(data)
    s = dataclasses.replace(training_scenario(4), steps=30)
    w = World(s, 6, seed=10_000)      # expert_dataset's episodes: seed 10_000 + training seed
    p_r, v_r = w.leader()
    u = expert_action(w.p, w.v, p_r, v_r, w.obstacles, s.rc, soft, s.umax)
    np.testing.assert_allclose(d.U[:, 0], u, rtol=1e-6, atol=1e-5)
    assert not np.allclose(u, expert_action(w.p, w.v, p_r, v_r, w.obstacles, s.rc, umax=s.umax))
    bad = subprocess.run([sys.executable, "-m", "crazyflock.cli", "train", *argv, "--expert-gains",
                          "wobbly"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--expert-gains: invalid choice: 'wobbly'" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_soft_gains_keep_the_expert_flying_like_the_paper():
    """The named "soft" set (docs/learning.md): C = 1 and tau within 10 % of the paper's at
    N = 20..50, 20 seeded trials (tools/label_saturation.py prints the same table)."""
    from crazyflock.control.expert import ExpertController, gain_set
    from crazyflock.evaluate import run_trials

    for n, paper in ((20, 0.97), (30, 1.17), (40, 1.29), (50, 1.39)):
        s = run_trials(training_scenario(n), ExpertController(gain_set("soft")), 20, seed=0,
                       progress=False).summary()
        assert s["completion_rate"] == 1.0, n
        assert abs(s["tau"]["mean"] / paper - 1.0) <= 0.10, (n, s["tau"]["mean"])
