"""The equations of motion for every scalar type and both input modes, and energy.

Reduced model of Lee, Sreenath & Kumar (2013), written for e3 up (derivation in
docs/dynamics.md). With a = x0'' + g e3 and w_i = R0^T q_i, c_i = w_i x rho_i,
g_i = [q_i; -c_i] in R^6, the payload's accelerations solve

    (diag(m0 I, J0) + sum_i m_i g_i g_i^T) [a; Omega0'] = sum_i s_i g_i - [0; Omega0 x J0 Omega0]
    s_i = q_i . u_i - m_i l_i |omega_i|^2 - m_i q_i . R0 (Omega0 x (Omega0 x rho_i)),

which is the reduced form (1)-(2) of docs/dynamics.md with the 6x6 mass matrix made
visibly symmetric positive definite. Then, with a_i = a + R0 (Omega0' x rho_i + Omega0 x (Omega0 x rho_i))
the attachment point's acceleration plus g e3,

    omega_i' = q_i x (a_i - u_i / m_i) / l_i
    T_i      = m_i (q_i . a_i + l_i |omega_i|^2) - q_i . u_i       (T_i < 0: slack)
    J_i Omega_i' = M_i - Omega_i x J_i Omega_i,    u_i = f_i R_i e3.

Those equations are written once, in kernel.py (compiled by numba for floats, the
same source run as Python for AutoDiffXd); this module is their array-level entry
point plus the kinematics and energy, which are checks and outputs rather than the
integrator's hot path. No function here keeps state between calls.
"""

import numpy as np

from . import kernel
from .linalg import cross


def _evaluate(p, layout, x, inputs, k_stab):
    """(xdot, T_i in N) from the one kernel; float arrays compiled, object arrays in Python."""
    return kernel.evaluate(np.asarray(x), np.asarray(inputs), kernel.pack_params(p),
                           layout.n, layout.quad_attitudes, k_stab)


def state_derivative(p, layout, x, inputs, k_stab):
    """xdot for the state layout (state.py) and the mode's input vector.

    inputs: [f_i, M_i] per quad (4n) with quad attitudes, else u_i (3n).
    k_stab (1/s) is the rate at which stored quaternions and cable vectors are
    pulled back onto their manifolds; those terms vanish on the manifolds.
    """
    return _evaluate(p, layout, x, inputs, k_stab)[0]


def cable_tensions(p, layout, x, inputs):
    """T_i (n,), N; negative means the taut-cable model does not hold."""
    return _evaluate(p, layout, x, inputs, 0.0)[1]


def _transposed(R):
    """R^T of one rotation (3, 3) or of each of a stack (..., 3, 3)."""
    return np.swapaxes(R, -1, -2)


# quad_positions, quad_velocities and com_velocity take one state or a whole log of them:
# a PlantState whose arrays have a leading axis of k rows (StateLayout.unpack_all) gives
# k rows back, each the same numbers as the state alone (the metrics read logs this way).


def attachment_points(p, st):
    """x0 + R0 rho_i, (n,3), m: where the cables hold the payload; (k, n, 3) for k states."""
    return st.x0[..., None, :] + p["rho"] @ _transposed(st.R0)


def quad_positions(p, st):
    """x_i = x0 + R0 rho_i - l_i q_i, (n,3), m (q_i is r_i for a slack cable: the same);
    (k, n, 3) for k states."""
    return attachment_points(p, st) - p["l"][:, None] * st.q


def quad_velocities(p, st):
    """x_i' = v0 + R0 (Omega0 x rho_i) - l_i omega_i x q_i, (n,3), m/s; for a slack cable
    (st.taut False) x_i' = v0 + R0 (Omega0 x rho_i) - l_i r_i'."""
    rel = cross(st.omega, st.q)
    if st.taut is not None:
        rel = np.where(np.asarray(st.taut, bool)[..., None], rel, st.omega)
    return (st.v0[..., None, :] + cross(st.Omega0[..., None, :], p["rho"]) @ _transposed(st.R0)
            - p["l"][:, None] * rel)


def com_velocity(p, st):
    """The whole mechanism's centre-of-mass velocity (3, m/s, world; (k, 3) for k states):
    its linear momentum over its mass."""
    return (p["m0"] * st.v0 + p["m"] @ quad_velocities(p, st)) / (p["m0"] + p["m"].sum())


def energy(p, st):
    """Total mechanical energy (J): kinetic of payload and quads plus gravity potential."""
    xq, vq = quad_positions(p, st), quad_velocities(p, st)
    E = 0.5 * p["m0"] * (st.v0 @ st.v0) + 0.5 * st.Omega0 @ (p["J0"] @ st.Omega0)
    E = E + 0.5 * np.sum(p["m"] * (vq * vq).sum(1))
    E = E + p["g"] * (p["m0"] * st.x0[2] + np.sum(p["m"] * xq[:, 2]))
    if st.Omega is not None:
        JOmega = (p["J"] @ st.Omega[:, :, None])[:, :, 0]
        E = E + 0.5 * np.sum(st.Omega * JOmega)
    return E


__all__ = ["state_derivative", "cable_tensions",
           "quad_positions", "quad_velocities", "energy"]
