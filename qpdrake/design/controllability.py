"""Controllable subspace and named uncontrollable modes (Kalman decomposition).

The controllable subspace is built by the staircase (block-Krylov) method with
re-orthogonalisation, which stays accurate where the controllability matrix
[B, AB, A^2 B, ...] itself loses rank to rounding for 40+ states. Its
orthogonal complement carries the uncontrollable modes; each is reported with
its eigenvalues, the coordinates it lives in and, where the geometry explains
it, why (for example a rod's spin about the line through its attachment points).
"""

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg


@dataclass
class UncontrollableMode:
    """One uncontrollable direction group: eigenvalues, coordinates, and the reason."""

    eigenvalues: list            # [[re, im], ...] of the uncontrollable block
    coordinates: dict            # minimal-coordinate name -> weight in the basis vectors
    reason: str = ""

    def as_dict(self):
        return dict(eigenvalues=self.eigenvalues, coordinates=self.coordinates, reason=self.reason)


@dataclass
class KalmanDecomposition:
    """Orthonormal bases of the controllable subspace (Vc) and its complement (Vu)."""

    Vc: np.ndarray
    Vu: np.ndarray
    modes: list = field(default_factory=list)

    @property
    def num_uncontrollable(self):
        return self.Vu.shape[1]

    def restrict(self, A):
        """Vc^T A Vc: the part of a (closed-loop) matrix on the controllable subspace."""
        return self.Vc.T @ A @ self.Vc

    def uncontrollable_block(self, A):
        """Vu^T A Vu: its eigenvalues are the uncontrollable modes, whatever the feedback."""
        return self.Vu.T @ A @ self.Vu


def controllable_subspace(A, B, rtol=1e-9):
    """Orthonormal basis of the reachable subspace of (A, B)."""
    scale = max(np.linalg.norm(A, 2), 1.0)
    U, s, _ = np.linalg.svd(B, full_matrices=False)
    W = U[:, s > rtol * max(s.max(initial=0.0), 1e-300)]
    basis = W
    while basis.shape[1] < A.shape[0] and W.shape[1] > 0:
        W = A @ W
        for _ in range(2):  # twice is enough (Kahan's "twice is enough")
            W = W - basis @ (basis.T @ W)
        U, s, _ = np.linalg.svd(W, full_matrices=False)
        W = U[:, s > rtol * scale]
        basis = np.hstack([basis, W])
    return basis


def kalman_decomposition(A, B, names=None, rho=None, rtol=1e-9):
    """Split the state space into controllable and uncontrollable parts and name the modes.

    names: coordinate names (MinimalLayout.names); rho: attachment points (n, 3), used to
    recognise the collinear-attachment spin.
    """
    Vc = controllable_subspace(A, B, rtol)
    Vu = scipy.linalg.null_space(Vc.T) if Vc.shape[1] < A.shape[0] else np.zeros((A.shape[0], 0))
    decomposition = KalmanDecomposition(Vc=Vc, Vu=Vu)
    if Vu.shape[1]:
        eig = np.linalg.eigvals(Vu.T @ A @ Vu)
        weights = np.sum(Vu**2, axis=1)
        names = names or [f"z{k}" for k in range(A.shape[0])]
        coords = {names[k]: round(float(weights[k]), 6) for k in np.argsort(-weights)
                  if weights[k] > 1e-6}
        decomposition.modes.append(UncontrollableMode(
            eigenvalues=[[float(e.real), float(e.imag)] for e in eig],
            coordinates=coords, reason=_explain(Vu, names, rho)))
    return decomposition


def uncontrollable_rotation_axis(decomposition, names):
    """The unit payload-frame axis of the rotation the cables cannot reach, read off the
    uncontrollable subspace's payload-rotation rows (``eta0.*``) when they span exactly one
    direction (the rod's spin); zeros when they span none. More than one such direction
    (no layout of two or more cables has that) also gives zeros, with the plain errors."""
    if decomposition.num_uncontrollable == 0 or "eta0.x" not in names:
        return np.zeros(3)
    i0 = names.index("eta0.x")
    rows = decomposition.Vu[i0:i0 + 3]
    U, s, _ = np.linalg.svd(rows)
    if s[0] < 1e-6 or (len(s) > 1 and s[1] > 1e-6 * s[0]):
        return np.zeros(3)
    axis = U[:, 0]
    return axis * np.sign(axis[np.argmax(np.abs(axis))]) + 0.0


def collinear_spin_axis(rho):
    """Unit body axis of the line through the attachment points when they are collinear
    and the line passes through the centre of mass (the paper's rod), else None.

    Rotation about that line is the one no cable force can produce.
    """
    rho = np.asarray(rho, float).reshape(-1, 3)
    if len(rho) < 2:
        return None
    _, s, Vt = np.linalg.svd(rho - rho.mean(axis=0))
    axis = Vt[0] * np.sign(Vt[0][np.argmax(np.abs(Vt[0]))])
    if s[1] < 1e-9 * max(s[0], 1e-300) and np.linalg.norm(np.cross(rho[0], axis)) < 1e-9:
        return axis + 0.0
    return None


def _explain(Vu, names, rho):
    """A sentence on why these directions cannot be reached, where the geometry says."""
    generic = "not reachable from any thrust input"
    if rho is None or "eta0.x" not in names:
        return generic
    if len(np.asarray(rho).reshape(-1, 3)) == 1:
        return ("rotation of the payload about its single attachment point that no cable "
                "force can produce")
    axis = collinear_spin_axis(rho)
    i0 = names.index("eta0.x")
    eta_part = Vu[i0:i0 + 3]                      # payload-rotation rows of the basis
    # The basis spans the rotation about `axis` (and its rate) when projecting the
    # payload-rotation rows on that axis keeps all of their weight.
    if axis is not None and np.linalg.norm(axis @ eta_part) > 0.99 * np.linalg.norm(eta_part):
        return (f"payload rotation about body axis {np.round(axis, 6).tolist()}, the line "
                "through the collinear attachment points (and the centre of mass): no "
                "cable force has a moment about it")
    return generic
