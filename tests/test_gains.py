"""Controllability, PAC/CAC structure, the structured LQR design, and its Hurwitz checks."""

import numpy as np
import pytest

from helpers import hoverable_asymmetric_system
from qpdrake import make_system, paper_rod_system, paper_triangle_system, regular_polygon_payload
from qpdrake.design.controllability import controllable_subspace, kalman_decomposition
from qpdrake.control.gains import FollowerGains, LeaderModel
from qpdrake.design.gains import (_cost_and_grad, baseline_follower_gains, design_closed_loop,
                                  design_follower_gains, follower_matrix, follower_pattern,
                                  gains_from_matrix, leader_gain, leader_step_response)
from qpdrake.design.linearize import analytic_design_model


def test_rod_spin_is_the_only_uncontrollable_mode():
    sysp = paper_rod_system()
    dm = analytic_design_model(sysp)
    dec = kalman_decomposition(dm.A0, dm.B0, dm.names, sysp.arrays()["rho"])
    assert dec.num_uncontrollable == 2
    (mode,) = dec.modes
    assert set(mode.coordinates) == {"eta0.x", "eta0.x'"}
    # The spin's angle is neutral; its rate decays through the air alone, at -c_rot / J_xx.
    decay = -sysp.payload.drag.rotational_linear[0] / np.array(sysp.payload.inertia)[0, 0]
    np.testing.assert_allclose(sorted(e[0] for e in mode.eigenvalues), [decay, 0.0], atol=1e-9)
    assert np.allclose([e[1] for e in mode.eigenvalues], 0.0)
    assert "collinear attachment points" in mode.reason
    # The Popov-Belevitch-Hautus test agrees, independently of the staircase: [A - lambda I,
    # B] loses rank exactly at the two uncontrollable eigenvalues, and only there. (The
    # Krylov matrix [B, AB, ...] is too ill-conditioned here, singular values down to 1e-18
    # of the largest, for its rank to say anything.)
    nz = dm.A0.shape[0]
    for lam in [e[0] for e in mode.eigenvalues]:
        sv = np.linalg.svd(np.hstack([dm.A0 - lam * np.identity(nz), dm.B0]), compute_uv=False)
        assert sv[-1] < 1e-12 * sv[0] and sv[-2] > 1e-6 * sv[0], sv[-3:]
    for lam in np.linalg.eigvals(dm.A0)[:6]:
        if min(abs(lam - e[0]) for e in mode.eigenvalues) > 1e-3:
            sv = np.linalg.svd(np.hstack([dm.A0 - lam * np.identity(nz), dm.B0]),
                               compute_uv=False)
            assert sv[-1] > 1e-6 * sv[0]


@pytest.mark.parametrize("n", [3, 4, 6, 8, 16])
def test_polygons_are_controllable(n):
    sysp = make_system(regular_polygon_payload(n, 0.05, 0.3 if n < 8 else 0.12))
    dm = analytic_design_model(sysp)
    assert controllable_subspace(dm.A0, dm.B0).shape[1] == dm.A0.shape[0]


def test_gradient_matches_finite_differences():
    sysp = paper_triangle_system()
    dm = analytic_design_model(sysp)
    Vc = np.identity(dm.A0.shape[0])
    Q = np.identity(dm.A0.shape[0])
    K_L = leader_gain(sysp, LeaderModel())
    A = dm.A0 - dm.B0[:, :3] @ K_L
    ctx = (Vc, A, dm.B0[:, 3:], Q, np.identity(6) * 100, np.identity(dm.A0.shape[0]))
    K = follower_matrix(baseline_follower_gains(sysp), 3)
    J, grad = _cost_and_grad(K, ctx)
    rng = np.random.default_rng(0)
    for _ in range(5):
        r, c = np.argwhere(follower_pattern(3))[rng.integers(np.sum(follower_pattern(3)))]
        h = 1e-6 * max(1.0, abs(K[r, c]))
        Kp, Km = K.copy(), K.copy()
        Kp[r, c] += h
        Km[r, c] -= h
        fd = (_cost_and_grad(Kp, ctx)[0] - _cost_and_grad(Km, ctx)[0]) / (2 * h)
        assert grad[r, c] == pytest.approx(fd, rel=1e-5, abs=1e-6 * abs(J))


def _design_systems():
    yield "rod", paper_rod_system()
    yield "triangle", paper_triangle_system()
    for n in range(4, 9):
        yield f"polygon{n}", make_system(regular_polygon_payload(n, 0.05, 0.3 if n < 7 else 0.2))
        yield f"asymmetric{n}", hoverable_asymmetric_system(n, seed=100 + n)


DESIGNS = dict(_design_systems())


@pytest.mark.parametrize("name", list(DESIGNS))
def test_design_model_is_hurwitz_on_the_stabilizable_subspace(name):
    sysp = DESIGNS[name]
    leader = LeaderModel()
    result = design_follower_gains(sysp, leader)
    K = follower_matrix(result.gains, sysp.n)
    assert np.all(K[~follower_pattern(sysp.n)] == 0)      # the paper's PAC/CAC pattern
    A_cl, dec, dm = design_closed_loop(sysp, leader, result.gains)
    ev = np.linalg.eigvals(dec.restrict(A_cl))
    assert np.max(ev.real) < -0.2, np.max(ev.real)
    # The excluded part is exactly the named uncontrollable modes (none off the rod).
    assert dec.num_uncontrollable == (2 if name == "rod" else 0)
    if dec.num_uncontrollable:
        # Feedback does not move them: the open loop's (spin angle 0, rate -c_rot / J_xx).
        open_loop = np.sort(np.linalg.eigvals(dec.uncontrollable_block(dm.A0)).real)
        closed = np.sort(np.linalg.eigvals(dec.uncontrollable_block(A_cl)).real)
        np.testing.assert_allclose(closed, open_loop, atol=1e-9)
        assert np.all(np.abs(closed) < 0.01)


@pytest.mark.parametrize("make", [paper_rod_system, paper_triangle_system])
def test_design_beats_the_hand_tuned_baseline(make):
    sysp = make()
    leader = LeaderModel()
    base = baseline_follower_gains(sysp)
    designed = design_follower_gains(sysp, leader).gains
    decay = {}
    for label, g in [("base", base), ("designed", designed)]:
        A_cl, dec, _ = design_closed_loop(sysp, leader, g)
        decay[label] = -np.max(np.linalg.eigvals(dec.restrict(A_cl)).real)
    assert decay["base"] > 0                        # the baseline is a fair, stable one
    assert decay["designed"] > 2 * decay["base"], decay
    _, _, peak_base = leader_step_response(sysp, leader, base)
    _, _, peak_designed = leader_step_response(sysp, leader, designed)
    assert np.max(peak_designed[1:]) < 0.9 * np.max(peak_base[1:]), (peak_base, peak_designed)
    assert np.max(peak_designed) <= np.max(peak_base)


def test_payload_position_leader_is_non_collocated():
    """PD on the payload position through the leader alone drives the leader's cable unstable."""
    sysp = paper_rod_system()
    leader = LeaderModel(feedback="payload_position")
    zero = gains_from_matrix(np.zeros((3, 20)), 2)
    A_cl, dec, dm = design_closed_loop(sysp, leader, zero)
    ev, V = np.linalg.eig(dec.restrict(A_cl))
    j = np.argmax(ev.real)
    assert ev[j].real > 0.3
    weights = np.abs(dec.Vc @ V[:, j]) ** 2
    assert dm.names[np.argmax(weights)].startswith("s[0]")   # the leader's own cable
    # Structured LQR can still stabilise it from the followers' side.
    assert design_follower_gains(sysp, leader).spectral_abscissa < -0.2
