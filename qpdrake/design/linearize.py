"""Linearization about hover in minimal coordinates (docs/linearization.md).

Minimal configuration x = [dx0 (3), eta0 (3), s_1 (2) .. s_n (2)] with
R0 = exp(hat(eta0)), q_i = exp(hat(xi_i)) (-e3), xi_i = C s_i, C = [e1 e2];
so xi_i is the cable's small rotation vector and, to first order,
dq_i = xi_i x q_ie = e3 x xi_i, omega_i = xi_i', Omega0 = eta0'. (The design
notes write dq_i = xi_i x e3, i.e. the opposite sign of xi_i; with ours the online
error e_q_i = hat(q_di) q_i equals xi_i exactly.) With z = [x, x'] and
du = [du_1 .. du_n] (thrust-vector deviations, N):

    M x'' + D x' + G x = B du,      z' = A0 z + B0 du,

D being the air's linear drag (zero in a vacuum; the quadratic terms vanish at hover).

``analytic_design_model`` gives M, G, B in closed form; ``drake_design_model``
linearizes PayloadQuadsPlant (thrust-vector mode) with Drake's AutoDiff
``Linearize`` and maps it to the same coordinates with ``TangentMap``.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.primitives import Linearize

from ..model.linalg import hat
from ..model.hover import hover_equilibrium
from .coordinates import MinimalLayout

E3 = np.array([0.0, 0.0, 1.0])
C = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
# dq_i = e3 x (C s_i) = HAT_E3_C s_i.
HAT_E3_C = hat(E3) @ C


def minimal_names(n, quad_attitudes=False):
    """Names of the minimal coordinates z (configuration, then rates): MinimalLayout.names."""
    return MinimalLayout(n, quad_attitudes).names()


@dataclass
class DesignModel:
    """Linear design model about hover: M x'' + D x' + G x = B du and z' = A0 z + B0 du."""

    M: np.ndarray       # mass matrix (kg, kg m, kg m^2 by coordinate)
    G: np.ndarray       # stiffness of gravity and the hover thrusts (N/m, N m/rad)
    B: np.ndarray       # input map of the thrust-vector deviations du
    A0: np.ndarray
    B0: np.ndarray
    names: list
    # Linear air drag's damping (N s/m, N m s/rad by coordinate; zero in a vacuum).
    D: np.ndarray = None

    @property
    def nx(self):
        """Size of the configuration x (z has 2 nx entries)."""
        return self.M.shape[0]


def _state_space(M, G, B, D):
    """A0, B0 of z' = A0 z + B0 du from M x'' + D x' + G x = B du."""
    k = M.shape[0]
    Minv = np.linalg.inv(M)
    A0 = np.block([[np.zeros((k, k)), np.identity(k)], [-Minv @ G, -Minv @ D]])
    B0 = np.vstack([np.zeros((k, B.shape[1])), Minv @ B])
    return A0, B0


def quad_position_jacobians(params):
    """P_i (n, 3, MinimalLayout(n).nx; m/m, m/rad): d x_i / d x at hover, so x_i' = P_i x'."""
    a, n = params.arrays(), params.n
    L = MinimalLayout(n)
    P = np.zeros((n, 3, L.nx))
    for i in range(n):
        P[i, :, L.dx0] = np.identity(3)
        P[i, :, L.eta0] = -hat(a["rho"][i])        # d(R0 rho_i) = eta0 x rho_i
        P[i, :, L.cable(i)] = -a["l"][i] * HAT_E3_C   # -l_i dq_i
    return P


def analytic_design_model(params):
    """M, G, B in closed form (derivation in docs/linearization.md).

    M = diag(m0 I, J0, 0) + sum_i m_i P_i^T P_i  (kinetic energy at hover),
    G = Hessian of the potential -sum_i T_i e3.x_i (gravity and the hover thrusts
        together, whose gradient vanishes at hover):
        G_eta eta = sum_i T_i rho_i,z (I - e3 e3^T),  G_s_i s_i = T_i l_i I_2,
    B = [P_1^T .. P_n^T]  (virtual work of du_i at the quads),
    D = diag(c0, c0_rot, 0) + sum_i P_i^T diag(c_i) P_i  (the linear drag coefficients'
        virtual work at hover, where every body's axes are the world's and the quadratic
        terms' slopes vanish).
    """
    a, n = params.arrays(), params.n
    T = hover_equilibrium(params, check_thrust_limits=False).tensions
    P = quad_position_jacobians(params)
    L = MinimalLayout(n)
    M = np.zeros((L.nx, L.nx))
    M[L.dx0, L.dx0] = a["m0"] * np.identity(3)
    M[L.eta0, L.eta0] = a["J0"]
    M += np.einsum("i,iak,ial->kl", a["m"], P, P)
    G = np.zeros((L.nx, L.nx))
    G[L.eta0, L.eta0] = np.sum(T * a["rho"][:, 2]) * np.diag([1.0, 1.0, 0.0])
    for i in range(n):
        G[L.cable(i), L.cable(i)] = T[i] * a["l"][i] * np.identity(2)
    B = np.concatenate([P[i].T for i in range(n)], axis=1)
    D = np.zeros((L.nx, L.nx))
    D[L.dx0, L.dx0] = np.diag(a["drag0"][0:3])
    D[L.eta0, L.eta0] = np.diag(a["drag0"][6:9])
    D += np.einsum("ia,iak,ial->kl", a["drag"][:, 0:3], P, P)
    A0, B0 = _state_space(M, G, B, D)
    return DesignModel(M=M, G=G, B=B, A0=A0, B0=B0, names=L.names(), D=D)


class TangentMap:
    """Maps between the plant's state vector and minimal coordinates at hover.

    ``T`` (plant.layout.size x nz) takes a minimal deviation to a plant state
    deviation; ``S`` (nz x size) is a left inverse (S T = I) that reads minimal
    coordinates off a plant deviation. Because the constraint manifolds are
    invariant under the flow, their tangent space at hover is invariant under the
    linearized dynamics (A T = T A_min), so A_min = S A T for any left inverse.
    """

    def __init__(self, layout):
        n, L = layout.n, layout
        self.quad_attitudes = layout.quad_attitudes
        self.coordinates = Z = MinimalLayout(n, self.quad_attitudes)
        self.nz = Z.size
        T = np.zeros((L.size, self.nz))
        # Quaternion [1, eta/2] to first order; the body rate is eta'.
        quat_block = np.vstack([np.zeros(3), 0.5 * np.identity(3)])
        halves = [(L["x0"], L["quat0"], L["q"], L["quat"] if self.quad_attitudes else None,
                   Z.dx0, Z.eta0, Z.cable, Z.attitude, quat_block, HAT_E3_C),
                  (L["v0"], L["Omega0"], L["omega"], L["Omega"] if self.quad_attitudes else None,
                   Z.dx0_rate, Z.eta0_rate, Z.cable_rate, Z.attitude_rate, np.identity(3), C)]
        for pos, rot0, s, rot, z_pos, z_rot0, z_cable, z_rot, rot_block, cable in halves:
            T[pos, z_pos] = np.identity(3)
            T[rot0, z_rot0] = rot_block
            # dq_i = e3 x xi_i = HAT_E3_C s_i; omega_i = xi_i' = C s_i'. The plant stores
            # the cables (and quads) as n consecutive rows of 3 (4 for quaternions).
            per_cable = np.zeros((n, 3, self.nz))
            for i in range(n):
                per_cable[i][:, z_cable(i)] = cable
            T[s] = per_cable.reshape(-1, self.nz)
            if self.quad_attitudes:
                per_quad = np.zeros((n, rot_block.shape[0], self.nz))
                for i in range(n):
                    per_quad[i][:, z_rot(i)] = rot_block
                T[rot] = per_quad.reshape(-1, self.nz)
        self.T = T
        self.S = np.linalg.pinv(T)

    def reduce(self, A, B=None):
        """A_min = S A T (and B_min = S B) for a linearization of the plant about hover."""
        A_min = self.S @ A @ self.T
        return (A_min, None if B is None else self.S @ B)


def drake_design_model(params, stabilization_rate=10.0):
    """A0, B0 from Drake's Linearize of PayloadQuadsPlant in thrust-vector mode.

    Returns (A0, B0, invariance_error) where invariance_error = |A T - T A0|
    (max abs), a check that the tangent map is right.
    """
    from ..model.plant import PayloadQuadsPlant
    plant = PayloadQuadsPlant(params, input_mode="thrust_vector",
                              stabilization_rate=stabilization_rate)
    context = plant.CreateDefaultContext()
    plant.SetState(context, plant.HoverState())
    plant.get_input_port().FixValue(context, plant.HoverInput())
    lin = Linearize(plant, context, input_port_index=plant.get_input_port().get_index(),
                    output_port_index=plant.GetOutputPort("state").get_index())
    tangent = TangentMap(plant.layout)
    A0, B0 = tangent.reduce(lin.A(), lin.B())
    invariance = np.max(np.abs(lin.A() @ tangent.T - tangent.T @ A0))
    return A0, B0, invariance
