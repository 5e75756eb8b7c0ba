"""The 18-dim local observation X_i, paper Eq. (10)-(13): the only input a decentralized policy gets.

    X_ij = [v_i - v_j, (p_i - p_j) / r_ij, (p_i - p_j) / r_ij^2]                  (Eq. 10)
    X_i  = [ mean_{j in N_i} X_ij ;                 neighbours within Rc         (Eq. 11)
             sum_{obstacles k within Rc} X_ik ;     robot vs its beta agent      (Eq. 12)
             X_i^gamma ]                            robot vs the leader          (Eq. 13)

A term with nothing in range is zero. Nothing outside Rc of robot i enters X_i.
"""

from __future__ import annotations

import numpy as np

from crazyflock._lazy import Lazy
from crazyflock.world.obstacles import beta_agents

_W = Lazy("crazyflock.world._kernels")    # numba: imported on first use

OBS_DIM = 18
# Version tag of this observation, recorded in model folders and ONNX files and checked at load:
# bump it whenever what `observe` computes changes, so old policies are refused, not misfed.
OBS_SPEC = "crazyflock-obs18/1"
_TINY = 1e-12


def neighbours(p, rc: float) -> np.ndarray:
    """adj `(..., N, N)` bool: adj[..., i, j] when robot j is within rc of robot i (j != i)."""
    p = np.asarray(p, dtype=np.float64)
    d = p[..., :, None, :] - p[..., None, :, :]
    return ((d * d).sum(-1) <= rc * rc) & ~np.eye(p.shape[-2], dtype=bool)


def relative_features(dv, dp) -> np.ndarray:
    """[dv, dp / r, dp / r^2] `(..., 6)` for velocity and position offsets `(..., 2)`."""
    r2 = np.maximum((dp * dp).sum(-1, keepdims=True), _TINY)
    r = np.sqrt(r2)
    return np.concatenate([dv, dp / r, dp / r2], axis=-1)


def observe(p, v, p_r, v_r, obstacles, rc: float = 1.0, adj=None, backend: str = "auto") -> np.ndarray:
    """X `(..., N, 18)` float64. p, v `(..., N, 2)`; p_r, v_r `(..., 2)`; obstacles `(K, 3)`.

    `adj` `(..., N, N)` may replace the range test (e.g. a comm model's who-heard-whom; its
    diagonal is ignored).
    backend: "numpy" (the reference), "numba" (one swarm `(N, 2)` or a batch `(B, N, 2)`) or
    "auto" (numba for those, numpy otherwise). numba matters on board too: for a 6-drone swarm
    numpy's N x N temporaries cost more than the arithmetic (tools/bench_policy.py)."""
    p = np.asarray(p, dtype=np.float64)
    if backend == "numba" or (backend == "auto" and p.ndim in (2, 3)):
        if p.ndim == 2:
            a = None if adj is None else np.asarray(adj)[None]
            return _observe_numba(p[None], np.asarray(v)[None], np.asarray(p_r)[None],
                                  np.asarray(v_r)[None], obstacles, rc, a)[0]
        return _observe_numba(p, v, p_r, v_r, obstacles, rc, adj)
    if backend not in ("numpy", "auto"):
        raise ValueError(f"backend: 'auto', 'numpy' or 'numba', not {backend!r}")
    v = np.asarray(v, dtype=np.float64)
    n = p.shape[-2]
    adj = neighbours(p, rc) if adj is None else np.asarray(adj, dtype=bool) & ~np.eye(n, dtype=bool)
    x_ij = relative_features(v[..., :, None, :] - v[..., None, :, :],
                             p[..., :, None, :] - p[..., None, :, :])   # (..., N, N, 6)
    count = adj.sum(-1, keepdims=True)
    x_a = (x_ij * adj[..., None]).sum(-2) / np.maximum(count, 1)
    obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    if len(obs):
        p_hat, v_hat, rb = beta_agents(p, v, obs)
        x_ik = relative_features(v[..., :, None, :] - v_hat, p[..., :, None, :] - p_hat)
        x_b = (x_ik * (rb <= rc)[..., None]).sum(-2)
    else:
        x_b = np.zeros_like(x_a)
    p_r = np.asarray(p_r, dtype=np.float64)[..., None, :]
    v_r = np.asarray(v_r, dtype=np.float64)[..., None, :]
    x_g = relative_features(v - v_r, p - p_r)
    return np.concatenate([x_a, x_b, x_g], axis=-1)


def _observe_numba(p, v, p_r, v_r, obstacles, rc, adj):
    if p.ndim != 3:
        raise ValueError(f"backend 'numba' takes (N, 2) or (B, N, 2) arrays, got shape {p.shape}")
    B, N, _ = p.shape
    p, v, pr, vr, obs = _W.batch_arrays(p, v, p_r, v_r, obstacles)
    use_adj = adj is not None
    a = (_W.kernel_array(adj, (B, N, N), np.bool_)
         if use_adj else np.zeros((0, 0, 0), dtype=np.bool_))
    out = np.empty((B, N, OBS_DIM))
    _W.observe_kernel(p, v, pr, vr, obs, float(rc), a, use_adj, out)
    return out
