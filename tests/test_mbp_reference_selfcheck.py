"""Sanity checks of the MultibodyPlant reference model itself (tests/mbp_reference.py).

The reference is only useful for cross-checking the library if it is right, so
these tests check it against facts that do not depend on either implementation:
state round trips, hover equilibrium, free fall, energy conservation, and the
Newton-Euler equations of each body with the reported cable tensions.
"""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mbp_reference import MultibodyReference  # noqa: E402

G = 9.81
E3 = np.array([0.0, 0.0, 1.0])


def random_rotation(rng):
    """Uniformly random rotation matrix (QR of a Gaussian matrix, sign-fixed)."""
    Q, Rr = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(Rr)))
    if np.linalg.det(Q) < 0.0:
        Q[:, 0] = -Q[:, 0]
    return Q


def random_inertia(rng, scale):
    """Random symmetric positive-definite inertia (principal moments satisfy the
    triangle inequality, so it is physically valid), rotated randomly."""
    a, b = rng.uniform(0.6, 1.0, 2)
    d = scale * np.array([a, b, rng.uniform(abs(a - b) + 0.1, a + b - 0.05)])
    Q = random_rotation(rng)
    return Q @ np.diag(d) @ Q.T


def make_model(rng, n):
    return MultibodyReference(
        m0=rng.uniform(0.5, 2.0),
        J0=random_inertia(rng, 0.05),
        rho=rng.uniform(-0.4, 0.4, size=(n, 3)),
        quad_masses=rng.uniform(0.5, 1.5, n),
        quad_inertias=np.array([random_inertia(rng, 0.01) for _ in range(n)]),
        cable_lengths=rng.uniform(0.5, 1.5, n),
        g=G,
    )


def random_state(rng, n, rates=True):
    q = rng.normal(size=(n, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    omega = rng.normal(size=(n, 3)) if rates else np.zeros((n, 3))
    omega -= np.sum(omega * q, axis=1, keepdims=True) * q  # omega_i perpendicular to q_i
    return dict(
        x0=rng.normal(size=3),
        R0=random_rotation(rng),
        v0=rng.normal(size=3) if rates else np.zeros(3),
        Omega0=rng.normal(size=3) if rates else np.zeros(3),
        q=q,
        omega=omega,
        R=np.array([random_rotation(rng) for _ in range(n)]),
        Omega=rng.normal(size=(n, 3)) if rates else np.zeros((n, 3)),
    )


def set_random_state(model, rng, rates=True):
    """Draw random states until one is accepted (non-singular joints)."""
    for _ in range(100):
        s = random_state(rng, model.n, rates)
        try:
            model.set_state(**s)
            return s
        except ValueError:
            continue
    raise AssertionError("could not draw a non-singular state")


@pytest.mark.parametrize("n", [1, 2, 3])
def test_set_get_round_trip(n):
    rng = np.random.default_rng(100 + n)
    model = make_model(rng, n)
    for _ in range(5):
        s = set_random_state(model, rng)
        got = model.get_state()
        assert set(got) == set(s)
        for key in s:
            np.testing.assert_allclose(got[key], s[key], rtol=0, atol=1e-12, err_msg=key)


def test_singular_states_are_rejected():
    rng = np.random.default_rng(7)
    model = make_model(rng, 1)
    s = random_state(rng, 1)
    s["R0"] = np.eye(3)
    # Cable along the payload x axis: universal-joint singularity.
    s["q"] = np.array([[1.0, 0.0, 0.0]])
    s["omega"] = np.array([[0.0, 0.3, -0.2]])
    with pytest.raises(ValueError, match="universal"):
        model.set_state(**s)
    # Quad x axis along the cable (pitch = pi/2 relative to it): rpy gimbal lock.
    s["q"] = np.array([[0.0, 0.0, -1.0]])
    s["omega"] = np.array([[0.1, 0.2, 0.0]])
    s["R"] = np.array([[[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]])
    with pytest.raises(ValueError, match="gimbal"):
        model.set_state(**s)


def test_hover_equilibrium_two_quads():
    m0, mq = 1.2, np.array([0.8, 0.6])
    model = MultibodyReference(
        m0=m0, J0=np.diag([0.02, 0.03, 0.04]), rho=[[0.3, 0, 0], [-0.3, 0, 0]],
        quad_masses=mq, quad_inertias=[np.diag([0.01, 0.012, 0.02])] * 2,
        cable_lengths=[1.0, 0.7], g=G)
    model.set_state(x0=[0.1, -0.2, 2.0], R0=np.eye(3), v0=np.zeros(3), Omega0=np.zeros(3),
                    q=[-E3, -E3], omega=np.zeros((2, 3)), R=[np.eye(3)] * 2,
                    Omega=np.zeros((2, 3)))
    model.set_inputs(f=(mq + m0 / 2) * G, M=np.zeros((2, 3)))
    acc = model.accelerations()
    for key in ("a0", "dOmega0", "domega", "dOmega", "a_quad"):
        np.testing.assert_allclose(acc[key], 0.0, rtol=0, atol=1e-10, err_msg=key)
    np.testing.assert_allclose(acc["tension"], [m0 * G / 2] * 2, rtol=0, atol=1e-10)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_free_fall_from_rest(n):
    """With no thrust/moments and zero rates, every body falls with -g e3,
    nothing rotates and the cables are slack (T = 0)."""
    rng = np.random.default_rng(200 + n)
    model = make_model(rng, n)
    model.set_inputs(np.zeros(n), np.zeros((n, 3)))
    for _ in range(3):
        set_random_state(model, rng, rates=False)
        acc = model.accelerations()
        np.testing.assert_allclose(acc["a0"], -G * E3, rtol=0, atol=1e-10)
        np.testing.assert_allclose(acc["a_quad"], np.tile(-G * E3, (n, 1)), rtol=0, atol=1e-10)
        for key in ("dOmega0", "domega", "dOmega", "tension"):
            np.testing.assert_allclose(acc[key], 0.0, rtol=0, atol=1e-10, err_msg=key)


@pytest.mark.parametrize("n", [1, 3])
def test_newton_euler_with_reported_tensions(n):
    """At random states and inputs, the reported accelerations and tensions
    satisfy every body's Newton-Euler equations and the cable constraint:

    quad:    m_i a_i = f_i R_i e3 - m_i g e3 + T_i q_i
             J_i dOmega_i + Omega_i x J_i Omega_i = M_i   (ball joint at the CoM)
    payload: m0 a0 = -m0 g e3 - sum T_i q_i
             J0 dOmega0 + Omega0 x J0 Omega0 = sum rho_i x R0^T (-T_i q_i)
    cable:   a_i = a0 + R0 (dOmega0^ + Omega0^ Omega0^) rho_i - l_i q_i'',
             q_i'' = domega_i x q_i + omega_i x (omega_i x q_i)
    Together these are the full equations of motion (in non-minimal form), so
    this checks all accelerations and the tensions, not just their consistency.
    """
    rng = np.random.default_rng(300 + n)
    model = make_model(rng, n)
    for _ in range(3):
        s = set_random_state(model, rng)
        f = rng.uniform(0.0, 20.0, n)
        M = rng.normal(size=(n, 3))
        model.set_inputs(f, M)
        acc = model.accelerations()
        reactions = model.plant.get_reaction_forces_output_port().Eval(model.context)
        T, q, R0 = acc["tension"], s["q"], s["R0"]
        Om0, J0 = s["Omega0"], model.J0
        moment0 = np.zeros(3)
        for i in range(n):
            mi, Ji, Ri, Omi = model.quad_masses[i], model.quad_inertias[i], s["R"][i], s["Omega"][i]
            np.testing.assert_allclose(
                mi * acc["a_quad"][i], f[i] * Ri[:, 2] - mi * G * E3 + T[i] * q[i],
                rtol=0, atol=1e-10)
            np.testing.assert_allclose(
                Ji @ acc["dOmega"][i] + np.cross(Omi, Ji @ Omi), M[i], rtol=0, atol=1e-10)
            qdd = np.cross(acc["domega"][i], q[i]) + np.cross(s["omega"][i], np.cross(s["omega"][i], q[i]))
            a_attach = acc["a0"] + R0 @ (np.cross(acc["dOmega0"], model.rho[i])
                                         + np.cross(Om0, np.cross(Om0, model.rho[i])))
            np.testing.assert_allclose(acc["a_quad"][i], a_attach - model.cable_lengths[i] * qdd,
                                       rtol=0, atol=1e-9)
            np.testing.assert_allclose(acc["domega"][i] @ q[i], 0.0, atol=1e-10)
            moment0 += np.cross(model.rho[i], R0.T @ (-T[i] * q[i]))
            # The massless link is a two-force member: the universal joint passes
            # no torque, and its force on the link (link frame, z = -q_i) is -T_i e3.
            F_u = reactions[int(model.ujoints[i].index())]
            np.testing.assert_allclose(F_u.rotational(), 0.0, rtol=0, atol=1e-10)
            np.testing.assert_allclose(F_u.translational(), -T[i] * E3, rtol=0, atol=1e-10)
        np.testing.assert_allclose(model.m0 * acc["a0"], -model.m0 * G * E3 - T @ q,
                                   rtol=0, atol=1e-10)
        np.testing.assert_allclose(J0 @ acc["dOmega0"] + np.cross(Om0, J0 @ Om0), moment0,
                                   rtol=0, atol=1e-10)


def swinging_state(n):
    """Near-hover state with tilted, swinging cables and rotating bodies."""
    tilt = [0.4, -0.3, 0.25][:n]
    q = np.array([[np.sin(a), 0.2 * np.sin(a), -np.cos(a)] for a in tilt])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    omega = np.array([[0.0, 1.2, 0.0], [0.8, 0.0, 0.3], [-0.5, 0.7, 0.0]])[:n]
    omega -= np.sum(omega * q, axis=1, keepdims=True) * q
    c, s = np.cos(0.2), np.sin(0.2)
    tilted = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return dict(x0=np.array([0.0, 0.0, 1.0]), R0=np.eye(3), v0=np.array([0.3, -0.2, 0.5]),
                Omega0=np.array([0.2, -0.4, 0.3]), q=q, omega=omega,
                R=np.array([tilted] * n), Omega=np.tile([0.5, -0.3, 1.0], (n, 1)))


@pytest.mark.parametrize("kind", ["swinging", "random_tumbling"])
def test_energy_conserved_without_inputs(kind):
    rng = np.random.default_rng(400)
    n = 3
    model = make_model(rng, n)
    model.set_inputs(np.zeros(n), np.zeros((n, 3)))
    if kind == "swinging":
        s = swinging_state(n)
        model.set_state(**s)
    else:
        s = set_random_state(model, rng)
    # Cross-check the energy formula against Drake's own kinetic + potential energy.
    E0 = model.energy()
    drake_E = (model.plant.CalcKineticEnergy(model.context)
               + model.plant.CalcPotentialEnergy(model.context))
    assert abs(E0 - drake_E) <= 1e-12 * max(1.0, abs(E0))
    KE0 = E0 - G * (model.m0 * s["x0"][2]
                    + sum(model.quad_masses[i] * (s["x0"] + s["R0"] @ model.rho[i]
                                                  - model.cable_lengths[i] * s["q"][i])[2]
                          for i in range(n)))
    assert abs(KE0 - model.plant.CalcKineticEnergy(model.context)) <= 1e-12 * KE0
    assert KE0 > 0.5  # genuinely moving
    times = [1.5, 0.5, 2.0, 1.0]  # any order
    states = model.simulate(2.0, times)
    assert len(states) == len(times)
    # The model is left at the final state, which is the t = 2 sample.
    for key, val in model.get_state().items():
        np.testing.assert_array_equal(states[2][key], val)
    # It really moved: the payload fell and the cables swung.
    assert states[2]["x0"][2] < s["x0"][2] - 10.0
    assert np.abs(states[2]["q"] - s["q"]).max() > 0.1
    for st in states:
        model.set_state(**st)
        assert abs(model.energy() - E0) <= 1e-9 * KE0
