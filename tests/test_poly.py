"""crazyflock.poly on hand-computed cases: `piecewise`, the one piece lookup of the station's trajectories
and the twin's planner; `path_fault`, the one takeoff / landing path check of config and mission."""

import numpy as np
import pytest

from crazyflock.poly import ORDER, PathFault, PolyTrajectory, path_fault, piecewise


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


def test_path_fault_box_first_then_the_first_post_it_nears():
    q = np.column_stack([np.linspace(0.0, 2.0, 5), np.zeros(5)])      # x 0, 0.5 .. 2 along y = 0
    posts = np.array([[5.0, 0.0, 0.1], [1.0, 0.3, 0.1], [1.5, 0.0, 0.2]])
    lo, hi = np.array([-1.0, -1.0]), np.array([1.8, 1.0])
    assert path_fault(q, lo, hi, posts, 0.5) == PathFault(4)           # x = 2 > 1.8: the box comes first
    f = path_fault(q, None, None, posts, 0.25)                         # post 1: 0.3 - 0.1 = 0.2 m at x = 1
    assert (f.sample, f.post) == (2, 1) and f.clear == pytest.approx(0.2)
    f = path_fault(q, None, None, posts, 0.15)                         # post 2: -0.2 m, inside it
    assert (f.sample, f.post) == (3, 2) and f.clear == pytest.approx(-0.2)
    assert path_fault(q, lo - 1, hi + 1, posts[:1], 0.15) is None
    assert path_fault(q, lo - 1, hi + 1, np.zeros((0, 3)), 0.15) is None
