"""The drones' onboard angle PID (AttitudePid's law, attitude_pid.py), written once as
scalar loops: numba compiles it for float arrays, the same source runs as Python for
AutoDiffXd (common/jit.py)."""

import functools
from math import atan2, ceil, pi, sqrt

import numpy as np

from ..common import jit

# pid_params layout, per quad: kp (3), ki (3), kd (3), integral_limit (3), max_moment (3),
# max_thrust, i.e. roll, pitch, yaw in that order (rad, rad s, N m, N), and the motors'
# thrust per newton the ground asks for (1 where its calibrated map is right; a sweep's
# truth.thrust_scale).
_PID_PER_QUAD = 17


def pack_pid_params(quads, ground_scales=None):
    """One float vector of every quad's onboard PID gains and limits, layout above.

    ``quads``' thrust_scale is what their motors truly give per newton of the map;
    ``ground_scales`` (one per quad; None: the same, the ground's map is right; ones: a
    firmware that gets the map's newtons, hwsim's) is what the ground believes and divides
    its wanted thrust by. The kernel takes the wanted thrust, so its clamp sits at
    max_thrust x ground and the motors' factor is true / ground: the firmware's clamp on
    thrust / ground and the motors' factor on it, without a division per step."""
    ground = [q.thrust_scale for q in quads] if ground_scales is None else ground_scales
    if len(ground) != len(quads):
        raise ValueError(f"pack_pid_params: {len(quads)} quads, {len(ground)} ground scales")
    rows = [np.concatenate([q.attitude_pid.kp, q.attitude_pid.ki, q.attitude_pid.kd,
                            q.attitude_pid.integral_limit, q.max_moment,
                            [q.max_thrust * g], [q.thrust_scale / g]])
            for q, g in zip(quads, ground)]
    return np.asarray(rows, float).ravel()


def pid(x, cmd, integ, pp, n, iquat, iOm, tm, dinteg):
    """The drones' onboard angle PID (AttitudePid's law, attitude_pid.py): fill tm with
    [f (N), M (N m, body)] per quad and dinteg with the integrals' rates (rad), from the
    state x (quad quaternions from index iquat, body rates from iOm), the commands cmd
    [roll_d, pitch_d, yaw_d (rad), thrust_d (N)] per quad and the integrals integ (rad s)."""
    for i in range(n):
        b = i * _PID_PER_QUAD
        qi = iquat + 4 * i
        qw, qx, qy, qz = x[qi], x[qi + 1], x[qi + 2], x[qi + 3]
        inv = 1.0 / sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * inv, qx * inv, qy * inv, qz * inv
        R00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        R10 = 2.0 * (qx * qy + qw * qz)
        R20 = 2.0 * (qx * qz - qw * qy)
        R21 = 2.0 * (qy * qz + qw * qx)
        R22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        # Drake's RollPitchYaw; pitch against cos(pitch) >= 0 stays accurate near +-90 deg.
        rpy0 = atan2(R21, R22)
        rpy1 = atan2(-R20, sqrt(R00 * R00 + R10 * R10))
        rpy2 = atan2(R10, R00)
        for a in range(3):
            e = cmd[4 * i + a] - (rpy0 if a == 0 else rpy1 if a == 1 else rpy2)
            if a == 2:
                # Yaw error wrapped to (-pi, pi]; the shift is a constant, gradients pass.
                e = e - 2.0 * pi * ceil((e - pi) / (2.0 * pi))
            lim = pp[b + 9 + a]
            s = integ[3 * i + a]
            # Anti-windup: an integral at its limit stops growing outward.
            if (s >= lim and e > 0.0) or (s <= -lim and e < 0.0):
                dinteg[3 * i + a] = 0.0 * e
            else:
                dinteg[3 * i + a] = e
            if s > lim:
                s = lim + 0.0 * s
            elif s < -lim:
                s = -lim + 0.0 * s
            M = pp[b + a] * e + pp[b + 3 + a] * s - pp[b + 6 + a] * x[iOm + 3 * i + a]
            mmax = pp[b + 12 + a]
            if M > mmax:
                M = mmax + 0.0 * M
            elif M < -mmax:
                M = -mmax + 0.0 * M
            tm[4 * i + 1 + a] = M
        f = cmd[4 * i + 3]
        fmax = pp[b + 15]
        if f > fmax:
            f = fmax + 0.0 * f
        elif f < 0.0:
            f = 0.0 * f
        tm[4 * i] = f * pp[b + 16]



@functools.cache
def compiled_pid():
    """pid compiled by numba for float64 arrays (first call: compile, or load the disk cache)."""
    return jit.compiled(pid, signature=jit.signature("void", "ro ro ro ro i8 i8 i8 rw rw"))


@functools.cache
def python_pid():
    """pid as plain Python, for AutoDiffXd object arrays."""
    return jit.python(pid)
