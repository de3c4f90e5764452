"""The bodies' poses from a plant state, and a plant state rebuilt from two frames of
poses (what motion capture does), written once as scalar loops (as kernel.py is).

numba compiles both for float arrays (``compiled()``); sim.mocap's ``estimate_state``, the
Drake-engine MocapEstimator, the hardware ground station, the compiled vehicles and the
crash rules all call these, so every path measures and estimates alike.

A frame holds, per body (payload first, then the quads), [p (3, m, world), quat (4,
[w, x, y, z], body to world)]: 7 (n + 1) numbers. Quaternions rather than matrices
because that is what a mocap system streams and what the state stores.
"""

import functools
from math import sqrt

import numpy as np

from ..common import jit
from . import kernel
from .kernel import rotation

FRAME_PER_BODY = 7


def frame_size(n):
    """Numbers in one frame of n quads and the payload (no unit)."""
    return FRAME_PER_BODY * (n + 1)


def measure(x, rho, length, n, frame):
    """Fill ``frame`` with the true poses of state x (StateLayout with quad attitudes):
    the payload's, and each quad's at x_i = x0 + R0 rho_i - l_i q_i (rho (3n), m; l (n), m),
    whichever mode each cable is in (a slack cable's slot holds r_i, |r_i| < 1)."""
    iquat0 = 3 + 3 * n
    R0 = np.empty(9)
    rotation(x, iquat0, R0)
    for a in range(3):
        frame[a] = x[a]
    for a in range(4):
        frame[3 + a] = x[iquat0 + a]
    for i in range(n):
        sx, sy, sz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
        # A taut cable's q_i is unit (normalised here), a slack one's r_i shorter: either
        # way the quad sits at attachment - l_i * (the slot scaled to at most unit length).
        inv = 1.0 / max(sqrt(sx * sx + sy * sy + sz * sz), 1.0)
        b = FRAME_PER_BODY * (i + 1)
        for a in range(3):
            r = R0[3 * a] * rho[3 * i] + R0[3 * a + 1] * rho[3 * i + 1] + R0[3 * a + 2] * rho[
                3 * i + 2]
            frame[b + a] = x[a] + r - length[i] * x[3 + 3 * i + a] * inv
        for a in range(4):
            frame[b + 3 + a] = x[iquat0 + 4 + 4 * i + a]


def estimate(t1, t2, f1, f2, rho, length, n, x, stretch):
    """Fill x (StateLayout with quad attitudes) from an older and a newer frame, and
    stretch (n) with each cable's |attachment_i - x_i| / l_i in the newer frame (1 taut,
    below 1 slack; length (n), m).

    t1, t2 (n + 1, s): each body's capture times (a real link loses frames body by body).
    Positions and attitudes are the newer frame's (quaternions with w >= 0);
    q_i = unit(x0 + R0 rho_i - x_i); v0, the body rates and the cable rates omega_i come
    from the differences (zero where dt <= 0): body rates from the relative rotation
    R1^T R2 = exp(hat(w dt)) by its skew part, omega_i = q_i x q_i' made normal to q_i,
    over the mean interval of the cable's two ends.
    """
    iquat0 = 3 + 3 * n
    npos = 7 + 7 * n
    iv0, iW0, iom, iOm = npos, npos + 3, npos + 6, npos + 6 + 3 * n
    inv = np.empty(n + 1)
    for b in range(n + 1):
        dt = t2[b] - t1[b]
        inv[b] = 1.0 / dt if dt > 0.0 else 0.0
    R1 = np.empty(9)
    R2 = np.empty(9)
    R0a = np.empty(9)
    R0b = np.empty(9)
    rotation(f1, 3, R0a)
    rotation(f2, 3, R0b)
    for a in range(3):
        x[a] = f2[a]
        x[iv0 + a] = (f2[a] - f1[a]) * inv[0]
    for b in range(n + 1):
        k = FRAME_PER_BODY * b
        rotation(f1, k + 3, R1)
        rotation(f2, k + 3, R2)
        sign = 1.0 if f2[k + 3] >= 0.0 else -1.0
        norm = sqrt(f2[k + 3] ** 2 + f2[k + 4] ** 2 + f2[k + 5] ** 2 + f2[k + 6] ** 2)
        iq = iquat0 + 4 * b
        for a in range(4):
            x[iq + a] = sign * f2[k + 3 + a] / norm
        # rel = R1^T R2; w = vee(rel - rel^T) / (2 dt), body frame.
        rel = np.empty(9)
        for r in range(3):
            for c in range(3):
                rel[3 * r + c] = (R1[r] * R2[c] + R1[3 + r] * R2[3 + c]
                                  + R1[6 + r] * R2[6 + c])
        iw = iW0 if b == 0 else iOm + 3 * (b - 1)
        x[iw] = (rel[7] - rel[5]) * 0.5 * inv[b]
        x[iw + 1] = (rel[2] - rel[6]) * 0.5 * inv[b]
        x[iw + 2] = (rel[3] - rel[1]) * 0.5 * inv[b]
    for i in range(n):
        k = FRAME_PER_BODY * (i + 1)
        qa = np.empty(3)
        qb = np.empty(3)
        for frame, R0, out in ((f1, R0a, qa), (f2, R0b, qb)):
            d = np.empty(3)
            for a in range(3):
                d[a] = (frame[a] + R0[3 * a] * rho[3 * i] + R0[3 * a + 1] * rho[3 * i + 1]
                        + R0[3 * a + 2] * rho[3 * i + 2] - frame[k + a])
            dist = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            stretch[i] = dist / length[i]
            for a in range(3):
                out[a] = d[a] / dist
        ok = t2[0] - t1[0] > 0.0 and t2[i + 1] - t1[i + 1] > 0.0
        cable_inv = 2.0 / (t2[0] - t1[0] + t2[i + 1] - t1[i + 1]) if ok else 0.0
        rx = (qb[0] - qa[0]) * cable_inv
        ry = (qb[1] - qa[1]) * cable_inv
        rz = (qb[2] - qa[2]) * cable_inv
        ox = qb[1] * rz - qb[2] * ry
        oy = qb[2] * rx - qb[0] * rz
        oz = qb[0] * ry - qb[1] * rx
        along = ox * qb[0] + oy * qb[1] + oz * qb[2]
        for a, o in enumerate((ox, oy, oz)):
            x[3 + 3 * i + a] = qb[a]
            x[iom + 3 * i + a] = o - along * qb[a]


@functools.cache
def compiled():
    """(measure, estimate) compiled by numba for float64 arrays (first call: compile, or
    load the disk cache)."""
    return (jit.compiled(measure, (rotation,), sources=(kernel.__file__,),
                         signature=jit.signature("void", "ro ro ro i8 rw")),
            jit.compiled(estimate, (rotation,), sources=(kernel.__file__,),
                         signature=jit.signature("void", "ro ro ro ro ro ro i8 rw rw")))
