"""The information model: range, one tick of delay, latency, seeded loss and its fallback."""

import numpy as np
import pytest

from crazyflock.comm import Radio, fits_p2p, in_range, message_bytes, pad_inbox
from crazyflock.errors import UserError

P = np.array([[0.0, 0.0], [0.9, 0.0], [1.8, 0.0], [5.0, 5.0]])  # chain 0-1-2, robot 3 alone


def _run(radio, ticks, p=P):
    """Robot j broadcasts [j, t] at tick t; returns per tick (inbox, mask, heard)."""
    out = []
    n = p.shape[-2]
    for t in range(ticks):
        inbox, mask = radio.receive(p)
        out.append((inbox, mask, radio.heard.copy(), radio.sources.copy()))
        msg = np.stack(np.broadcast_arrays(np.arange(n, dtype=float), float(t)), -1)
        radio.send(np.broadcast_to(msg, p.shape[:-2] + (n, 2)))
    return out


def test_in_range_matches_rc_and_excludes_self():
    adj = in_range(P, 1.0)
    assert adj.tolist() == [[False, True, False, False], [True, False, True, False],
                            [False, True, False, False], [False, False, False, False]]
    assert not in_range(P, 1.0, active=[True, False, True, True]).any()


def test_one_tick_delay_and_padding():
    out = _run(Radio(4, 2), 3)
    inbox, mask, heard, src = out[0]
    assert not heard.any() and mask.shape == (4, 1) and not mask.any()  # nothing sent yet
    inbox, mask, heard, src = out[2]
    assert mask.shape == (4, 2)                      # K = max in-degree (robot 1 hears 0 and 2)
    assert mask.tolist() == [[1, 0], [1, 1], [1, 0], [0, 0]]
    assert src.tolist() == [[1, -1], [0, 2], [1, -1], [-1, -1]]
    assert inbox[1].tolist() == [[0.0, 1.0], [2.0, 1.0]]   # messages of tick t-1 = 1
    assert (inbox[3] == 0).all()


def test_latency_adds_ticks():
    out = _run(Radio(4, 2, latency=2), 5)
    assert not any(o[2].any() for o in out[:3])
    assert out[4][0][1].tolist() == [[0.0, 1.0], [2.0, 1.0]]  # tick 4 hears tick 1


def test_batched_equals_single_swarm():
    pb = np.stack([P, P[::-1]])
    batched = _run(Radio(4, 2, batch_shape=(2,)), 3, pb)
    for b in range(2):
        single = _run(Radio(4, 2), 3, pb[b])
        for (ib, mb, hb, _), (i1, m1, h1, _) in zip(batched, single):
            k = m1.shape[-1]
            assert np.array_equal(hb[b], h1)
            assert np.array_equal(mb[b][:, :k], m1) and not mb[b][:, k:].any()
            assert np.array_equal(ib[b][:, :k], i1)


def test_loss_rate_is_seeded_and_about_right():
    p = np.zeros((50, 2)) + np.random.default_rng(0).uniform(0, 0.5, (50, 2))
    a = Radio(50, 1, loss=0.3, max_age=0, seed=7)
    b = Radio(50, 1, loss=0.3, max_age=0, seed=7)
    fresh = []
    for t in range(20):
        a.receive(p), b.receive(p)
        assert np.array_equal(a.heard, b.heard)
        if t:
            fresh.append(a.fresh.sum() / (50 * 49))
        a.send(np.zeros((50, 1))), b.send(np.zeros((50, 1)))
    assert abs(np.mean(fresh) - 0.7) < 0.02


def test_lost_message_falls_back_to_last_heard_then_expires():
    radio = Radio(2, 1, loss=0.5, max_age=2, seed=0)
    p = np.array([[0.0, 0.0], [0.5, 0.0]])
    last, age = None, None
    for t in range(200):
        inbox, mask = radio.receive(p)
        if radio.fresh[0, 1]:
            last, age = t - 1, 0
        elif last is not None:
            age += 1
        if last is not None and age <= 2:
            assert radio.heard[0, 1] and inbox[0, 0, 0] == last  # stale message, as is
        else:
            assert not radio.heard[0, 1]
        radio.send(np.array([[t], [t]], dtype=float))
    # out of range: never heard, even with a fresh cache
    radio.receive(np.array([[0.0, 0.0], [3.0, 0.0]]))
    assert not radio.heard.any()


def test_message_size_and_bad_config():
    assert message_bytes(24, "fp32") == 96 and message_bytes(24, "fp16") == 48
    assert fits_p2p(24, "fp16") and not fits_p2p(24, "fp32") and fits_p2p(8, "fp32")
    with pytest.raises(UserError, match="loss"):
        Radio(3, 2, loss=1.5)
    with pytest.raises(UserError, match="latency"):
        Radio(3, 2, latency=-1)


def test_pad_inbox_per_link_values():
    heard = np.array([[[False, True], [True, False]]])
    vals = np.arange(8, dtype=float).reshape(1, 2, 2, 2)
    inbox, mask, src = pad_inbox(heard, vals)
    assert inbox[0, 0, 0].tolist() == [2.0, 3.0] and inbox[0, 1, 0].tolist() == [4.0, 5.0]


@pytest.mark.parametrize("per_receiver", [False, True])
def test_numba_packing_equals_numpy(per_receiver):
    """The compiled range test and inbox packing give numpy's arrays exactly."""
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 2.0, (3, 9, 2))
    p[0, 1] = p[0, 0] + [1.0, 0.0]                          # exactly at Rc: in range
    active = rng.uniform(size=(3, 9)) < 0.8
    assert in_range(p, 1.0, backend="numpy")[0, 0, 1]
    for act in (None, active):
        ref = in_range(p, 1.0, act, backend="numpy")
        assert ref.any() and not ref.all()
        assert np.array_equal(in_range(p, 1.0, act, backend="numba"), ref)
    assert np.array_equal(in_range(p[1], 1.0, backend="numba"), in_range(p[1], 1.0, backend="numpy"))
    heard = in_range(p, 1.0, active)
    shape = (3, 9, 9, 4) if per_receiver else (3, 9, 4)
    values = rng.normal(size=shape)
    for dtype in (np.float32, np.float64):
        a = pad_inbox(heard, values, dtype, backend="numpy")
        b = pad_inbox(heard, values, dtype, backend="numba")
        for x, y in zip(a, b):
            assert x.dtype == y.dtype and np.array_equal(x, y)
    empty = pad_inbox(np.zeros((1, 3, 3), bool), np.ones((1, 3, 2)), backend="numba")
    assert empty[0].shape == (1, 3, 1, 2) and not empty[1].any() and (empty[2] == -1).all()
