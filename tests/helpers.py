"""Shared builders for the tests: systems with asymmetric layouts and random states."""

import numpy as np

from qpdrake import QuadParams, make_system, point_payload
from qpdrake.model.state import PlantState

# An asymmetric 4-quad layout whose minimum-norm hover split is strictly positive.
ASYMMETRIC_4 = [[0.30, 0.05, 0.02], [-0.20, 0.25, -0.01], [-0.25, -0.20, 0.00],
                [0.10, -0.30, 0.03]]


def random_inertia(rng, scale):
    """A physically valid, non-diagonal inertia.

    Principal moments (b+c, a+c, a+b) with a, b, c > 0 are those of some mass
    distribution (second moments a, b, c along the axes), turned by a random rotation.
    """
    a, b, c = rng.uniform(0.2, 1.0, size=3) * scale
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q @ np.diag([b + c, a + c, a + b]) @ Q.T


def asymmetric_system(n, seed=0, cable_length=None):
    """n quads with different masses, inertias and cable lengths on scattered points."""
    rng = np.random.default_rng(seed)
    if n == 4:
        rho = np.array(ASYMMETRIC_4)
    else:
        angles = np.sort(rng.uniform(0, 2 * np.pi, n)) if n > 1 else np.zeros(1)
        radius = rng.uniform(0.15, 0.4, n)
        rho = np.stack([radius * np.cos(angles), radius * np.sin(angles),
                        rng.uniform(-0.03, 0.03, n)], axis=1)
    payload = point_payload(rng.uniform(0.02, 0.2), random_inertia(rng, 2e-3), rho.tolist())
    sysp = make_system(payload)
    for i in range(n):
        sysp.quads[i] = QuadParams(name=f"q{i}", mass=float(rng.uniform(0.04, 0.3)),
                                   inertia=random_inertia(rng, 5e-5).tolist(), max_thrust=10.0)
        sysp.cables[i].length = float(cable_length or rng.uniform(0.3, 1.0))
    return sysp.validate()


def random_rotation(rng, max_angle=np.pi):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, max_angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.identity(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def random_state(rng, n, quad_attitudes=True, max_cable_angle_deg=50.0, rate_scale=1.0,
                 max_payload_angle=0.8):
    """A random state away from joint singularities: cables within a cone about -e3."""
    q = np.zeros((n, 3))
    for i in range(n):
        tilt = np.radians(rng.uniform(0, max_cable_angle_deg))
        az = rng.uniform(0, 2 * np.pi)
        q[i] = [np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)]
    omega = rng.normal(size=(n, 3)) * rate_scale
    omega -= np.sum(omega * q, axis=1)[:, None] * q
    st = PlantState(x0=rng.normal(size=3), R0=random_rotation(rng, max_payload_angle),
                    v0=rng.normal(size=3) * rate_scale, Omega0=rng.normal(size=3) * rate_scale,
                    q=q, omega=omega)
    if quad_attitudes:
        st.R = np.array([random_rotation(rng, 0.7) for _ in range(n)])
        st.Omega = rng.normal(size=(n, 3)) * rate_scale * 3
    return st


def random_inputs(rng, plant):
    """Hover input plus a random perturbation of a tenth of each quad's weight."""
    u = plant.HoverInput().astype(float)
    m = plant.params.arrays()["m"]
    g = plant.params.gravity
    if plant.input_mode == "thrust_moment":
        u = u.reshape(-1, 4)
        u[:, 0] *= rng.uniform(0.7, 1.3, size=len(u))
        u[:, 1:] = rng.normal(size=(len(u), 3)) * 2e-4
    else:
        u = u.reshape(-1, 3) + rng.normal(size=(len(m), 3)) * (0.1 * m * g)[:, None]
    return u.ravel()


def hoverable_asymmetric_system(n, seed):
    """A random asymmetric layout (masses, inertias, lengths, points) that can hover.

    Points are scattered in plan view with heights >= 0 (attachments at or above the
    centre of mass), redrawn until the minimum-norm hover split is strictly positive.
    """
    from qpdrake import HoverInfeasibleError, hover_equilibrium, plutox_quad
    rng = np.random.default_rng(seed)
    for _ in range(1000):
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radius = rng.uniform(0.15, 0.4, n)
        rho = np.stack([radius * np.cos(angles), radius * np.sin(angles),
                        rng.uniform(0.0, 0.03, n)], axis=1)
        rho[:, :2] -= rho[:, :2].mean(axis=0)   # centre of mass near the middle
        payload = point_payload(rng.uniform(0.02, 0.06), random_inertia(rng, 1e-3), rho.tolist())
        sysp = make_system(payload, plutox_quad())
        for i in range(n):
            sysp.quads[i].mass = float(rng.uniform(0.045, 0.06))
            sysp.cables[i].length = float(rng.uniform(0.4, 0.6))
        try:
            hover_equilibrium(sysp.validate(), check_thrust_limits=False)
            return sysp
        except HoverInfeasibleError:
            continue
    raise RuntimeError("no hoverable layout found")


def with_random_drag(sysp, rng, scale=1.0):
    """A copy of sysp whose payload and quads all have random air drag, every kind of term
    large enough to matter (N s/m, N s^2/m^2, N m s/rad, N m s^2/rad^2, times scale)."""
    import copy

    from qpdrake.model.params import AirDrag
    out = copy.deepcopy(sysp)
    for body in [out.payload, *out.quads]:
        body.drag = AirDrag(linear=(rng.uniform(0, 0.05, 3) * scale).tolist(),
                            quadratic=(rng.uniform(0, 0.05, 3) * scale).tolist(),
                            rotational_linear=(rng.uniform(0, 1e-4, 3) * scale).tolist(),
                            rotational_quadratic=(rng.uniform(0, 1e-4, 3) * scale).tolist())
    return out.validate()


def without_drag(sysp):
    """A copy of sysp in a vacuum: every drag coefficient zero (energy is conserved)."""
    return sysp.in_vacuum().validate()
