"""numba kernels for the world's per-tick tests (compiled on first use, cached on disk)."""

from __future__ import annotations

import numpy as np
from numba import njit


def kernel_array(x, shape=None, dtype=np.float64) -> np.ndarray:
    """x as a C-contiguous, writeable array (broadcast to `shape`): one numba signature for
    every call (a read-only view, e.g. from np.broadcast_to, would compile a second one)."""
    a = np.asarray(x, dtype=dtype)
    if shape is not None and a.shape != tuple(shape):
        a = np.broadcast_to(a, shape)
    if a.flags.carray:                             # C-contiguous, aligned, writeable: the common
        return a                                   # case, without np.require's cost
    return np.array(a, dtype=dtype, order="C")


def batch_arrays(p, v, p_r, v_r, obstacles):
    """A batch of swarms as the batch kernels take it: p, v `(B, N, 2)`, the leader's p_r, v_r
    `(B, 2)` (v, p_r, v_r broadcast) and the obstacles `(K, 3)`, each a `kernel_array`."""
    p = kernel_array(p)
    B = p.shape[0]
    return (p, kernel_array(v, p.shape), kernel_array(p_r, (B, 2)), kernel_array(v_r, (B, 2)),
            kernel_array(np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)))


@njit(fastmath=True, cache=True)
def min_pair_distance_kernel(p, out):
    """out[b] <- smallest distance between two robots of swarm b; p `(B, N, 2)`."""
    B, N = p.shape[0], p.shape[1]
    for b in range(B):
        m2 = 1e300
        for i in range(N):
            for j in range(i + 1, N):
                dx = p[b, i, 0] - p[b, j, 0]
                dy = p[b, i, 1] - p[b, j, 1]
                r2 = dx * dx + dy * dy
                if r2 < m2:
                    m2 = r2
        out[b] = np.sqrt(m2) if N >= 2 else np.inf


@njit(fastmath=True, cache=True)
def _features(dvx, dvy, dx, dy, out, o, w):
    """out[o:o+6] += w * [dv, d / r, d / r^2] (as observe.relative_features)."""
    r2 = max(dx * dx + dy * dy, 1e-12)
    r = np.sqrt(r2)
    out[o] += w * dvx
    out[o + 1] += w * dvy
    out[o + 2] += w * dx / r
    out[o + 3] += w * dy / r
    out[o + 4] += w * dx / r2
    out[o + 5] += w * dy / r2


@njit(fastmath=True, cache=True)
def observe_kernel(p, v, pr, vr, obs, rc, adj, use_adj, out):
    """The 18-dim observation (paper Eq. 10-13) for a batch, serial; see `observe.observe`."""
    B, N = p.shape[0], p.shape[1]
    K = obs.shape[0]
    rc2 = rc * rc
    for b in range(B):
        for i in range(N):
            x = out[b, i]
            for f in range(18):
                x[f] = 0.0
            cnt = 0
            for j in range(N):
                if j == i:
                    continue
                dx = p[b, i, 0] - p[b, j, 0]
                dy = p[b, i, 1] - p[b, j, 1]
                if use_adj:
                    near = adj[b, i, j]
                else:
                    near = dx * dx + dy * dy <= rc2
                if near:
                    cnt += 1
                    _features(v[b, i, 0] - v[b, j, 0], v[b, i, 1] - v[b, j, 1], dx, dy, x, 0, 1.0)
            if cnt > 0:
                for f in range(6):
                    x[f] /= cnt
            for k in range(K):
                dx = p[b, i, 0] - obs[k, 0]
                dy = p[b, i, 1] - obs[k, 1]
                dist = np.sqrt(dx * dx + dy * dy)
                rk = obs[k, 2]
                if dist - rk <= rc:
                    sd = max(dist, 1e-9)
                    mu = rk / sd
                    ax = dx / sd
                    ay = dy / sd
                    av = ax * v[b, i, 0] + ay * v[b, i, 1]
                    vhx = mu * (v[b, i, 0] - ax * av)
                    vhy = mu * (v[b, i, 1] - ay * av)
                    _features(v[b, i, 0] - vhx, v[b, i, 1] - vhy, (1.0 - mu) * dx,
                              (1.0 - mu) * dy, x, 6, 1.0)
            _features(v[b, i, 0] - vr[b, 0], v[b, i, 1] - vr[b, 1], p[b, i, 0] - pr[b, 0],
                      p[b, i, 1] - pr[b, 1], x, 12, 1.0)
