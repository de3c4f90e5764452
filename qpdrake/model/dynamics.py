"""The equations of motion: one implementation for every scalar type and both input modes.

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

No function here keeps state between calls.
"""

import numpy as np

from .linalg import cross, quaternion_rates, solve_spd

E3 = np.array([0.0, 0.0, 1.0])


def payload_cable_accelerations(p, R0, Omega0, q, omega, u):
    """Accelerations and tensions given the configuration, rates and thrust vectors.

    p: parameter arrays (SystemParams.arrays()); R0 (3,3); Omega0 (3,) body;
    q, omega, u: (n,3) world. Returns (x0'' (3,), Omega0' (3,) body,
    omega' (n,3) world, T (n,) N).
    """
    m, l, rho, J0 = p["m"], p["l"], p["rho"], p["J0"]
    w = q @ R0                      # rows: R0^T q_i
    c = cross(w, rho)
    G = np.concatenate([q, -c], axis=1)                     # (n, 6)
    M = G.T @ (m[:, None] * G)
    M[:3, :3] = M[:3, :3] + p["m0"] * np.identity(3)
    M[3:, 3:] = M[3:, 3:] + J0
    centripetal_B = cross(Omega0, cross(Omega0, rho))  # (n, 3), payload frame
    centripetal_W = centripetal_B @ R0.T
    omega_sq = (omega * omega).sum(1)
    q_dot_u = (q * u).sum(1)
    s = q_dot_u - m * l * omega_sq - m * (q * centripetal_W).sum(1)
    rhs = G.T @ s
    rhs[3:] = rhs[3:] - cross(Omega0, J0 @ Omega0)
    sol = solve_spd(M, rhs)
    a, dOmega0 = sol[:3], sol[3:]
    a_att = a + (cross(dOmega0, rho) + centripetal_B) @ R0.T   # (n, 3)
    domega = cross(q, a_att - u / m[:, None]) / l[:, None]
    tension = m * ((q * a_att).sum(1) + l * omega_sq) - q_dot_u
    return a - p["g"] * E3, dOmega0, domega, tension


def thrust_vectors(st, thrust_moment):
    """Inertial thrust vectors u_i = f_i R_i e3 from the [f_i, M_i] input (n*4,)."""
    f = thrust_moment.reshape(-1, 4)[:, 0]
    return f[:, None] * st.R[:, :, 2]


def quad_angular_accelerations(p, Omega, moments):
    """Omega_i' (n,3) from Euler's equation J_i Omega_i' = M_i - Omega_i x J_i Omega_i."""
    J = p["J"]
    JOmega = (J @ Omega[:, :, None])[:, :, 0]
    rhs = moments - cross(Omega, JOmega)
    return (p["J_inv"] @ rhs[:, :, None])[:, :, 0]


def state_derivative(p, layout, x, inputs, k_stab):
    """xdot for the state layout (state.py) and the mode's input vector.

    inputs: [f_i, M_i] per quad (4n) with quad attitudes, else u_i (3n).
    k_stab (1/s) is the rate at which stored quaternions and cable vectors are
    pulled back onto their manifolds; those terms vanish on the manifolds.
    """
    n = layout.n
    st = layout.unpack(x)
    if layout.quad_attitudes:
        u = thrust_vectors(st, inputs)
    else:
        u = inputs.reshape(n, 3)
    a0, dOmega0, domega, _ = payload_cable_accelerations(p, st.R0, st.Omega0, st.q, st.omega, u)
    xdot = np.zeros_like(x)
    xdot[layout["x0"]] = x[layout["v0"]]
    s = x[layout["q"]].reshape(n, 3)
    s_sq = (s * s).sum(1)
    xdot[layout["q"]] = (cross(st.omega, s) + k_stab * (1.0 - s_sq)[:, None] * s).ravel()
    xdot[layout["v0"]] = a0
    xdot[layout["Omega0"]] = dOmega0
    omega_raw = x[layout["omega"]].reshape(n, 3)
    along = (omega_raw * st.q).sum(1)
    xdot[layout["omega"]] = (domega - k_stab * along[:, None] * st.q).ravel()
    quats = x[layout.all_quaternions].reshape(-1, 4)
    rates = st.Omega0[None, :]
    if layout.quad_attitudes:
        rates = np.concatenate([rates, st.Omega], axis=0)
    xdot[layout.all_quaternions] = quaternion_rates(quats, rates, k_stab).ravel()
    if layout.quad_attitudes:
        moments = inputs.reshape(n, 4)[:, 1:]
        xdot[layout["Omega"]] = quad_angular_accelerations(p, st.Omega, moments).ravel()
    return xdot


def cable_tensions(p, layout, x, inputs):
    """T_i (n,), N; negative means the taut-cable model does not hold."""
    st = layout.unpack(x)
    u = thrust_vectors(st, inputs) if layout.quad_attitudes else inputs.reshape(layout.n, 3)
    return payload_cable_accelerations(p, st.R0, st.Omega0, st.q, st.omega, u)[3]


def quad_positions(p, st):
    """x_i = x0 + R0 rho_i - l_i q_i, (n,3), m."""
    return st.x0 + p["rho"] @ st.R0.T - p["l"][:, None] * st.q


def quad_velocities(p, st):
    """x_i' = v0 + R0 (Omega0 x rho_i) - l_i omega_i x q_i, (n,3), m/s."""
    return (st.v0 + cross(st.Omega0, p["rho"]) @ st.R0.T
            - p["l"][:, None] * cross(st.omega, st.q))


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


__all__ = ["payload_cable_accelerations", "state_derivative", "cable_tensions",
           "quad_positions", "quad_velocities", "energy"]
