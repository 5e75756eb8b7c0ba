"""The hand-written controllers' one backend rule (crazyflock.control.use_batch_kernel): numba for
batches, numpy for one swarm, one clear error for a swarm given to numba or an unknown backend."""

import numpy as np
import pytest

from crazyflock.control.expert import expert_action
from crazyflock.control.saber import saber_action

OBST = np.array([[2.0, 0.0, 0.3]])


def _swarms(b=2, n=4, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 2, (b, n, 2)), rng.normal(0, 0.3, (b, n, 2)), np.zeros((b, 2)), np.zeros((b, 2))


@pytest.mark.parametrize("action", [expert_action, saber_action], ids=["expert", "saber"])
def test_auto_runs_numba_for_batches_and_numpy_for_one_swarm(action):
    p, v, pr, vr = _swarms()
    auto = action(p, v, pr, vr, OBST)
    np.testing.assert_array_equal(auto, action(p, v, pr, vr, OBST, backend="numba"))
    np.testing.assert_allclose(auto, action(p, v, pr, vr, OBST, backend="numpy"), atol=1e-9)
    one = action(p[0], v[0], pr[0], vr[0], OBST)
    np.testing.assert_array_equal(one, action(p[0], v[0], pr[0], vr[0], OBST, backend="numpy"))


@pytest.mark.parametrize("action", [expert_action, saber_action], ids=["expert", "saber"])
def test_bad_backend_or_shape_is_one_clear_error(action):
    p, v, pr, vr = _swarms()
    with pytest.raises(ValueError, match=r"backend 'numba' takes \(B, N, 2\) arrays, got shape \(4, 2\)"):
        action(p[0], v[0], pr[0], vr[0], OBST, backend="numba")
    with pytest.raises(ValueError, match="backend: 'auto', 'numpy' or 'numba', not 'gpu'"):
        action(p, v, pr, vr, OBST, backend="gpu")
