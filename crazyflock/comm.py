"""The information model: who hears whom, and how old what they hear is (numpy only).

Implemented once and used everywhere a policy runs -- batched in training and `crazyflock sim`,
per swarm on the ground station:

* At tick t robot i knows its own observation X_i(t). From every robot j within Rc of it at
  tick t it receives the message j broadcast at tick t-1 (plus `latency` extra ticks). Messages
  carry what the sender computed from what *it* heard the tick before, so information from an
  l-hop neighbour is l ticks old (paper Sec. III-C, Tolstaya et al.'s delayed aggregation).
* Each link-message is lost i.i.d. with probability `loss` (seeded).
* Fallback for a lost message: if j is within Rc but its packet was lost, i uses the last
  message it did receive from j, as is (stale), provided it is at most `max_age` ticks old;
  otherwise i does not hear j this tick (j drops out of i's neighbour mean). A robot out of
  range is never heard, so with `loss = 0` this is exactly the training information model.
  (A real receiver cannot tell a lost packet from a departed neighbour; the emulator uses the
  difference so that loss-free emulation equals the model's training conditions.)

Per tick: `inbox, mask = radio.receive(p)` -> run the policy -> `radio.send(messages)`.
`receive` pads each robot's inbox to K = the largest number of messages any robot heard this
tick; `heard[..., i, j]` says i used a message from j this tick.
"""

from __future__ import annotations

import math

import numpy as np

from crazyflock._lazy import Lazy
from crazyflock.errors import UserError

_C = Lazy("crazyflock._comm_kernels")    # numba: imported on first use
_W = Lazy("crazyflock.world._kernels")

P2P_PAYLOAD_BYTES = 60  # Crazyflie P2P radio packet payload (firmware P2P_MAX_DATA_SIZE)


def message_bytes(message_dim: int, dtype: str = "fp16") -> int:
    """Payload of one message: `message_dim` numbers in fp32 (4 B) or fp16 (2 B)."""
    size = {"fp32": 4, "fp16": 2}.get(dtype)
    if size is None:
        raise UserError(f"dtype: expected 'fp32' or 'fp16', got {dtype!r}")
    return int(message_dim) * size


def fits_p2p(message_dim: int, dtype: str = "fp16", header_bytes: int = 1) -> bool:
    """Whether one message (plus a sender-id header) fits one 60-byte Crazyflie P2P packet."""
    return message_bytes(message_dim, dtype) + header_bytes <= P2P_PAYLOAD_BYTES


_NO_ACT = np.ones((1, 1), np.bool_)    # in_range_kernel's `act` when every robot is active


def in_range(p, rc: float, active=None, backend: str = "auto") -> np.ndarray:
    """`(..., N, N)` bool: j within rc of i (i != j), both active (observe.neighbours' rule).
    backend: "numpy" (the reference) or "numba"/"auto" (the same booleans, without the N x N
    temporaries: most of a small swarm's tick is numpy call overhead)."""
    p = np.asarray(p, dtype=np.float64)
    n = p.shape[-2]
    if _use_numba(backend):
        kernel_array = _W.kernel_array
        lead = p.shape[:-2]
        b = math.prod(lead)
        pk = kernel_array(p.reshape(b, n, 2))
        act = (kernel_array(active, lead + (n,), np.bool_).reshape(b, n)
               if active is not None else _NO_ACT)
        out = np.empty((b, n, n), np.bool_)
        _C.in_range_kernel(pk, float(rc) * float(rc), act, active is not None, out)
        return out.reshape(lead + (n, n))
    d2 = ((p[..., :, None, :] - p[..., None, :, :]) ** 2).sum(-1)
    adj = (d2 <= rc * rc) & ~np.eye(n, dtype=bool)
    if active is not None:
        a = np.asarray(active, dtype=bool)
        adj &= a[..., :, None] & a[..., None, :]
    return adj


def _use_numba(backend: str) -> bool:
    if backend not in ("auto", "numpy", "numba"):
        raise ValueError(f"backend: 'auto', 'numpy' or 'numba', not {backend!r}")
    return backend != "numpy"


def pad_inbox(heard: np.ndarray, values: np.ndarray, dtype=np.float32, backend: str = "auto"):
    """Pack what each robot heard into a padded inbox.

    heard `(B, N, N)` bool; values `(B, N, N, S)` (values[b, i, j]: what i got from j) or
    `(B, N, S)` (the same message from j for every receiver). Returns inbox `(B, N, K, S)` of
    `dtype`, mask `(B, N, K)` of `dtype` and sources `(B, N, K)` int (-1 for padding), K = max
    in-degree (at least 1, so shapes never collapse). Heard senders come first, in index order.
    backend "numpy" is the reference; "numba"/"auto" give the same arrays.
    """
    b, n = heard.shape[0], heard.shape[1]
    if _use_numba(backend):
        kernel_array = _W.kernel_array
        h = kernel_array(heard, dtype=np.bool_)
        k = max(int(_C.max_degree_kernel(h)), 1)
        per_receiver = values.ndim == 4
        vals = kernel_array(values if per_receiver else values[:, None], dtype=dtype)
        inbox = np.empty((b, n, k, vals.shape[-1]), dtype)
        mask = np.empty((b, n, k), dtype)
        src = np.empty((b, n, k), np.int64)
        _C.pad_inbox_kernel(h, vals, per_receiver, inbox, mask, src)
        return inbox, mask, src
    k = max(int(heard.sum(-1).max(initial=0)), 1)
    order = np.argsort(~heard, axis=-1, kind="stable")[..., :k]            # heard j first
    mask = np.take_along_axis(heard, order, axis=-1)
    bi = np.arange(b)[:, None, None]
    if values.ndim == 3:
        inbox = values[bi, order]                                         # (B, N, K, S)
    else:
        inbox = values[bi, np.arange(n)[None, :, None], order]
    inbox = np.where(mask[..., None], inbox, 0.0).astype(dtype)
    return inbox, mask.astype(dtype), np.where(mask, order, -1)


class Radio:
    """Emulated local-range radio for `batch_shape` swarms of `n` robots (batch_shape=() for one).

    Stateful: call `reset()` at episode start, then per tick `receive(p)` before the policy and
    `send(messages)` after it.
    """

    def __init__(self, n: int, message_dim: int, rc: float = 1.0, batch_shape=(),
                 loss: float = 0.0, latency: int = 0, max_age: int = 5, seed: int = 0,
                 dtype=np.float32):
        if not 0.0 <= float(loss) <= 1.0:
            raise UserError(f"loss: expected a probability in [0, 1], got {loss}")
        if int(latency) < 0:
            raise UserError(f"latency: expected >= 0 ticks, got {latency}")
        if int(max_age) < 0:
            raise UserError(f"max_age: expected >= 0 ticks, got {max_age}")
        self.n, self.s, self.rc = int(n), int(message_dim), float(rc)
        self.batch_shape = tuple(batch_shape)
        self.loss, self.latency, self.max_age = float(loss), int(latency), int(max_age)
        self.seed = seed
        self.dtype = np.dtype(dtype)   # of the messages: float32 as on board, float64 for parity
        self.reset(seed)

    @property
    def _b(self) -> int:
        return math.prod(self.batch_shape)

    def reset(self, seed=None) -> None:
        """Forget everything: no message in flight, empty caches (nothing heard at tick 0)."""
        self.rng = np.random.default_rng(self.seed if seed is None else seed)
        b, n, s = self._b, self.n, self.s
        self._sent: list[np.ndarray | None] = [None] * (self.latency + 1)   # oldest first
        self._cache = np.zeros((b, n, n, s), self.dtype) if self.loss > 0 else None
        self._age = np.full((b, n, n), np.iinfo(np.int32).max // 2, np.int64)
        self.heard = np.zeros(self.batch_shape + (n, n), dtype=bool)
        self.fresh = np.zeros_like(self.heard)
        self.t = 0

    def receive(self, p, active=None):
        """Deliver tick t's messages. p `(*batch_shape, N, 2)` in the frame Rc applies to.

        Returns inbox `(*batch_shape, N, K, S)` and mask `(*batch_shape, N, K)` of `dtype`;
        also sets `heard`, `fresh` (received this tick, not a fallback) and `sources`.
        """
        b, n, s = self._b, self.n, self.s
        p = np.asarray(p, dtype=np.float64).reshape(b, n, 2)
        act = None if active is None else np.asarray(active, bool).reshape(b, n)
        link = in_range(p, self.rc, act)
        msg = self._sent[0]                      # broadcast at t - 1 - latency
        if msg is None:                          # nothing sent yet
            heard = np.zeros((b, n, n), bool)
            inbox, mask, src = pad_inbox(heard, np.zeros((b, n, s), self.dtype), self.dtype)
            fresh = heard
        elif self._cache is None:                # loss-free: every in-range message arrives
            heard = fresh = link
            inbox, mask, src = pad_inbox(heard, msg, self.dtype)
        else:
            fresh = link & (self.rng.random((b, n, n)) >= self.loss)
            self._age += 1
            self._cache = np.where(fresh[..., None], msg[:, None, :, :], self._cache)
            self._age = np.where(fresh, 0, self._age)
            heard = link & (self._age <= self.max_age)
            inbox, mask, src = pad_inbox(heard, self._cache, self.dtype)
        self.t += 1
        shape = self.batch_shape
        self.heard = heard.reshape(shape + (n, n))
        self.fresh = fresh.reshape(shape + (n, n))
        self.sources = src.reshape(shape + src.shape[1:])
        k = inbox.shape[2]
        return inbox.reshape(shape + (n, k, s)), mask.reshape(shape + (n, k))

    def send(self, messages) -> None:
        """Broadcast this tick's messages `(*batch_shape, N, S)`; heard from the next tick on."""
        m = np.asarray(messages, dtype=self.dtype).reshape(self._b, self.n, self.s)
        self._sent = self._sent[1:] + [m.copy()]

    def bytes_per_message(self, dtype: str = "fp16") -> int:
        return message_bytes(self.s, dtype)
