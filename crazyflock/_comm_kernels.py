"""numba kernels for `crazyflock.comm`'s per-tick packing (compiled on first use, cached on disk).

Same results as the numpy reference, bit for bit (they only compare and copy; no fastmath, so
the range test rounds exactly as numpy's): `tests/test_comm.py` checks both backends agree.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def in_range_kernel(p, rc2, act, use_act, out):
    """out[b, i, j] <- j within rc of i (i != j), both active; p `(B, N, 2)`."""
    B, N = p.shape[0], p.shape[1]
    for b in range(B):
        for i in range(N):
            for j in range(N):
                dx = p[b, i, 0] - p[b, j, 0]
                dy = p[b, i, 1] - p[b, j, 1]
                ok = i != j and dx * dx + dy * dy <= rc2
                if use_act:
                    ok = ok and act[b, i] and act[b, j]
                out[b, i, j] = ok


@njit(cache=True)
def max_degree_kernel(heard):
    B, N = heard.shape[0], heard.shape[1]
    k = 0
    for b in range(B):
        for i in range(N):
            c = 0
            for j in range(N):
                if heard[b, i, j]:
                    c += 1
            k = max(k, c)
    return k


@njit(cache=True)
def pad_inbox_kernel(heard, values, per_receiver, inbox, mask, src):
    """Heard senders first, in index order, into inbox `(B, N, K, S)` (zeros elsewhere), mask,
    src (-1 for padding). values `(B, R, N, S)`: R = N (values[b, i, j]: what i got from j)
    when per_receiver, else R = 1 (one broadcast per sender)."""
    B, N, K, S = inbox.shape
    for b in range(B):
        for i in range(N):
            r = i if per_receiver else 0
            k = 0
            for j in range(N):
                if heard[b, i, j]:
                    for s in range(S):
                        inbox[b, i, k, s] = values[b, r, j, s]
                    mask[b, i, k] = 1.0
                    src[b, i, k] = j
                    k += 1
            for kk in range(k, K):
                for s in range(S):
                    inbox[b, i, kk, s] = 0.0
                mask[b, i, kk] = 0.0
                src[b, i, kk] = -1
