"""MinimalLayout and ErrorLayout against what the models and FollowerErrors actually produce."""

import numpy as np
import pytest

from qpdrake import (PayloadQuadsPlant, make_system, paper_rod_system, paper_triangle_system,
                     plutox_quad, point_payload, regular_polygon_payload)
from qpdrake.control.follower import ErrorLayout, FollowerErrors
from qpdrake.design.coordinates import MinimalLayout
from qpdrake.design.full_loop import full_loop_names, linearize_vehicles
from qpdrake.design.linearize import TangentMap, analytic_design_model

SYSTEMS = {
    1: lambda: make_system(point_payload(0.02, np.diag([2e-5, 2e-5, 3e-5]), [[0.0, 0.0, 0.03]]),
                           plutox_quad()),
    2: paper_rod_system,
    3: paper_triangle_system,
    6: lambda: make_system(regular_polygon_payload(6, 0.06, 0.3)),
}
FLAGS = [(False, False), (True, False), (True, True)]


def _covered(slices, size):
    """Every index 0..size-1 hit exactly once by the slices, in order (no gaps, no overlaps)."""
    return np.concatenate([np.arange(size)[sl] for sl in slices]).tolist() == list(range(size))


@pytest.mark.parametrize("n", sorted(SYSTEMS))
@pytest.mark.parametrize("quad_attitudes, pid_integrals", FLAGS)
def test_minimal_slices_tile_the_vector(n, quad_attitudes, pid_integrals):
    L = MinimalLayout(n, quad_attitudes, pid_integrals)
    assert _covered(L.slices.values(), L.size)
    assert _covered([L.configuration, L.rates] + ([L.pid] if pid_integrals else []), L.size)
    assert L.rates.stop - L.rates.start == L.nx
    per_item = [("s", L.cable), ("s_rate", L.cable_rate)]
    if quad_attitudes:
        per_item += [("zeta", L.attitude), ("zeta_rate", L.attitude_rate)]
    if pid_integrals:
        per_item += [("pid", L.pid_integral)]
    for block, part in per_item:
        sl = L[block]
        assert _covered([slice(0, sl.start)] + [part(i) for i in range(n)]
                        + [slice(sl.stop, L.size)], L.size)
    with pytest.raises(IndexError):
        L.cable(n)
    if not quad_attitudes:
        for absent in (lambda: L.zeta, lambda: L.attitude(0)):
            with pytest.raises(KeyError):
                absent()
    if not pid_integrals:
        with pytest.raises(KeyError):
            L.pid


@pytest.mark.parametrize("n", sorted(SYSTEMS))
@pytest.mark.parametrize("quad_attitudes, pid_integrals", FLAGS)
def test_names_label_the_slices(n, quad_attitudes, pid_integrals):
    L = MinimalLayout(n, quad_attitudes, pid_integrals)
    names = L.names()
    assert len(names) == len(set(names)) == L.size
    assert names[L.dx0] == ["dx0.x", "dx0.y", "dx0.z"]
    assert names[L.eta0_rate] == ["eta0.x'", "eta0.y'", "eta0.z'"]
    assert names[L.rates] == [f"{name}'" for name in names[L.configuration]]
    for i in range(n):
        assert names[L.cable(i)] == [f"s[{i}].x", f"s[{i}].y"]
        assert names[L.cable_rate(i)] == [f"s[{i}].x'", f"s[{i}].y'"]
        if quad_attitudes:
            assert names[L.attitude_rate(i)] == [f"zeta[{i}].{c}'" for c in "xyz"]
        if pid_integrals:
            assert names[L.pid_integral(i)] == [f"pid_integral[{i}].{a}"
                                                for a in ("roll", "pitch", "yaw")]


@pytest.mark.parametrize("n", sorted(SYSTEMS))
def test_layout_matches_the_models(n):
    params = SYSTEMS[n]()
    dm = analytic_design_model(params)
    L = MinimalLayout(n)
    assert dm.A0.shape == (L.size, L.size) and dm.M.shape == (L.nx, L.nx)
    assert dm.names == L.names()
    for mode, quad_attitudes in [("thrust_vector", False), ("thrust_moment", True)]:
        tangent = TangentMap(PayloadQuadsPlant(params, input_mode=mode).layout)
        assert tangent.T.shape[1] == MinimalLayout(n, quad_attitudes).size


def test_full_loop_layout_matches_drake():
    params = paper_rod_system()
    L = MinimalLayout(params.n, quad_attitudes=True, pid_integrals=True)
    assert linearize_vehicles(params).A.shape == (L.size, L.size)
    assert full_loop_names(params.n) == L.names()


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_error_layout_tiles_the_errors_port(n):
    E = ErrorLayout(n)
    assert FollowerErrors(n).get_output_port().size() == E.size
    per = [sl for j in range(n - 1) for sl in (E.e_q(j), E.e_omega(j))]
    assert _covered([E.e_R0, E.e_Omega0] + per, E.size)
    assert _covered([E.payload, E.followers], E.size)
    with pytest.raises(IndexError):
        E.e_q(n - 1)


@pytest.mark.parametrize("n", [2, 3, 6])
def test_errors_are_the_minimal_coordinates_they_name(n):
    """FollowerErrors, differentiated along each minimal coordinate, reads exactly that one.

    FollowerErrors computes the errors from the plant state without either layout, so this
    ties the two layouts (and TangentMap's columns) to the physics: e_R0 = eta0,
    e_Omega0 = eta0', and follower j's e_q, e_omega are s_{j+1}, s_{j+1}' to first order.
    """
    params = SYSTEMS[n]()
    plant = PayloadQuadsPlant(params)
    tangent = TangentMap(plant.layout)
    L, E = tangent.coordinates, ErrorLayout(n)
    system = FollowerErrors(n)
    context = system.CreateDefaultContext()
    x_hover = plant.layout.pack(plant.HoverState())

    def errors(x):
        system.get_input_port().FixValue(context, x)
        return system.get_output_port().Eval(context)

    eps = 1e-6
    J = np.column_stack([(errors(x_hover + eps * t) - errors(x_hover - eps * t)) / (2 * eps)
                         for t in tangent.T.T])
    expected = np.zeros((E.size, L.size))
    expected[E.e_R0, L.eta0] = np.identity(3)
    expected[E.e_Omega0, L.eta0_rate] = np.identity(3)
    for j in range(n - 1):
        expected[E.e_q(j), L.cable(j + 1)] = np.identity(2)
        expected[E.e_omega(j), L.cable_rate(j + 1)] = np.identity(2)
    assert np.max(np.abs(J - expected)) < 1e-8
