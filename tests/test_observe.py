"""The 18-dim local observation (paper Eq. 10-13)."""

import numpy as np
import pytest

from crazyflock.observe import neighbours, observe

OBS = np.array([[0.0, -1.5, 1.0]])
P_R, V_R = np.array([-2.0, 0.0]), np.array([1.0, 0.0])


def _case():
    p = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 2.0]])
    v = np.array([[0.5, 0.0], [1.0, 0.0], [3.0, 3.0]])
    return p, v


def test_neighbours_hand_case():
    p, _ = _case()
    adj = neighbours(p, 1.0)
    assert adj.tolist() == [[False, True, False], [True, False, False], [False, False, False]]


def test_18_vector_hand_built_3_robot_case():
    p, v = _case()
    x = observe(p, v, P_R, V_R, OBS, rc=1.0)
    assert x.shape == (3, 18) and x.dtype == np.float64
    # robot 0: one neighbour (robot 1 at +0.5 x); robot 2 is 2 m away
    alpha = [0.5 - 1.0, 0.0, -1.0, 0.0, -0.5 / 0.25, 0.0]
    # obstacle rim 0.5 m below: mu = 2/3, p_hat = (0, -0.5), v_hat = mu * P v = (1/3, 0)
    beta = [0.5 - 1 / 3, 0.0, 0.0, 1.0, 0.0, 1.0 / 0.5]
    # leader 2 m behind, at 1 m/s
    gamma = [0.5 - 1.0, 0.0, 1.0, 0.0, 0.5, 0.0]
    np.testing.assert_allclose(x[0], alpha + beta + gamma)
    # robot 2: nobody and no obstacle in range -> zeros, but the leader term is always there
    np.testing.assert_allclose(x[2, :12], 0.0)
    d = p[2] - P_R
    r = np.linalg.norm(d)
    np.testing.assert_allclose(x[2, 12:], np.r_[v[2] - V_R, d / r, d / r**2])


@pytest.mark.parametrize("where", [(0.0, 1.01), (-3.0, 4.0), (0.9, -0.9)])
def test_robot_outside_rc_leaves_x_i_unchanged(where):
    p, v = _case()
    x = observe(p, v, P_R, V_R, OBS, rc=1.0)
    p2, v2 = p.copy(), v.copy()
    p2[2], v2[2] = where, (-7.0, 2.0)
    x2 = observe(p2, v2, P_R, V_R, OBS, rc=1.0)
    np.testing.assert_array_equal(x2[0], x[0])


def test_batched_matches_single():
    rng = np.random.default_rng(0)
    p, v = rng.uniform(0, 2, (4, 7, 2)), rng.normal(size=(4, 7, 2))
    p_r, v_r = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    x = observe(p, v, p_r, v_r, OBS, 1.0)
    for b in range(4):
        np.testing.assert_allclose(x[b], observe(p[b], v[b], p_r[b], v_r[b], OBS, 1.0),
                                   rtol=1e-12, atol=1e-12)
    assert observe(p, v, p_r, v_r, np.zeros((0, 3)), 1.0)[..., 6:12].any() == False  # noqa: E712


@pytest.mark.parametrize("with_adj", [False, True])
def test_numba_backend_equals_numpy(with_adj):
    rng = np.random.default_rng(1)
    p, v = rng.uniform(0, 2.5, (5, 12, 2)), rng.normal(size=(5, 12, 2))
    p_r, v_r = rng.normal(size=(5, 2)), np.array([1.0, 0.0])
    obs = np.array([[1.0, 1.0, 0.4], [2.0, 0.2, 0.3]])
    adj = rng.uniform(size=(5, 12, 12)) < 0.3 if with_adj else None
    ref = observe(p, v, p_r, v_r, obs, 1.0, adj=adj, backend="numpy")
    fast = observe(p, v, p_r, v_r, obs, 1.0, adj=adj, backend="numba")
    assert ref[..., 6:12].any() and ref[..., :6].any()
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-10)
    one = observe(p[2], v[2], p_r[2], v_r, obs, 1.0, adj=None if adj is None else adj[2],
                  backend="numba")                   # one swarm (N, 2), as on the ground station
    np.testing.assert_allclose(one, ref[2], rtol=1e-10, atol=1e-10)
