"""Piecewise polynomials of the emulated high-level commander: building, transforming, evaluating.

One representation serves every planner command: a drone's plan is P pieces of 8 power-basis
coefficients in the piece's local time for (x, y, z, yaw) -- yaw in degrees, as the rest of the
flight model -- plus each piece's duration. go_to / takeoff / land / spiral are one 7th-order
piece (planner.c), an uploaded trajectory is its poly4d pieces (pptraj.c) or its decompressed
Bezier pieces (pptraj_compressed.c), after time scale, reversal and relative shift/rotation
have been folded into the coefficients once, at start. The flight model then only evaluates.
"""

from __future__ import annotations

import math
import struct
from math import comb

import numpy as np

from crazyflock.poly import ORDER, evaluate, poly7  # noqa: F401 -- the shared poly4d maths

POLY4D_SIZE = 4 * 4 * ORDER + 4   # firmware struct poly4d: float p[4][8]; float duration
DEG = 180.0 / math.pi
_K = np.arange(float(ORDER))


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


# ------------------------------------------------------------------ evaluation
def end_state(c, d):
    """(pos, vel, acc) of piece c (A, 8) at its end d: the boundary condition of what follows."""
    p, v, a = evaluate(c[None], np.array([d]))
    return p[0], v[0], a[0]


# ------------------------------------------------------------------ building
def bezier(points, duration):
    """(8,) power-basis coefficients in local time of the Bezier curve through `points`
    (1, 2, 4 or 8 control points) over `duration` s -- a compressed piece's axis."""
    pts = np.asarray(points, float)
    n = len(pts) - 1
    out = np.zeros(ORDER)
    for j in range(n + 1):
        s = sum((-1) ** (j - i) * comb(j, i) * pts[i] for i in range(j + 1))
        out[j] = comb(n, j) * s / max(duration, 1e-9) ** j
    return out


def hold(p):
    """One zero-length constant piece at p (4,): a plan that only holds a point."""
    c = np.zeros((1, 4, ORDER))
    c[0, :, 0] = p
    return c, np.zeros(1)


# ------------------------------------------------------------- transforming
def stretch(c, d, s):
    """Time-scale a plan: s > 1 is slower (pptraj polystretchtime)."""
    return c / s ** _K, d * s


def reverse(c, d):
    """The plan run backwards: last piece first, each q(s) = p(D - s)."""
    out = np.empty_like(c)
    P = len(d)
    for k in range(P):
        src, D = c[P - 1 - k], d[P - 1 - k]
        m = np.zeros((ORDER, ORDER))          # q_i = (-1)^i sum_j c_j C(j, i) D^(j - i)
        for i in range(ORDER):
            for j in range(i, ORDER):
                m[i, j] = (-1) ** i * comb(j, i) * D ** (j - i)
        out[k] = src @ m.T
    return out, d[::-1].copy()


def transform(c, shift, rot_deg=0.0):
    """Rotate x/y about the world z axis by rot_deg, then shift x/y/z; yaw turns with it
    (pptraj traj_eval_transform, applied to the coefficients)."""
    out = c.copy()
    if rot_deg:
        r = math.radians(rot_deg)
        cr, sr = math.cos(r), math.sin(r)
        out[:, 0] = cr * c[:, 0] - sr * c[:, 1]
        out[:, 1] = sr * c[:, 0] + cr * c[:, 1]
        out[:, 3, 0] += rot_deg
    out[:, :3, 0] += np.asarray(shift, float)
    return out


# -------------------------------------------------------- trajectory memory
def load_poly4d(mem: bytes, offset: int, n: int):
    """Pieces of an uploaded poly4d trajectory (yaw converted to degrees), or None when the
    description points outside the memory or holds no piece."""
    if n < 1 or offset < 0 or offset + n * POLY4D_SIZE > len(mem):
        return None
    raw = np.frombuffer(bytes(mem[offset:offset + n * POLY4D_SIZE]), "<f4").astype(float)
    raw = raw.reshape(n, 4 * ORDER + 1)
    c = raw[:, :4 * ORDER].reshape(n, 4, ORDER).copy()
    c[:, 3] *= DEG
    d = raw[:, -1].copy()
    if not np.all(np.isfinite(c)) or not np.all(np.isfinite(d)):
        return None
    return c, np.maximum(d, 0.0)


_CTRL_POINTS = (0, 1, 3, 7)      # stored control points per axis by storage type


def load_compressed(mem: bytes, offset: int):
    """Pieces of an uploaded compressed trajectory: a start point (mm, mm, mm, 1/10 deg), then
    pieces [types, duration ms, control points] until a zero duration or the memory's end --
    n_pieces is not read, as the firmware does not read it. None if the start is outside."""
    if offset < 0 or offset + 8 > len(mem):
        return None
    x, y, z, yaw = struct.unpack_from("<hhhh", mem, offset)
    prev = np.array([x / 1000.0, y / 1000.0, z / 1000.0, yaw / 10.0])
    scale = (1000.0, 1000.0, 1000.0, 10.0)        # mm and 1/10 deg -> m and deg
    pos = offset + 8
    coeffs, durs = [], []
    while pos + 3 <= len(mem):
        types, ms = struct.unpack_from("<BH", mem, pos)
        if ms == 0:
            break
        counts = [_CTRL_POINTS[(types >> (2 * a)) & 3] for a in range(4)]
        body = pos + 3
        if body + 2 * sum(counts) > len(mem):
            break
        dur = ms / 1000.0
        piece = np.zeros((4, ORDER))
        for a, k in enumerate(counts):
            vals = struct.unpack_from(f"<{k}h", mem, body)
            body += 2 * k
            piece[a] = bezier([prev[a]] + [v / scale[a] for v in vals], dur)
        coeffs.append(piece)
        durs.append(dur)
        prev = end_state(piece, dur)[0]
        pos = body
    if not coeffs:
        return hold(prev)
    return np.array(coeffs), np.array(durs)


# ------------------------------------------------------------------- spiral
def spiral(p0, yaw0_deg, sideways, clockwise, angle, r0, rf, ascent, T):
    """(A, 8) piece of the HL spiral (planner.c plan_spiral_from): from p0 with heading yaw0,
    turn `angle` rad about a centre r0 away, ending rf from it, climbing `ascent` m."""
    angle = min(max(angle, -2 * math.pi), 2 * math.pi)
    r0, rf = max(r0, 0.0), max(rf, 0.0)
    T = max(float(T), 1e-3)
    sense = 1 if clockwise else -1
    om = -sense * angle / T
    dz, dr = ascent / T, (rf - r0) / T
    phi0 = math.radians(wrap_deg(yaw0_deg))
    phif = phi0 - sense * angle
    c0, s0, cf, sf = math.cos(phi0), math.sin(phi0), math.cos(phif), math.sin(phif)

    def ring(r, c, s):
        """Offset from the centre, velocity and acceleration at radius r and heading (c, s)."""
        if sideways:
            off = (-sense * r * c, -sense * r * s)
            vel = (sense * (r * s * om - dr * c), sense * (-r * c * om - dr * s))
            acc = (sense * (r * c * om * om + 2 * dr * s * om), sense * (r * s * om * om - 2 * dr * c * om))
        else:
            off = (-sense * r * s, sense * r * c)
            vel = (-sense * (r * c * om + dr * s), sense * (-r * s * om + dr * c))
            acc = (sense * (r * s * om * om - 2 * dr * c * om), sense * (-r * c * om * om - 2 * dr * s * om))
        return np.array(off), np.array(vel), np.array(acc)

    off0, v0, a0 = ring(r0, c0, s0)
    offf, vf, af = ring(rf, cf, sf)
    centre = np.asarray(p0[:2], float) - off0
    start = np.r_[p0[:3], math.degrees(phi0)]
    end = np.r_[centre + offf, p0[2] + ascent, math.degrees(phif)]
    omd = math.degrees(om)
    return poly7(start, np.r_[v0, dz, omd], np.r_[a0, 0.0, 0.0],
                 end, np.r_[vf, dz, omd], np.r_[af, 0.0, 0.0], T)
