"""The fast full-loop refinement (refine_structured_lqr) gives the plain iteration's result.

Results only, never times: the times and their targets are benchmarks/bench_design.py's.
The systems are the benchmark's (paper triangle at n = 3, an 8-gon of PlutoX quads).
"""

import numpy as np
import pytest
import scipy.linalg

from qpdrake.control.follower import error_gain
from qpdrake.control.loop import build_closed_loop
from qpdrake.design.full_loop import linearize_closed_loop, linearize_vehicles
from qpdrake.design.gains import _cost_and_grad, design_follower_gains
from qpdrake.design.loop_design import (_FlagLoop, _lyapunov_tri, design_on_full_loop,
                                        refine_structured_lqr, refinement_problem)
from qpdrake.scenario import Scenario, SystemSpec

# The plain iteration (gains.structured_lqr, what the refinement ran before) on the n = 8
# problem below, measured (benchmarks/bench_design.py --plain --sizes 8 repeats it): cost
# 83076.1 to 83083.6 over three runs (BLAS threading and rounding move the last digits),
# 104 s on a quiet machine to 655 s on a loaded one, far too slow to repeat here.
PLAIN_COST_N8 = 83083.59
PLAIN_DECAY_RATE_N8 = 0.213612030


def _scenario(n):
    """The benchmark's scenario for n = 3 or a regular n-gon (circumradius 0.3 m)."""
    if n == 3:
        return Scenario(system=SystemSpec(preset="paper_triangle"))
    # In a vacuum: the problem the stored plain result (above) was measured on.
    return Scenario(system=SystemSpec(preset="regular_polygon", polygon_sides=n, polygon_mass=0.05,
                                      polygon_side=0.6 * np.sin(np.pi / n), air_drag=False))


def _designed(n):
    """(scenario, params, design-model gains) for the benchmark system with n quads."""
    scenario = _scenario(n)
    params = scenario.system.build()
    return scenario, params, design_follower_gains(params, scenario.leader,
                                                   scenario.gain_design).gains


@pytest.fixture(scope="module")
def triangle():
    """The paper's triangle with its design-model gains (n = 3)."""
    return _designed(3)


@pytest.fixture(scope="module")
def octagon():
    """The 8-gon, its design-model gains, and the refined gains with their report."""
    scenario, params, start = _designed(8)
    gains, report = design_on_full_loop(scenario, start, params)
    return scenario, params, start, gains, report


@pytest.mark.parametrize("transpose", [True, False])
def test_blocked_lyapunov_solver_matches_scipy(transpose):
    """_lyapunov_tri against scipy's Bartels-Stewart, through several halvings."""
    rng = np.random.default_rng(3)
    N = 150                     # more than two levels of halving, with 2x2 blocks
    A = rng.standard_normal((N, N)) / np.sqrt(N) - 1.5 * np.identity(N)
    T, U = scipy.linalg.schur(A, output="real")
    assert np.count_nonzero(np.diag(T, -1)) > 10
    F = rng.standard_normal((N, N))
    F = F + F.T
    X = _lyapunov_tri(T, F, transpose)
    expected = scipy.linalg.solve_continuous_lyapunov(T.T if transpose else T, F)
    assert np.max(np.abs(X - expected)) < 1e-10 * np.max(np.abs(expected))
    assert np.max(np.abs(X - X.T)) < 1e-12 * np.max(np.abs(X))


def test_flag_loop_is_the_same_cost_and_finds_the_fixed_modes(triangle):
    """_FlagLoop's cost and gradient are _cost_and_grad's; its fixed modes never move."""
    scenario, params, start = triangle
    A, B, C, Q, R, mask, starts = refinement_problem(scenario, start, params)
    N = A.shape[0]
    loop = _FlagLoop(A, B, C, Q, R, np.identity(N))
    assert 0 < loop.dims[1] < N                 # something was split off
    K = np.where(mask, starts[-1][1], 0.0)
    sigma = np.max(np.linalg.eigvals(A - B @ K @ C).real) + 0.3
    J, grad, _ = loop(K, sigma)
    J_plain, grad_plain = _cost_and_grad(K, (C, A - sigma * np.identity(N), B, Q, R, np.identity(N)))
    assert J == pytest.approx(J_plain, rel=1e-7)
    assert np.max(np.abs(grad - grad_plain)) < 1e-6 * np.max(np.abs(grad_plain))
    # The split-off modes are in the spectrum whatever the gain: here K and no gain at all.
    fixed = np.concatenate([np.linalg.eigvals(T) for T in loop.T_fixed.values()])
    for gain in (K, np.zeros_like(K)):
        spectrum = np.linalg.eigvals(A - B @ gain @ C)
        assert all(np.min(np.abs(spectrum - e)) < 1e-5 * max(1.0, abs(e)) for e in fixed)
    assert loop.fixed_abscissa == pytest.approx(np.max(fixed.real))


def test_refinement_is_at_least_as_good_as_the_plain_one(triangle):
    """Computed here both ways: the same decay rate, a cost no more than 1 % higher."""
    scenario, params, start = triangle
    _, plain = design_on_full_loop(scenario, start, params, plain=True)
    _, fast = design_on_full_loop(scenario, start, params)
    assert fast["decay_rate"] == pytest.approx(plain["decay_rate"], abs=1e-9)
    assert fast["full_loop_spectral_abscissa"] < -fast["decay_rate"]
    # Measured: 29374 against 30780 (the plain iteration stops at its cap further away).
    assert fast["cost"] <= 1.01 * plain["cost"], (fast["cost"], plain["cost"])


def test_octagon_refinement_is_verified_on_the_real_loop(octagon):
    """Drake's linearization of the nonlinear loop, minus the named uncontrollable modes."""
    scenario, params, _, gains, report = octagon
    A, _ = linearize_closed_loop(build_closed_loop(scenario, params, gains), scenario.target)
    dec = linearize_vehicles(params, scenario.target).decomposition
    abscissa = float(np.max(np.linalg.eigvals(dec.restrict(A)).real))
    # Verified with analyze_scenario's margin, and the guaranteed decay holds there too.
    assert abscissa < -0.1
    assert abscissa < -report["decay_rate"]
    assert report["full_loop_spectral_abscissa"] < -report["decay_rate"]


def test_octagon_refinement_matches_the_plain_result(octagon):
    """The plain iteration's decay rate, a cost at most 1 % above its, and the cost is true."""
    scenario, params, start, gains, report = octagon
    assert report["decay_rate"] == pytest.approx(PLAIN_DECAY_RATE_N8, abs=1e-6)
    # Measured: 82724, 0.4 % below the plain iteration's.
    assert report["cost"] <= 1.01 * PLAIN_COST_N8, report["cost"]
    # The reported cost is that of the gains returned, on the original matrices.
    A, B, C, Q, R, mask, _ = refinement_problem(scenario, start, params)
    N = A.shape[0]
    K = error_gain(gains, params.n)
    beta = report["decay_rate"]
    J, _ = _cost_and_grad(K, (C, A + beta * np.identity(N), B, Q, R, np.identity(N)))
    assert J == pytest.approx(report["cost"], rel=1e-9)


def test_octagon_refinement_stops_near_convergence(octagon):
    """Another full budget of iterations from the result gains less than 1 % of the cost."""
    scenario, params, start, gains, report = octagon
    A, B, C, Q, R, mask, _ = refinement_problem(scenario, start, params)
    settings = scenario.gain_design
    _, J, _, _, _, _, beta = refine_structured_lqr(
        A, B, C, Q, R, mask, [("refined", error_gain(gains, params.n))], settings.decay_rate,
        max_iterations=settings.refine_iterations)
    assert beta == pytest.approx(report["decay_rate"], abs=1e-9)
    assert report["cost"] * 0.99 <= J <= report["cost"] * (1 + 1e-9), (J, report["cost"])
