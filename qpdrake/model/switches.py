"""A cable's mode switches, written once as scalar loops (compiled by numba, common/jit.py):
going slack (``slacken``) and jerking taut (``retension``). Both keep the mechanism's
positions; the jerk changes velocities only. Used by the Drake engine's witness events
(hybrid.py) and the compiled stepper (stepper.py); docs/dynamics.md, "Slack cables and the
floor", states the model.
"""

import functools
from math import sqrt

import numpy as np

from ..common import jit
from . import kernel
from .kernel import _HEAD, _PER_QUAD, eom_hybrid, rotation

# Projected Gauss-Seidel passes of the jerk's complementarity problem (n <= 16 cables with
# a well-conditioned Delassus matrix converge to ~1e-15 in far fewer).
SWEEPS = 200
# A cable that goes slack at its length is put this fraction inside it, so its length
# witness starts negative: Drake fires a kNegativeThenNonNegative witness only after a
# negative value, and one that starts at zero would miss the next jerk. It moves the quad
# by l_i * INSIDE (~1e-9 m).
INSIDE = 1e-9
# settle: a slack cable with |r|^2 within AT_LENGTH of 1 is at its length; one whose ends
# close slower than CLOSING (1/s, of r . r') is not leaving it.
AT_LENGTH = 1e-8
CLOSING = 1e-9
# retension: a taut cable left closing slower than this (m/s) stays taut.
V_REST = 1e-2
# Per cable in a jerk record: [jerks so far, largest impulse (N s), time of the last (s),
# impulse of the last (N s)].
JERK_FIELDS = 4


def _slots(n, quad_attitudes):
    """(start of the v0 slot, start of the omega slots) in StateLayout."""
    npos = 7 + 3 * n + (4 * n if quad_attitudes else 0)
    return npos, npos + 6


def slacken(x, i, n, quad_attitudes):
    """Cable i goes slack, in place: its slots become r_i = q_i (unit, times 1 - INSIDE)
    and r_i' = omega_i x q_i (omega_i's part normal to q_i), so positions and velocities
    carry on."""
    iom = _slots(n, quad_attitudes)[1] + 3 * i
    sx, sy, sz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
    inv = 1.0 / sqrt(sx * sx + sy * sy + sz * sz)
    ex, ey, ez = sx * inv, sy * inv, sz * inv
    ox, oy, oz = x[iom], x[iom + 1], x[iom + 2]
    inside = 1.0 - INSIDE
    x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i] = ex * inside, ey * inside, ez * inside
    x[iom], x[iom + 1], x[iom + 2] = oy * ez - oz * ey, oz * ex - ox * ez, ox * ey - oy * ex


def retension(x, taut, prm, n, quad_attitudes, jerking, sweeps, impulses):
    """The slack cables flagged in ``jerking`` reach their length together: one inelastic
    jerk, in place; ``impulses`` (n, out) gets every cable's impulse P_j (N s) along it (0
    where its ends are not separating). ``taut`` is updated.

    The jerk is solved on the bodies themselves (the payload a rigid body, each quad a
    point mass), every cable that is taut or jerking being a string that can pull and not
    push: impulses P_j >= 0 such that afterwards no cable stretches (separation rate
    s_j <= 0) and a cable pulls only if it ends up just taut (P_j s_j = 0), a linear
    complementarity problem on the Delassus matrix A (s_after = s_before - A P), solved by
    projected Gauss-Seidel (``sweeps`` passes). Its solution is unique (A is positive
    definite), so cables that reach their length at the same instant give the same jerk
    whatever their numbering: solved one after another, the first would take what the
    second should share. A taut cable whose ends now approach goes slack; so the payload
    yanked towards one quad can slacken the others, as real strings do. Linear and angular
    momentum are kept (each impulse pair acts along its cable, through both its ends); the
    kinetic energy lost is sum_j P_j s_j(before) / 2.
    """
    iv0, iom = _slots(n, quad_attitudes)
    iW0 = iv0 + 3
    iq0 = 3 + 3 * n
    m0 = prm[0]
    R = np.empty(9)
    rotation(x, iq0, R)
    # J0^-1 by cofactors (J0 symmetric positive definite).
    J = prm[2:11]
    Ji = np.empty(9)
    Ji[0] = J[4] * J[8] - J[5] * J[7]
    Ji[1] = J[2] * J[7] - J[1] * J[8]
    Ji[2] = J[1] * J[5] - J[2] * J[4]
    Ji[3] = J[5] * J[6] - J[3] * J[8]
    Ji[4] = J[0] * J[8] - J[2] * J[6]
    Ji[5] = J[2] * J[3] - J[0] * J[5]
    Ji[6] = J[3] * J[7] - J[4] * J[6]
    Ji[7] = J[1] * J[6] - J[0] * J[7]
    Ji[8] = J[0] * J[4] - J[1] * J[3]
    det = J[0] * Ji[0] + J[1] * Ji[3] + J[2] * Ji[6]
    for a in range(9):
        Ji[a] = Ji[a] / det
    e = np.empty((n, 3))
    pos = np.empty((n, 3))      # quad positions relative to their attachments, m
    vq = np.empty((n, 3))       # quad velocities, m/s
    c = np.empty((n, 3))        # rho_j x R0^T e_j (payload frame)
    d = np.empty((n, 3))        # J0^-1 c_j
    active = np.zeros(n, dtype=np.bool_)
    sigma = np.zeros(n)
    for j in range(n):
        p = _HEAD + _PER_QUAD * j
        lj, rx, ry, rz = prm[p + 1], prm[p + 2], prm[p + 3], prm[p + 4]
        sx, sy, sz = x[3 + 3 * j], x[4 + 3 * j], x[5 + 3 * j]
        norm = sqrt(sx * sx + sy * sy + sz * sz)
        ex, ey, ez = sx / norm, sy / norm, sz / norm
        e[j, 0], e[j, 1], e[j, 2] = ex, ey, ez
        ox, oy, oz = x[iom + 3 * j], x[iom + 3 * j + 1], x[iom + 3 * j + 2]
        if taut[j] > 0.5:
            along = ox * ex + oy * ey + oz * ez
            ox, oy, oz = ox - along * ex, oy - along * ey, oz - along * ez
            # attachment' - x_j' = l_j omega_j x e_j; the quad sits l_j along -e_j.
            rel = (oy * ez - oz * ey, oz * ex - ox * ez, ox * ey - oy * ex)
            off = (ex, ey, ez)
        else:
            rel = (ox, oy, oz)           # l_j r_j' / l_j
            off = (sx, sy, sz)
        for a in range(3):
            pos[j, a] = -lj * off[a]
        Wx, Wy, Wz = x[iW0], x[iW0 + 1], x[iW0 + 2]
        tx, ty, tz = Wy * rz - Wz * ry, Wz * rx - Wx * rz, Wx * ry - Wy * rx
        for a in range(3):
            va = x[iv0 + a] + R[3 * a] * tx + R[3 * a + 1] * ty + R[3 * a + 2] * tz
            vq[j, a] = va - lj * rel[a]
        sigma[j] = lj * (ex * rel[0] + ey * rel[1] + ez * rel[2])
        active[j] = taut[j] > 0.5 or jerking[j]
        bx = R[0] * ex + R[3] * ey + R[6] * ez
        by = R[1] * ex + R[4] * ey + R[7] * ez
        bz = R[2] * ex + R[5] * ey + R[8] * ez
        c[j, 0], c[j, 1], c[j, 2] = ry * bz - rz * by, rz * bx - rx * bz, rx * by - ry * bx
        for a in range(3):
            d[j, a] = Ji[3 * a] * c[j, 0] + Ji[3 * a + 1] * c[j, 1] + Ji[3 * a + 2] * c[j, 2]
    A = np.zeros((n, n))
    for j in range(n):
        for k in range(n):
            A[j, k] = ((e[j, 0] * e[k, 0] + e[j, 1] * e[k, 1] + e[j, 2] * e[k, 2]) / m0
                       + c[j, 0] * d[k, 0] + c[j, 1] * d[k, 1] + c[j, 2] * d[k, 2])
        A[j, j] = A[j, j] + 1.0 / prm[_HEAD + _PER_QUAD * j]
    P = np.zeros(n)
    joined = np.zeros(n, dtype=np.bool_)
    for rounds in range(n + 1):
        for _ in range(sweeps):
            for j in range(n):
                if not active[j]:
                    continue
                after = sigma[j]
                for k in range(n):
                    after = after - A[j, k] * P[k]
                P[j] = P[j] + after / A[j, j]
                if not joined[j] and P[j] < 0.0:
                    P[j] = 0.0
        # A taut cable the jerk leaves closing slower than V_REST is held taut (its small
        # impulse may then push): without this, two cables yank each other slack in an
        # endless cascade of ever smaller jerks, the rigid limit of a rattle that real
        # strings damp out in milliseconds.
        more = False
        for j in range(n):
            if not active[j] or joined[j] or jerking[j] or P[j] > 0.0:
                continue
            after = sigma[j]
            for k in range(n):
                after = after - A[j, k] * P[k]
            if -V_REST < after < 0.0:
                joined[j] = True
                more = True
        if not more:
            break
    # Apply: payload -sum P_j e_j (at the attachments), quad j +P_j e_j.
    for j in range(n):
        for a in range(3):
            x[iv0 + a] = x[iv0 + a] - P[j] * e[j, a] / m0
            x[iW0 + a] = x[iW0 + a] - P[j] * d[j, a]
            vq[j, a] = vq[j, a] + P[j] * e[j, a] / prm[_HEAD + _PER_QUAD * j]
    Wx, Wy, Wz = x[iW0], x[iW0 + 1], x[iW0 + 2]
    for j in range(n):
        p = _HEAD + _PER_QUAD * j
        lj, rx, ry, rz = prm[p + 1], prm[p + 2], prm[p + 3], prm[p + 4]
        tx, ty, tz = Wy * rz - Wz * ry, Wz * rx - Wx * rz, Wx * ry - Wy * rx
        rel = np.empty(3)
        for a in range(3):
            va = x[iv0 + a] + R[3 * a] * tx + R[3 * a + 1] * ty + R[3 * a + 2] * tz
            rel[a] = (va - vq[j, a]) / lj
        ex, ey, ez = e[j, 0], e[j, 1], e[j, 2]
        k = iom + 3 * j
        stretching = lj * (ex * rel[0] + ey * rel[1] + ez * rel[2])
        if active[j] and (P[j] > 0.0 or joined[j] or stretching > -1e-12):
            # Taut: q_j = e_j, omega_j = e_j x (attachment' - x_j') / l_j.
            x[3 + 3 * j], x[4 + 3 * j], x[5 + 3 * j] = ex, ey, ez
            x[k] = ey * rel[2] - ez * rel[1]
            x[k + 1] = ez * rel[0] - ex * rel[2]
            x[k + 2] = ex * rel[1] - ey * rel[0]
            taut[j] = 1.0
        else:
            # Slack: r_j = -pos_j / l_j (where the quad is, at most 1 - INSIDE of the
            # length), r_j' from the new velocities.
            norm = sqrt(pos[j, 0] ** 2 + pos[j, 1] ** 2 + pos[j, 2] ** 2) / lj
            scale = (1.0 - INSIDE) / norm if norm > 1.0 - INSIDE else 1.0
            for a in range(3):
                x[3 + 3 * j + a] = -pos[j, a] / lj * scale
                x[k + a] = rel[a]
            taut[j] = 0.0
    for j in range(n):
        impulses[j] = P[j]


@functools.cache
def compiled():
    """{"slacken", "retension", "settle", "switch"}: numba-compiled, for float64 arrays (first
    call: compile, or load the disk cache)."""
    helpers = (*kernel.HELPERS, _slots, slacken, retension, settle, at_length_and_separating)
    signatures = {slacken: ("void", "rw i8 i8 b1"),              # x, i, n, quad_attitudes
                  # x, taut, prm, n, quad_attitudes, jerking, sweeps, impulses
                  retension: ("void", "rw rw ro i8 b1 flags i8 rw"),
                  # x, u, taut, env, prm, n, quad_attitudes, k_stab, xdot, tension, work
                  settle: ("void", "rw ro rw ro ro i8 b1 f8 rw rw rw"),
                  # ... and fired, t, jerks between k_stab and xdot
                  switch: ("void", "rw ro rw ro ro i8 b1 f8 flags f8 rw rw rw rw")}
    return {f.__name__: jit.compiled(f, helpers, sources=(kernel.__file__,),
                                     signature=jit.signature(*sig))
            for f, sig in signatures.items()}


def settle(x, u, taut, env, prm, n, quad_attitudes, k_stab, xdot, tension, work):
    """After a switch, the modes of the cables at their length, in place (an active-set
    pass on the tension complementarity: T_j >= 0 for taut cables; a slack cable at its
    length whose ends are not closing must not be pulled apart by the free motion).

    Drops the taut cable with the most negative tension, or takes up the slack cable at
    its length that the free motion stretches fastest, one at a time, until neither is
    left: a cable is then taut exactly when it has to pull. Sequential rules that only
    drop cables (or only react to velocities) chatter between modes instead.
    """
    iom = _slots(n, quad_attitudes)[1]
    for _ in range(2 * n + 2):
        eom_hybrid(x, u, taut, env, prm, n, quad_attitudes, k_stab, xdot, tension, work)
        worst, drop = 0.0, -1
        for j in range(n):
            if taut[j] > 0.5 and tension[j] < worst:
                worst, drop = tension[j], j
        if drop >= 0:
            slacken(x, drop, n, quad_attitudes)
            taut[drop] = 0.0
            continue
        best, take = 0.0, -1
        for j in range(n):
            if taut[j] > 0.5:
                continue
            k = iom + 3 * j
            rx, ry, rz = x[3 + 3 * j], x[4 + 3 * j], x[5 + 3 * j]
            if rx * rx + ry * ry + rz * rz < 1.0 - AT_LENGTH:
                continue
            vx, vy, vz = x[k], x[k + 1], x[k + 2]
            closing = rx * vx + ry * vy + rz * vz
            # Only a cable whose ends are at rest along it: one closing stays slack, and one
            # separating must be jerked (switch does), or taking it taut here would drop its
            # separation rate with no impulse to do it, losing momentum.
            if closing < -CLOSING or closing > CLOSING:
                continue
            # d2/dt2 |r|^2 / 2 = |r'|^2 + r . r'' (r'' is the slack slot's xdot).
            stretch = (vx * vx + vy * vy + vz * vz
                       + rx * xdot[k] + ry * xdot[k + 1] + rz * xdot[k + 2])
            if stretch > best:
                best, take = stretch, j
        if take < 0:
            return
        k = iom + 3 * take
        rx, ry, rz = x[3 + 3 * take], x[4 + 3 * take], x[5 + 3 * take]
        norm = sqrt(rx * rx + ry * ry + rz * rz)
        ex, ey, ez = rx / norm, ry / norm, rz / norm
        vx, vy, vz = x[k], x[k + 1], x[k + 2]
        x[3 + 3 * take], x[4 + 3 * take], x[5 + 3 * take] = ex, ey, ez
        # omega = e x r' (r' is (attachment' - x')/l; its part along e is ~0 here).
        x[k], x[k + 1], x[k + 2] = ey * vz - ez * vy, ez * vx - ex * vz, ex * vy - ey * vx
        taut[take] = 1.0


def at_length_and_separating(x, i, n, quad_attitudes):
    """True when slack cable i is at its length (|r_i|^2 within AT_LENGTH of 1, or past it)
    with its ends separating faster than CLOSING: it must jerk taut now."""
    k = _slots(n, quad_attitudes)[1] + 3 * i
    rx, ry, rz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
    return (rx * rx + ry * ry + rz * rz >= 1.0 - AT_LENGTH
            and rx * x[k] + ry * x[k + 1] + rz * x[k + 2] > CLOSING)


def switch(x, u, taut, env, prm, n, quad_attitudes, k_stab, fired, t, jerks, xdot, tension,
           work):
    """Make the switches ``fired`` asks for at state x, time t (s), in place, under input u
    (the plant's): every fired taut cable goes slack; every slack cable at its length with
    its ends separating, fired or not (all that reached it within the isolation of the
    switching instant), jerks taut in one impact (retension), each jerk recorded in jerks
    (JERK_FIELDS n: count, largest impulse N s, time s, impulse N s of the last); then
    ``settle`` picks the modes of the cables at their length. Both engines switch through
    here."""
    jerking = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if taut[i] > 0.5:
            if fired[i]:
                slacken(x, i, n, quad_attitudes)
                taut[i] = 0.0
        elif fired[i] or at_length_and_separating(x, i, n, quad_attitudes):
            jerking[i] = True
    if jerking.any():
        impulses = np.zeros(n)
        retension(x, taut, prm, n, quad_attitudes, jerking, SWEEPS, impulses)
        for i in range(n):
            if jerking[i]:
                j = JERK_FIELDS * i
                jerks[j] += 1.0
                jerks[j + 1] = max(jerks[j + 1], impulses[i])
                jerks[j + 2] = t
                jerks[j + 3] = impulses[i]
    settle(x, u, taut, env, prm, n, quad_attitudes, k_stab, xdot, tension, work)
