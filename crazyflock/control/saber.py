"""Olfati-Saber's decentralized flocking (Olfati-Saber 2006, Algorithm 3): the paper's baseline.

    u_i = u_alpha + u_beta + u_gamma
    u_alpha = c1a sum_{j: |q_ij| < r} phi_alpha(|q_j - q_i|_s) n_ij + c2a sum_j a_ij (p_j - p_i)
    u_beta  = c1b sum_{k: |q_hat_k - q_i| < r'} phi_beta(|q_hat_k - q_i|_s) n_ik
              + c2b sum_k b_ik (p_hat_k - p_i)
    u_gamma = -c1g sigma_1(q_i - q_r) - c2g (p_i - p_r)

(q: positions, p: velocities in Olfati-Saber's notation; |z|_s the sigma-norm.) Each robot uses
only neighbours within Rc, obstacles (beta agents) within r', and the leader.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crazyflock.control import use_batch_kernel
from crazyflock.world.obstacles import beta_agents


@dataclass(frozen=True)
class SaberParams:
    """Olfati-Saber's constants with his lengths (d = 7, r = 1.2 d) scaled so that r = Rc.

    d_ratio: d = r / 1.2 = 0.833 m at Rc = 1 (his kappa = r / d = 1.2).
    beta_ratio: d' = 0.6 d = 0.5 m from an obstacle's rim, r' = 1.2 d' = 0.6 m (his values).
    eps = 0.1 (sigma-norm), h_alpha = 0.2 (alpha bump), h_beta = 0.9 (beta bump), a = b = 5
    (action function, even) are his; the gains c1*/c2* are ours (his lengths were 8.4x larger, so
    the action function's output, O(a) at his scale, needs a larger gain here), c2 = 2 sqrt(c1).
    """

    d_ratio: float = 1.0 / 1.2
    beta_ratio: float = 0.6
    eps: float = 0.1
    h_alpha: float = 0.2
    h_beta: float = 0.9
    a: float = 5.0
    b: float = 5.0
    c1a: float = 30.0
    c1b: float = 300.0
    c1g: float = 1.0

    @property
    def c2a(self) -> float:
        return 2.0 * float(np.sqrt(self.c1a))

    @property
    def c2b(self) -> float:
        return 2.0 * float(np.sqrt(self.c1b))

    @property
    def c2g(self) -> float:
        return 2.0 * float(np.sqrt(self.c1g))


def sigma_norm(z, eps):
    """|z|_s = (sqrt(1 + eps |z|^2) - 1) / eps over the last axis."""
    return (np.sqrt(1.0 + eps * (z * z).sum(-1)) - 1.0) / eps


def _sigma_grad(z, eps):
    return z / np.sqrt(1.0 + eps * (z * z).sum(-1, keepdims=True))


def _sigma1(z):
    return z / np.sqrt(1.0 + z * z)


def bump(s, h):
    """rho_h: 1 below h, a cosine down to 0 at 1, 0 beyond."""
    s = np.asarray(s, dtype=np.float64)
    mid = 0.5 * (1.0 + np.cos(np.pi * (s - h) / (1.0 - h)))
    return np.where(s < h, 1.0, np.where(s < 1.0, mid, 0.0))


def _phi(z, a, b):
    c = abs(a - b) / np.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * _sigma1(z + c) + (a - b))


def saber_action(p, v, p_r, v_r, obstacles, rc: float = 1.0, params: SaberParams = SaberParams(),
                 umax: float | None = 10.0, backend: str = "auto") -> np.ndarray:
    """Olfati-Saber acceleration `(..., N, 2)` (clipped to +-umax per axis; None: raw).

    backend: "numpy" (the reference), "numba" (compiled, batches `(B, N, 2)` only) or "auto"
    (numba for batches, numpy for a single swarm)."""
    s = params
    p = np.asarray(p, dtype=np.float64)
    if use_batch_kernel(backend, p):
        return _saber_numba(p, v, p_r, v_r, obstacles, rc, params, umax)
    v = np.asarray(v, dtype=np.float64)
    n = p.shape[-2]
    r_a = sigma_norm(np.array([rc]), s.eps)[()]
    d_a = sigma_norm(np.array([s.d_ratio * rc]), s.eps)[()]
    # alpha: neighbours within Rc
    q_ji = p[..., None, :, :] - p[..., :, None, :]            # q_j - q_i, (..., N, N, 2)
    z = sigma_norm(q_ji, s.eps)
    near = ((q_ji * q_ji).sum(-1) < rc * rc) & ~np.eye(n, dtype=bool)
    a_ij = bump(z / r_a, s.h_alpha) * near
    phi_a = a_ij * _phi(z - d_a, s.a, s.b)
    u = s.c1a * (phi_a[..., None] * _sigma_grad(q_ji, s.eps)).sum(-2)
    u += s.c2a * (a_ij[..., None] * (v[..., None, :, :] - v[..., :, None, :])).sum(-2)
    # beta: agents on obstacles within r'
    obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    if len(obs):
        d_b_len = s.beta_ratio * s.d_ratio * rc
        d_b = sigma_norm(np.array([d_b_len]), s.eps)[()]
        p_hat, v_hat, rb = beta_agents(p, v, obs)
        q_ki = p_hat - p[..., :, None, :]
        zb = sigma_norm(q_ki, s.eps)
        b_ik = bump(zb / d_b, s.h_beta) * (rb < 1.2 * d_b_len)
        phi_b = b_ik * (_sigma1(zb - d_b) - 1.0)
        u += s.c1b * (phi_b[..., None] * _sigma_grad(q_ki, s.eps)).sum(-2)
        u += s.c2b * (b_ik[..., None] * (v_hat - v[..., :, None, :])).sum(-2)
    # gamma: the leader
    p_r = np.asarray(p_r, dtype=np.float64)[..., None, :]
    v_r = np.asarray(v_r, dtype=np.float64)[..., None, :]
    e = p - p_r
    u += -s.c1g * e / np.sqrt(1.0 + (e * e).sum(-1, keepdims=True)) - s.c2g * (v - v_r)
    return u if umax is None else np.clip(u, -umax, umax)


def _saber_numba(p, v, p_r, v_r, obstacles, rc, s, umax):
    from crazyflock.control._kernels import saber_batch_kernel
    from crazyflock.world._kernels import batch_arrays

    d_b_len = s.beta_ratio * s.d_ratio * rc
    sig = lambda x: (np.sqrt(1.0 + s.eps * x * x) - 1.0) / s.eps  # noqa: E731
    k = np.array([s.eps, rc, sig(rc), sig(s.d_ratio * rc), s.h_alpha, s.h_beta, s.a, s.b,
                  abs(s.a - s.b) / np.sqrt(4.0 * s.a * s.b), s.c1a, s.c2a, s.c1b, s.c2b, s.c1g,
                  s.c2g, sig(d_b_len), 1.2 * d_b_len, 1e300 if umax is None else umax],
                 dtype=np.float64)
    p, v, pr, vr, obs = batch_arrays(p, v, p_r, v_r, obstacles)
    u = np.empty_like(p)
    saber_batch_kernel(p, v, pr, vr, obs, k, u)
    return u


class SaberController:
    """Olfati-Saber as a `Controller` (stateless)."""

    name = "saber"

    def __init__(self, params: SaberParams = SaberParams()):
        self.params = params

    def reset(self, scenario, batch: int, seed: int) -> None:
        self.rc, self.umax = scenario.rc, scenario.umax
        z = np.zeros((1, 2, 2))  # compile / load the kernel now: start-up, not simulation
        saber_action(z + [[[0.0], [0.5]]], z, z[0, 0], z[0, 0], scenario.obstacles, self.rc,
                     self.params, self.umax)

    def __call__(self, p, v, p_r, v_r, obstacles):
        return saber_action(p, v, p_r, v_r, obstacles, self.rc, self.params, self.umax)
