"""crazyflock.poly.piecewise: the one piece lookup of the station's trajectories and the twin's planner."""

import numpy as np

from crazyflock.poly import ORDER, PolyTrajectory, piecewise


def _two_pieces():
    """x = 1 for 1 s, then x = 1 + 2 tau for 2 s (y, z, yaw zero): ends at 1 and 3 s."""
    c = np.zeros((2, 4, ORDER))
    c[0, 0, 0] = 1.0
    c[1, 0, :2] = 1.0, 2.0
    return c, np.array([1.0, 3.0])


def test_piecewise_picks_the_first_piece_ending_at_or_after_the_time():
    c, ends = _two_pieces()
    tau = np.array([0.0, 0.5, 1.0, 1.5, 3.0, 4.0])   # 4.0: past the end, the last piece goes on
    p, v, a = piecewise(c, ends, tau)
    np.testing.assert_allclose(p[:, 0], [1.0, 1.0, 1.0, 2.0, 5.0, 7.0])
    np.testing.assert_allclose(v[:, 0], [0.0, 0.0, 0.0, 2.0, 2.0, 2.0])
    np.testing.assert_allclose(a, 0.0)


def test_piecewise_one_plan_per_time_with_unused_slots():
    c, ends = _two_pieces()
    one = np.zeros((1, 4, ORDER))
    one[0, 1, 1] = 3.0                                # y = 3 tau in a plan of one piece
    plans = np.stack([c, np.concatenate([one, np.zeros((1, 4, ORDER))])])
    plan_ends = np.array([ends, [2.0, np.inf]])      # the second plan's second slot is unused
    p, v, _ = piecewise(plans, plan_ends, np.array([1.5, 1.5]))
    np.testing.assert_allclose(p[:, :2], [[2.0, 0.0], [0.0, 4.5]])
    np.testing.assert_allclose(v[:, :2], [[2.0, 0.0], [0.0, 3.0]])
    shared = piecewise(c, ends, np.array([0.5, 2.0]))
    per_time = piecewise(np.stack([c, c]), np.stack([ends, ends]), np.array([0.5, 2.0]))
    for x, y in zip(shared, per_time):
        np.testing.assert_array_equal(x, y)


def test_trajectory_state_holds_at_rest_outside_its_time():
    c, ends = _two_pieces()
    p, v = PolyTrajectory(c, np.diff(ends, prepend=0.0)).state(np.array([-1.0, 2.0, 3.0, 9.0]))
    np.testing.assert_allclose(p[:, 0], [1.0, 3.0, 5.0, 5.0])
    np.testing.assert_allclose(v[:, 0], [0.0, 2.0, 2.0, 0.0])
