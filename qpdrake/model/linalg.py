"""Small rotation and linear-algebra helpers that work for every scalar type.

Everything here takes numpy arrays of float *or* of Drake scalars (AutoDiffXd,
Expression as object arrays), so that the equations of motion are written once
and serve every scalar type (docs/dynamics.md, "one source for every scalar type").
"""

import numpy as np
import pydrake.math as drake_math
from scipy.linalg.lapack import dposv


def hat(v):
    """Skew-symmetric matrix of a 3-vector: hat(a) @ b == a x b."""
    return np.array([[0.0 * v[0], -v[2], v[1]],
                     [v[2], 0.0 * v[0], -v[0]],
                     [-v[1], v[0], 0.0 * v[0]]])


def vee(S):
    """Inverse of hat for a (nearly) skew-symmetric 3x3 matrix."""
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


# (v @ _HAT).reshape(3, 3) == hat(v): one matmul builds many skew matrices at once.
_HAT = np.array([[0, 0, 0, 0, 0, -1, 0, 1, 0],
                 [0, 0, 1, 0, 0, 0, -1, 0, 0],
                 [0, -1, 0, 1, 0, 0, 0, 0, 0]], dtype=float)


def hats(v):
    """Skew matrices (..., 3, 3) of vectors (..., 3), any scalar type."""
    return (v @ _HAT).reshape(v.shape[:-1] + (3, 3))


def cross(a, b):
    """a x b along the last axis, broadcasting like np.cross, any scalar type.

    np.cross spends ~40 us a call on axis bookkeeping; one skew-matrix product
    costs ~3 us, and the equations of motion call this a dozen times.
    """
    return (hats(a) @ b[..., None])[..., 0]


def rotations_from_quaternions(quats):
    """Rotation matrices (k,3,3) of quaternions (k,4) [w, x, y, z], normalised first.

    Normalising on read keeps R exactly orthonormal even when the integrated
    quaternion has drifted off the unit sphere (MultibodyPlant does the same).
    Uses R = I + 2 w hat(v) + 2 hat(v)^2 for the unit quaternion (w, v).
    """
    unit = quats / np.sqrt((quats * quats).sum(-1))[..., None]
    H = hats(unit[..., 1:])
    return np.identity(3) + 2.0 * (unit[..., 0][..., None, None] * H + H @ H)


def rotation_from_quaternion(quat):
    """Rotation matrix (3,3) of one quaternion [w, x, y, z], normalised first."""
    return rotations_from_quaternions(quat[None, :])[0]


def quaternion_from_rotation(R):
    """Unit quaternion [w, x, y, z] (w >= 0) of a float rotation matrix."""
    from pydrake.math import RotationMatrix
    q = RotationMatrix(np.asarray(R, dtype=float)).ToQuaternion()
    wxyz = np.array([q.w(), q.x(), q.y(), q.z()])
    return wxyz if wxyz[0] >= 0 else -wxyz


def quaternion_rates(quats, w_B, k_stab):
    """d/dt of quaternions (k,4) [w, x, y, z] for body angular velocities w_B (k,3).

    The term k_stab (1 - |quat|^2) quat pulls the integrated quaternion back to
    the unit sphere; it vanishes on the sphere, so it changes no trajectory.
    """
    w, x, y, z = quats[..., 0], quats[..., 1], quats[..., 2], quats[..., 3]
    p, q, r = w_B[..., 0], w_B[..., 1], w_B[..., 2]
    qdot = 0.5 * np.stack((-x * p - y * q - z * r, w * p + y * r - z * q,
                           w * q + z * p - x * r, w * r + x * q - y * p), axis=-1)
    norm_sq = (quats * quats).sum(-1)
    return qdot + k_stab * (1.0 - norm_sq)[..., None] * quats


def solve_spd(M, b):
    """Solve M x = b for a small symmetric positive-definite M, any scalar type.

    Floats go to LAPACK; Drake scalars go through pydrake.math.inv, which is
    Eigen's inverse evaluated in C++ with the chain rule built in, so AutoDiff
    derivatives of the solution are exact (no finite differences).
    """
    if M.dtype != object:
        _, x, info = dposv(M, b)
        if info != 0:
            raise np.linalg.LinAlgError(f"solve_spd: matrix not positive definite (info {info})")
        return x
    return drake_math.inv(M) @ b
