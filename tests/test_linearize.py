"""Linearization about hover: closed-form M, G, B against Drake's AutoDiff Linearize."""

import numpy as np
import pytest

from helpers import hoverable_asymmetric_system, with_random_drag, without_drag
from qpdrake import (PayloadQuadsPlant, make_system, paper_rod_system, paper_triangle_system,
                     plutox_quad, point_payload, regular_polygon_payload)
from qpdrake.model import dynamics
from qpdrake.design.linearize import TangentMap, analytic_design_model, drake_design_model


def _systems():
    yield "rod", paper_rod_system()
    yield "triangle", paper_triangle_system()
    yield "single", make_system(point_payload(0.02, np.diag([2e-5, 2e-5, 3e-5]),
                                              [[0.0, 0.0, 0.03]]), plutox_quad())
    for n in range(2, 9):
        yield f"asymmetric{n}", hoverable_asymmetric_system(n, seed=n)
    yield "hexagon", make_system(regular_polygon_payload(6, 0.06, 0.3))
    yield "asymmetric3_draggy", with_random_drag(hoverable_asymmetric_system(3, seed=3),
                                                 np.random.default_rng(3))


SYSTEMS = dict(_systems())


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_analytic_matches_drake(name):
    sysp = SYSTEMS[name]
    dm = analytic_design_model(sysp)
    A0, B0, invariance = drake_design_model(sysp)
    assert invariance < 1e-9          # the tangent space is invariant, as it must be
    scale_A, scale_B = np.max(np.abs(dm.A0)), np.max(np.abs(dm.B0))
    assert np.max(np.abs(A0 - dm.A0)) < 1e-8 * scale_A
    assert np.max(np.abs(B0 - dm.B0)) < 1e-8 * scale_B
    # In a vacuum the open loop is conservative: every eigenvalue on the imaginary axis
    # (these layouts hang from at or above the centre of mass).
    ev = np.linalg.eigvals(analytic_design_model(without_drag(sysp)).A0)
    assert np.max(np.abs(ev.real)) < 1e-6 * np.max(np.abs(ev)), ev[np.argmax(np.abs(ev.real))]
    # ... and not trivially: there are pendulum modes.
    assert np.max(np.abs(ev.imag)) > 1.0
    # The air only takes energy out: nothing grows, and where there is drag, modes decay.
    ev = np.linalg.eigvals(dm.A0)
    assert np.max(ev.real) < 1e-6 * np.max(np.abs(ev))
    if np.any(dm.D):
        assert np.min(ev.real) < -1e-3


def test_mass_matrix_is_the_kinetic_energy():
    """1/2 z'^T M z' equals the plant's own kinetic energy for small minimal velocities."""
    sysp = hoverable_asymmetric_system(4, seed=11)
    dm = analytic_design_model(sysp)
    plant = PayloadQuadsPlant(sysp, input_mode="thrust_vector")
    tangent = TangentMap(plant.layout)
    p = sysp.arrays()
    rng = np.random.default_rng(0)
    for _ in range(5):
        rates = rng.normal(size=dm.nx)
        dz = np.concatenate([np.zeros(dm.nx), rates])
        x = plant.layout.pack(plant.HoverState(x0=[0, 0, 0])) + tangent.T @ dz
        st = plant.layout.unpack(x)
        kinetic = dynamics.energy(p, st) - p["g"] * (
            p["m0"] * st.x0[2] + np.sum(p["m"] * dynamics.quad_positions(p, st)[:, 2]))
        assert kinetic == pytest.approx(0.5 * rates @ dm.M @ rates, rel=1e-12)


def test_bottom_heavy_and_top_heavy_payloads():
    """Hanging from above the centre of mass is a stable pendulum; from below, it tips over."""
    for height, unstable in [(0.02, False), (-0.02, True)]:
        rho = [[0.2, 0.0, height], [-0.1, 0.17, height], [-0.1, -0.17, height]]
        sysp = make_system(point_payload(0.05, np.diag([4e-4, 4e-4, 8e-4]), rho))
        ev = np.linalg.eigvals(analytic_design_model(sysp).A0)
        assert (np.max(ev.real) > 0.1) == unstable, ev
