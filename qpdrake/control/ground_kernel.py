"""The ground station's laws, written once as scalar loops (as model/kernel.py is): the
followers' online errors, the leader's pilot-model thrust, and the thrust-vector to
attitude-command map.

numba compiles them for float arrays (``compiled()``); the same source runs as plain
Python on object arrays of AutoDiffXd (``python()``), with the math functions taken from
pydrake.math, so FollowerErrors, LeaderPd and ThrustToAttitude linearize through exactly
the code that flies.

States are in StateLayout order with quad attitudes (model/state.py): x0 (3), q (3n),
quat0 (4), quat (4n), v0 (3), Omega0 (3), omega (3n), Omega (3n). Cable vectors are
normalised on read and omega_i made normal to q_i, as StateLayout.unpack does.
"""

import functools
from math import asin, atan2, cos, sin, sqrt

from ..common import jit
from ..model import kernel
from ..model.kernel import rotation

# Below this squared norm a vector has no direction (N^2); the maps then fall back to level.
TINY = 1e-24


def _cable(x, n, i, out):
    """Unit q_i and omega_i made normal to it: out = [q (3), omega (3)]."""
    sx, sy, sz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
    inv = 1.0 / sqrt(sx * sx + sy * sy + sz * sz)
    ex, ey, ez = sx * inv, sy * inv, sz * inv
    iom = 13 + 7 * n + 3 * i
    ox, oy, oz = x[iom], x[iom + 1], x[iom + 2]
    along = ox * ex + oy * ey + oz * ez
    out[0], out[1], out[2] = ex, ey, ez
    out[3], out[4], out[5] = ox - along * ex, oy - along * ey, oz - along * ez


def follower_errors(x, n, axis, e, scratch):
    """Fill e (ErrorLayout, follower.py) with the online errors about level hover:
    e_R0 = 1/2 (R0 - R0^T)^vee (rad), e_Omega0 = Omega0 (rad/s), then per follower j
    (quad j + 1) C^T e_q = first two of (-e3) x q (rad) and of omega (rad/s).

    axis (3): a unit payload-frame axis the cables cannot turn the payload about (the
    rod's; FollowerGains.invariant_axis), or zeros for none. With one, the payload errors
    are taken on the quotient that forgets the spin about it (docs/linearization.md,
    "Errors that ignore the spin"): with d = R0 a the axis's direction in the world and
    R0 = R_s R_t split into the swing R_s (the least rotation taking a to d) and a twist
    R_t about a, e_R0 = a x d and e_Omega0 = (I - a a^T) R_t Omega0. Both are unchanged by
    any twist, and agree with the plain errors to first order on everything but the spin.
    scratch: 15 entries."""
    iq0 = 3 + 3 * n
    iW0 = 10 + 7 * n
    ax, ay, az = axis[0], axis[1], axis[2]
    if ax * ax + ay * ay + az * az > 0.25:
        R = scratch
        rotation(x, iq0, R[6:])                  # R0 into scratch[6:15]
        dx = R[6] * ax + R[7] * ay + R[8] * az
        dy = R[9] * ax + R[10] * ay + R[11] * az
        dz = R[12] * ax + R[13] * ay + R[14] * az
        # v = a x d = sin(swing) times its axis, c = a . d = cos(swing).
        vx, vy, vz = ay * dz - az * dy, az * dx - ax * dz, ax * dy - ay * dx
        c = ax * dx + ay * dy + az * dz
        e[0], e[1], e[2] = vx, vy, vz
        Wx, Wy, Wz = x[iW0], x[iW0 + 1], x[iW0 + 2]
        # w = R0 Omega0 (world), then R_t Omega0 = R_s^T w = c w - v x w + v (v . w)/(1 + c)
        # (Rodrigues; the swing is below 180 deg in any flight worth controlling).
        wx = R[6] * Wx + R[7] * Wy + R[8] * Wz
        wy = R[9] * Wx + R[10] * Wy + R[11] * Wz
        wz = R[12] * Wx + R[13] * Wy + R[14] * Wz
        f = (vx * wx + vy * wy + vz * wz) / (1.0 + c) if c > -0.999 else 0.0 * c
        rx = c * wx - (vy * wz - vz * wy) + f * vx
        ry = c * wy - (vz * wx - vx * wz) + f * vy
        rz = c * wz - (vx * wy - vy * wx) + f * vz
        along = ax * rx + ay * ry + az * rz
        e[3], e[4], e[5] = rx - along * ax, ry - along * ay, rz - along * az
    else:
        qw, qx, qy, qz = x[iq0], x[iq0 + 1], x[iq0 + 2], x[iq0 + 3]
        # With R0 from the normalised quaternion, R0 - R0^T = 4 w hat(v) / |quat|^2.
        k = 2.0 * qw / (qw * qw + qx * qx + qy * qy + qz * qz)
        e[0], e[1], e[2] = k * qx, k * qy, k * qz
        e[3], e[4], e[5] = x[iW0], x[iW0 + 1], x[iW0 + 2]
    for j in range(n - 1):
        _cable(x, n, j + 1, scratch)
        b = 6 + 4 * j
        # (-e3) x q = (q_y, -q_x, 0).
        e[b], e[b + 1] = scratch[1], -scratch[0]
        e[b + 2], e[b + 3] = scratch[3], scratch[4]


def leader_thrust(x, n, target, rho, length, u_hover, kp, kd, leader_position, u, scratch):
    """Fill u (3, N, world) with the leader's PD pilot model u_1e - kp (p - p*) - kd p'.

    p is quad 0's position x0 + R0 rho_0 - l_0 q_0 (target then target + rho_0 + l_0 e3)
    when ``leader_position``, else the payload's; kp, kd (3 each, N/m, N s/m)."""
    iv0 = 7 + 7 * n
    if not leader_position:
        for a in range(3):
            u[a] = u_hover[a] - kp[a] * (x[a] - target[a]) - kd[a] * x[iv0 + a]
        return
    R = scratch
    rotation(x, 3 + 3 * n, R[6:])               # R0 into scratch[6:15]
    _cable(x, n, 0, scratch)
    iW0 = iv0 + 3
    Wx, Wy, Wz = x[iW0], x[iW0 + 1], x[iW0 + 2]
    rx, ry, rz = rho[0], rho[1], rho[2]
    cx, cy, cz = Wy * rz - Wz * ry, Wz * rx - Wx * rz, Wx * ry - Wy * rx
    ex, ey, ez, ox, oy, oz = (scratch[0], scratch[1], scratch[2], scratch[3], scratch[4],
                              scratch[5])
    wq = (oy * ez - oz * ey, oz * ex - ox * ez, ox * ey - oy * ex)
    e = (ex, ey, ez)
    for a in range(3):
        r = 6 + 3 * a
        p = x[a] + R[r] * rx + R[r + 1] * ry + R[r + 2] * rz - length * e[a]
        v = x[iv0 + a] + R[r] * cx + R[r + 1] * cy + R[r + 2] * cz - length * wq[a]
        goal = target[a] + rho[a] + (length if a == 2 else 0.0)
        u[a] = u_hover[a] - kp[a] * (p - goal) - kd[a] * v


def attitude_commands(u, n, hover_thrusts, yaw_d, cos_tilt, sin_tilt, max_thrust,
                      small_angle, out):
    """Fill out (4n) with [roll_d, pitch_d, yaw_d (rad), thrust_d (N)] per quad from the
    desired thrust vectors u (3n, N, world); ThrustToAttitude's docstring states the map.
    """
    for i in range(n):
        c, s = cos(yaw_d[i]), sin(yaw_d[i])
        ux = c * u[3 * i] + s * u[3 * i + 1]
        uy = -s * u[3 * i] + c * u[3 * i + 1]
        uz = u[3 * i + 2]
        if small_angle:
            roll = -uy / hover_thrusts[i]
            pitch = ux / hover_thrusts[i]
            thrust = uz
            # Past +-90 deg, cos(roll) cos(pitch) no longer tells a steep request from a
            # level one; such requests are clamped anyway.
            half = 0.5 * 3.141592653589793
            if roll > half:
                roll = half + 0.0 * roll
            elif roll < -half:
                roll = -half + 0.0 * roll
            if pitch > half:
                pitch = half + 0.0 * pitch
            elif pitch < -half:
                pitch = -half + 0.0 * pitch
        else:
            sq = ux * ux + uy * uy + uz * uz
            if sq > TINY:
                thrust = sqrt(sq)
                bx, by, bz = ux / thrust, uy / thrust, uz / thrust
            else:
                thrust = 0.0 * sq
                bx, by, bz = 0.0 * sq, 0.0 * sq, 1.0 + 0.0 * sq
            if by > 1.0:
                by = 1.0 + 0.0 * by
            elif by < -1.0:
                by = -1.0 + 0.0 * by
            roll = asin(-by)
            pitch = atan2(bx, bz)
        # Steeper than the limit: the thrust axis tilted exactly max_tilt towards the
        # requested horizontal direction (level when there is none).
        if cos(roll) * cos(pitch) < cos_tilt[i]:
            h2 = ux * ux + uy * uy
            if h2 > TINY:
                h = sqrt(h2)
                hx, hy = ux / h * sin_tilt[i], uy / h * sin_tilt[i]
            else:
                hx, hy = 0.0 * h2, 0.0 * h2
            roll = asin(-hy)
            pitch = atan2(hx, cos_tilt[i] + 0.0 * hx)
        if thrust > max_thrust[i]:
            thrust = max_thrust[i] + 0.0 * thrust
        elif thrust < 0.0:
            thrust = 0.0 * thrust
        out[4 * i], out[4 * i + 1] = roll, pitch
        out[4 * i + 2], out[4 * i + 3] = yaw_d[i] + 0.0 * thrust, thrust


# The callees the laws share (compiled or rebound alongside each of them).
_HELPERS = (rotation, _cable, follower_errors, attitude_commands)
# Each law called from Python, with its signature (common/jit.py's kinds, the arguments in
# the order of its definition above).
_LAWS = {"follower_errors": ("void", "ro i8 ro rw rw"),
         "leader_thrust": ("void", "ro i8 ro ro f8 ro ro ro b1 rw rw"),
         "attitude_commands": ("void", "ro i8 ro ro ro ro ro b1 rw")}


@functools.cache
def compiled():
    """{name: numba-compiled law} for float64 arrays (first call: compile, or load the disk
    cache; dropped when kernel.py, whose rotation it compiles in, changes)."""
    return {name: jit.compiled(globals()[name], _HELPERS, sources=(kernel.__file__,),
                               signature=jit.signature(*sig))
            for name, sig in _LAWS.items()}


@functools.cache
def python():
    """{name: plain-Python law} for AutoDiffXd object arrays (pydrake.math's functions)."""
    return {name: jit.python(globals()[name], _HELPERS) for name in _LAWS}


def functions(is_float):
    """compiled() for floats, python() for AutoDiffXd."""
    return compiled() if is_float else python()
