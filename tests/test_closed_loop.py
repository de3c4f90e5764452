"""The loop that flies (quad attitudes, onboard PIDs, thrust map, PAC/CAC, pilot) at hover."""

import dataclasses

import numpy as np
import pytest

from qpdrake.control.loop import build_closed_loop
from qpdrake.design.analysis import analyze_scenario, gains_for
from qpdrake.design.full_loop import linearize_closed_loop
from qpdrake.design.loop_design import error_gain, loop_model
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.resolve import prepare


@pytest.fixture(scope="module")
def reports():
    out = {}
    for name in ["two_quad_rod", "three_quad_triangle", "two_quad_rod_uncontrolled"]:
        setup = prepare(load_scenario(DEFAULT_SCENARIO_FILE, name))
        out[name] = analyze_scenario(setup, margin=0.1), setup.gains
    return out


@pytest.mark.parametrize("name", ["two_quad_rod", "three_quad_triangle"])
def test_full_closed_loop_is_verified(reports, name):
    report, _ = reports[name]
    assert report["verified"] and report["failing_modes"] == []
    assert report["spectral_abscissa"] < -0.1
    assert report["tangent_invariance_error"] < 1e-9
    everything = np.array(report["closed_loop_eigenvalues"])
    # Every eigenvalue not in the controllable part is a named uncontrollable one.
    excluded = len(everything) - len(report["closed_loop_controllable_eigenvalues"])
    named = sum(len(m["eigenvalues"]) for m in report["uncontrollable_modes"])
    assert excluded == named == (2 if name == "two_quad_rod" else 0)
    if named:
        # The rod's spin about its own axis: its angle is neutral (eigenvalue 0) and its
        # rate decays only through the air, at -c_rot / J_xx (the strip's slow-flow drag).
        params = load_scenario(DEFAULT_SCENARIO_FILE, name).system.build()
        decay = -params.payload.drag.rotational_linear[0] / np.array(params.payload.inertia)[0, 0]
        ev = np.sort(np.array(report["full_loop_uncontrollable_eigenvalues"])[:, 0])
        np.testing.assert_allclose(ev, [decay, 0.0], atol=1e-6)
        assert np.all(np.abs(np.array(report["full_loop_uncontrollable_eigenvalues"])[:, 1])
                      < 1e-9)


def test_paper_negative_case_is_not_asymptotically_stable(reports):
    """PAC/CAC off: followers hold hover thrust and level attitude; the loop does not settle."""
    report, _ = reports["two_quad_rod_uncontrolled"]
    assert not report["verified"]
    assert report["spectral_abscissa"] > -1e-6
    failing = report["failing_modes"]
    # Which modes fail: the payload's pitch and yaw are left without any restoring
    # action (eigenvalues at zero).
    at_zero = [m for m in failing if abs(m["eigenvalue"][0]) < 1e-6 and abs(m["eigenvalue"][1]) < 1e-6]
    assert any({"eta0.y", "eta0.z"} & set(m["main_coordinates"]) for m in at_zero)
    # ... and a swing near 8 rad/s is damped by the air alone (damping ratio < 2 %).
    ev = np.array(report["closed_loop_eigenvalues"])
    swing = ev[(ev[:, 1] > 5.0) & (ev[:, 1] < 10.0)]
    assert np.any(-swing[:, 0] / np.hypot(*swing.T) < 0.02), swing


def test_loop_model_matches_drake_linearization():
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle")
    params = scenario.system.build()
    gains, _ = gains_for(dataclasses.replace(
        scenario, gain_design=dataclasses.replace(scenario.gain_design,
                                                  refine_on_full_loop=False)), params)
    A_drake, _ = linearize_closed_loop(build_closed_loop(scenario, params, gains), scenario.target)
    A_model = loop_model(scenario, params).A(error_gain(gains, params.n))
    assert np.max(np.abs(A_drake - A_model)) < 1e-9 * np.max(np.abs(A_drake))


def test_design_model_gains_alone_destabilise_the_attitude_loop():
    """Why the gains are refined on the full loop: without it, a follower's roll goes unstable."""
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod",
                             "{gain_design: {refine_on_full_loop: false}}")
    report = analyze_scenario(prepare(scenario))
    assert not report["verified"]
    worst = report["failing_modes"][0]
    assert worst["eigenvalue"][1] > 10          # fast: the attitude loop's band
    assert any(k.startswith("zeta[1]") for k in worst["main_coordinates"])


def _nonlinear_vs_linear(eps, duration=3.0):
    import scipy.linalg
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
    from qpdrake.design.full_loop import full_tangent
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod")
    params = scenario.system.build()
    gains, _ = gains_for(scenario, params)
    loop = build_closed_loop(scenario, params, gains)
    A, _ = linearize_closed_loop(loop, scenario.target)
    T, S = full_tangent(loop.diagram, loop.plant)
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    plant = loop.plant
    pc = plant.GetMyMutableContextFromRoot(context)
    plant.SetState(pc, plant.HoverState(x0=scenario.target))
    x_hover = context.get_continuous_state_vector().CopyToVector()
    # A real (nonlinear) perturbation: follower cable tilted, payload yawed.
    st = plant.HoverState(x0=scenario.target)
    c, s = np.cos(eps), np.sin(eps)
    st.q[1] = [0.0, s, -c]
    st.R0 = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    plant.SetState(pc, st)
    dz0 = S @ (context.get_continuous_state_vector().CopyToVector() - x_hover)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.01)
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    errors = []
    for t in np.linspace(0.5, duration, 6):
        simulator.AdvanceTo(t)
        dz = S @ (context.get_continuous_state_vector().CopyToVector() - x_hover)
        errors.append(np.linalg.norm(dz - scipy.linalg.expm(A * t) @ dz0))
    return max(errors) / np.linalg.norm(dz0)


def test_simulated_loop_agrees_with_the_linear_loop():
    """Relative trajectory error is small and shrinks in proportion to the perturbation.

    The error is second order, so relative to the perturbation it halves when the
    perturbation halves (measured: 8.74 x eps at both sizes, 0.0087 relative at 1e-3:
    the follower's stiff attitude loop reaches its tilt and moment clamps quickly).
    """
    big, small = _nonlinear_vs_linear(0.001), _nonlinear_vs_linear(0.0005)
    assert big < 0.15, big
    assert abs(small / big - 0.5) < 0.02, (small, big)          # measured 0.49993
