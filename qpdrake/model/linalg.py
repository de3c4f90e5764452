"""Small rotation and linear-algebra helpers that work for every scalar type.

Everything here takes numpy arrays of float *or* of Drake scalars (AutoDiffXd,
Expression as object arrays), so that the kinematics around the equations of motion
(state reads, quad positions, energy, controllers) serve every scalar type; the
equations of motion themselves are scalar loops in kernel.py.
"""

import numpy as np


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
