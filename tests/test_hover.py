"""Hover: the static tension split for any geometry, and a plant at rest at hover."""

import numpy as np
import pytest

from helpers import ASYMMETRIC_4, asymmetric_system
from qpdrake import (HoverInfeasibleError, ParameterError, PayloadQuadsPlant, hover_equilibrium,
                     paper_rod_system, paper_triangle_system, static_tension_split)


def _check_static(T, rho, m0, g):
    rho = np.asarray(rho)
    force = np.sum(T)
    moment = np.sum(np.cross(rho, T[:, None] * np.array([0, 0, 1.0])), axis=0)
    assert force == pytest.approx(m0 * g, rel=1e-12)
    assert np.max(np.abs(moment)) < 1e-12


def test_three_noncollinear_points_give_the_unique_split():
    rho = [[0.3, 0.0, 0.0], [-0.1, 0.2, 0.05], [-0.15, -0.25, -0.02]]
    T = static_tension_split(rho, 0.5, 9.81)
    _check_static(T, rho, 0.5, 9.81)
    # Unique: the 3x3 system is invertible, so solving it directly gives the same numbers.
    A = np.array([[1, 1, 1], [r[0] for r in rho], [r[1] for r in rho]])
    np.testing.assert_allclose(T, np.linalg.solve(A, [0.5 * 9.81, 0, 0]), rtol=1e-12)


def test_more_points_give_the_minimum_norm_split():
    T = static_tension_split(ASYMMETRIC_4, 0.1, 9.81)
    _check_static(T, ASYMMETRIC_4, 0.1, 9.81)
    # Minimum norm: T is orthogonal to the null space of the equilibrium equations.
    A = np.array([np.ones(4), [r[0] for r in ASYMMETRIC_4], [r[1] for r in ASYMMETRIC_4]])
    null = np.linalg.svd(A)[2][-1]
    assert abs(null @ T) < 1e-12
    assert np.all(T > 0)


def test_collinear_points_through_the_centre_of_mass():
    rho = [[0.3, 0.0, 0.0], [-0.1, 0.0, 0.0]]
    T = static_tension_split(rho, 0.2, 9.81)
    # Lever rule: T0 * 0.3 = T1 * 0.1.
    np.testing.assert_allclose(T, 0.2 * 9.81 * np.array([0.25, 0.75]), rtol=1e-12)
    # The rod and the triangle split their weight equally (the paper's f_ie).
    np.testing.assert_allclose(hover_equilibrium(paper_rod_system()).tensions, 0.024 * 9.81 / 2)
    np.testing.assert_allclose(hover_equilibrium(paper_triangle_system()).tensions,
                               0.023 * 9.81 / 3)


@pytest.mark.parametrize("rho, message", [
    ([[0.3, 0.05, 0.0], [-0.3, 0.05, 0.0]], "collinear in plan view"),
    ([[0.1, 0.0, 0.0]], "single attachment point"),
    ([[0.3, 0.0, 0.0], [0.5, 0.1, 0.0], [0.5, -0.1, 0.0]], r"attachment_points\[\d\]: hover "
                                                            "would need tension"),
])
def test_infeasible_hover_is_explained(rho, message):
    with pytest.raises(HoverInfeasibleError, match=message):
        static_tension_split(rho, 0.1, 9.81)


def test_thrust_limit_names_the_quad():
    sysp = paper_rod_system()
    sysp.quads[1].max_thrust = 0.2
    with pytest.raises(ParameterError, match=r"quads\[1\]\.max_thrust"):
        hover_equilibrium(sysp)


@pytest.mark.parametrize("make", [paper_rod_system, paper_triangle_system,
                                  lambda: asymmetric_system(4, seed=1)],
                         ids=["rod", "triangle", "asymmetric4"])
@pytest.mark.parametrize("mode", ["thrust_moment", "thrust_vector"])
def test_plant_is_at_rest_at_hover(make, mode):
    sysp = make()
    plant = PayloadQuadsPlant(sysp, input_mode=mode)
    context = plant.CreateDefaultContext()
    plant.SetState(context, plant.HoverState(x0=[0.4, -1.0, 2.0]))
    plant.get_input_port().FixValue(context, plant.HoverInput())
    xdot = plant.EvalTimeDerivatives(context).CopyToVector()
    assert np.max(np.abs(xdot)) < 1e-12
    tensions = plant.GetOutputPort("cable_tensions").Eval(context)
    np.testing.assert_allclose(tensions, hover_equilibrium(sysp).tensions, rtol=1e-12)
    assert not np.any(plant.GetOutputPort("slack_cables").Eval(context))
    # Perturbing a thrust by 1 % does move it: the check above is not vacuous.
    u = plant.HoverInput().copy()
    u[0 if mode == "thrust_moment" else 2] *= 1.01
    plant.get_input_port().FixValue(context, u)
    assert np.max(np.abs(plant.EvalTimeDerivatives(context).CopyToVector())) > 1e-4
