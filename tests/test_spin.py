"""Errors that ignore what the cables cannot control: the rod's spin about its own axis.

The paper's follower error e_R0 = 1/2 (R0 - R0^T)^vee includes the rod's spin, which no
cable can restore, so a spin left after a flight drove the follower's thrust and, near 60
degrees, the loop diverged. The spin-invariant errors (control/ground_kernel.py,
follower_errors with the axis the controllability analysis finds) leave it out.
"""

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RotationMatrix
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import Linearize

from qpdrake.control.follower import make_follower_controller
from qpdrake.control.loop import build_closed_loop
from qpdrake.design.analysis import gains_for, uncontrollable_spin_axis
from qpdrake.design.controllability import collinear_spin_axis
from qpdrake.flight import fly
from qpdrake.scenario import load_scenario
from qpdrake import PayloadQuadsPlant
from qpdrake.resolve import resolve


def _rod(errors="spin_invariant", text=""):
    scenario = load_scenario(scenario_name="two_quad_rod_airborne",
                             scenario_text=f"{{follower_errors: {errors}{text}}}")
    params = scenario.system.build()
    gains, _ = gains_for(scenario, params)
    return scenario, params, gains


def _spun_hover(params, roll, spin_rate=0.0):
    """The rod at hover turned by ``roll`` (rad) about its own axis (body x), turning at
    spin_rate (rad/s): every such state is hover as far as the cables can tell."""
    plant = PayloadQuadsPlant(params)
    st = plant.HoverState()
    st.R0 = RotationMatrix.MakeXRotation(roll).matrix()
    st.Omega0 = np.array([spin_rate, 0.0, 0.0])
    return plant, st


def test_the_axis_comes_from_the_controllability_analysis():
    """The design's Kalman decomposition names the rod's long axis; the triangle has none."""
    _, params, gains = _rod()
    axis = uncontrollable_spin_axis(params)
    np.testing.assert_allclose(axis, collinear_spin_axis(params.arrays()["rho"]), atol=1e-9)
    np.testing.assert_allclose(gains.invariant_axis, [1.0, 0.0, 0.0], atol=1e-9)
    triangle = load_scenario(scenario_name="three_quad_triangle_airborne")
    assert not np.any(gains_for(triangle, triangle.system.build())[0].invariant_axis)
    # The paper's errors are still there when asked for.
    assert not np.any(_rod("plain")[2].invariant_axis)


def _twisted(st, alpha, spin=0.0):
    """st with the rod turned by alpha (rad) more about its own axis (body x), the world
    angular velocity kept, plus a spin rate ``spin`` (rad/s) about that axis."""
    import copy
    out = copy.deepcopy(st)
    Rx = RotationMatrix.MakeXRotation(alpha).matrix()
    out.R0 = st.R0 @ Rx
    out.Omega0 = Rx.T @ st.Omega0 + np.array([spin, 0.0, 0.0])
    return out


def test_the_followers_commands_do_not_feel_the_spin():
    """At random flying states (tilted, swinging, turning), d(commands)/d(spin angle) and
    d(commands)/d(spin rate) are zero with the spin-invariant errors (AutoDiff through the
    law that flies): the uncontrollable mode feeds no input, anywhere. The plain errors'
    are not zero, while every other direction (a pitch of the rod) reaches both."""
    from helpers import random_state
    rng = np.random.default_rng(8)
    for errors in ("spin_invariant", "plain"):
        scenario, params, gains = _rod(errors)
        law = make_follower_controller(params, gains, scenario.thrust_map).ToAutoDiffXd()
        layout = PayloadQuadsPlant(params).layout
        worst, felt = 0.0, np.inf
        for trial in range(8):
            st = random_state(rng, 2, max_cable_angle_deg=20, max_payload_angle=0.6,
                              rate_scale=0.5)
            x = layout.pack(st)
            h = 1e-7
            d_angle = (layout.pack(_twisted(st, h)) - x) / h
            d_rate = (layout.pack(_twisted(st, 0.0, spin=h)) - x) / h
            d_pitch = (layout.pack(_pitched(st, h)) - x) / h
            context = law.CreateDefaultContext()
            law.get_input_port().FixValue(context, InitializeAutoDiff(
                x, np.stack([d_angle, d_rate, d_pitch], axis=1)).ravel())
            J = ExtractGradient(law.get_output_port().Eval(context))
            scale = np.max(np.abs(J[:, 2]))
            felt = min(felt, scale)
            worst = max(worst, np.max(np.abs(J[:, :2])) / scale)
        assert felt > 1e-2                                  # pitch is felt
        if errors == "spin_invariant":
            assert worst < 1e-6, worst                      # finite-difference directions
        else:
            assert worst > 1e-2, worst


def _pitched(st, beta):
    """st with the rod pitched by beta (rad) about its body y axis."""
    import copy
    out = copy.deepcopy(st)
    out.R0 = st.R0 @ RotationMatrix.MakeYRotation(beta).matrix()
    return out


def _eigenvalues_at(scenario, params, gains, roll):
    """Eigenvalues of the whole closed loop (plant, PIDs, pilot model, followers) linearized
    by Drake about the hover with the rod spun by ``roll`` about its axis."""
    loop = build_closed_loop(scenario, params, gains)
    context = loop.diagram.CreateDefaultContext()
    plant, st = _spun_hover(params, roll)
    st.x0 = np.asarray(scenario.target, float)
    loop.plant.SetState(loop.plant.GetMyMutableContextFromRoot(context), st)
    lin = Linearize(loop.diagram, context, input_port_index=InputPortSelection.kNoInput,
                    output_port_index=OutputPortSelection.kNoOutput)
    return np.linalg.eigvals(lin.A())


def test_the_closed_loop_stays_hurwitz_however_far_the_rod_has_spun():
    """Linearized about hover with the rod spun by 0..180 deg: with the spin-invariant
    errors every mode but the spin's own pair (its angle, neutral, and its rate, which the
    air alone damps) decays faster than e^(-0.1 t), with the level hover's eigenvalues to
    0.1 %; with the plain errors the loop is unstable by 90 deg (60 deg with
    the single-model gains). (The stored
    quaternion's and cable vectors' normal directions decay at the stabilisation rate.)"""
    scenario, params, gains = _rod()
    level = np.sort_complex(_eigenvalues_at(scenario, params, gains, 0.0))
    for roll_deg in (0.0, 60.0, 120.0, 180.0):
        ev = np.sort_complex(_eigenvalues_at(scenario, params, gains, np.radians(roll_deg)))
        # Only physics moves them: the strip's inertia (J_yy != J_zz) and drag turn with it.
        np.testing.assert_allclose(ev, level, rtol=1e-3, atol=1e-6)
        slow = np.sort(ev[ev.real > -0.05].real)
        # The spin's pair: its angle (0: neutral) and its rate, which only the air damps, at
        # -c_rot / J_xx (the strip's slow-flow torque; measured 0.0084823 1/s, the closed form
        # to 1e-4 relative).
        decay = params.payload.drag.rotational_linear[0] / np.array(params.payload.inertia)[0, 0]
        assert len(slow) == 2 and abs(slow[1]) < 1e-9, slow
        assert slow[0] == pytest.approx(-decay, rel=1e-3), (slow, decay)
        assert np.max(ev[ev.real <= -0.05].real) < -0.1
    plain = _rod("plain")
    ev = _eigenvalues_at(*plain, np.radians(90.0))
    assert np.max(ev.real) > 0.1, np.max(ev.real)


def _roll_rate(logs, layout):
    t, X = logs["true_state"]
    return t, X[:, layout["Omega0"].start]


def _square_then_spinning_hover(errors, drag_scale, hover_s, spin_deg_s=0.6):
    """The paper's square, then ``hover_s`` of hover from where it ended with the rod's spin
    about its axis set to spin_deg_s (the rate the issue saw after a square). The spin is set
    after the square because the square's gyroscopic coupling (the strip's J_yy - J_zz is as
    large as its J_xx) changes any spin it starts with, differently for different gains.
    The hover restarts the controllers' own state (PID integrals) from zero.
    Returns (flight, logs, info) of the hover, the params, and the spin the hover starts
    with, rad/s: spin_deg_s on top of what the square left. That residue is the neutral
    spin mode's: it keeps whatever the square's last seconds gave it, 5e-6 rad/s on one
    machine and 2.7e-4 rad/s on another from the same code and packages (the rounding of
    another CPU, integrated over the square), so the checks judge the rate given, not
    spin_deg_s alone."""
    text = f", truth: {{drag_scale: {drag_scale}}}"
    scenario, params, gains = _rod(errors, text=text)
    flight, logs, info = fly(resolve(scenario, gains=gains), progress=False)
    assert not info["crashed"], info["crash_reason"]
    st = flight.layout.unpack(logs["true_state"][1][-1])
    st.Omega0 = st.Omega0 + np.array([np.radians(spin_deg_s), 0.0, 0.0])
    hover, params, gains = _rod(errors, text=text + f", pilot: {{waypoints: []}}, "
                                f"simulation: {{duration: {hover_s}}}")
    np.testing.assert_allclose(hover.target, scenario.pilot.waypoints[-1].position)
    return fly(resolve(hover, gains=gains), initial_state=st, progress=False), params, \
        float(st.Omega0[0])


@pytest.mark.parametrize("drag_scale", [0.0, 1.0])
def test_rod_hovers_ten_minutes_after_its_square_spinning(drag_scale):
    """The 32 s square, then 568 s of hover with the rod spinning at 0.6 deg/s about its
    axis: it never crashes. In a vacuum the spin goes on unchanged and turns the rod far past
    the 60 deg that used to lose it; in air it decays as the closed form says,
    W(t) = W(0) e^(-t/tau), tau = J_xx / c_rot (the quadratic term is negligible at these
    rates), judged from 10 s into the hover (the restart's transient)."""
    (flight, logs, info), params, spin = _square_then_spinning_hover("spin_invariant",
                                                                     drag_scale, 568.0)
    assert not info["crashed"], info["crash_reason"]
    assert info["duration_s"] == pytest.approx(568.0)
    t, rate = _roll_rate(logs, flight.layout)
    start, end = np.searchsorted(t, 10.0), len(t) - 1
    w10 = rate[start]
    turned = np.trapezoid(rate, t)
    print(f"drag x{drag_scale}: spin given {np.degrees(spin):.4f} deg/s, "
          f"{np.degrees(w10):.4f} deg/s at 10 s, {np.degrees(rate[end]):.4f} deg/s at "
          f"{t[end]:.0f} s, turned {np.degrees(turned):.2f} deg")
    assert abs(spin - np.radians(0.6)) < 0.05 * np.radians(0.6)
    if drag_scale == 0.0:
        # Nothing acts on the spin: it keeps the rate it was given (measured 0.6003 deg/s at
        # 10 s, the same to 5e-10 at the end) and turns the rod by rate x time (340.97 deg
        # against 0.6 deg/s x 568 s = 340.8).
        assert w10 == pytest.approx(spin, rel=0.01), np.degrees(w10)
        assert rate[end] == pytest.approx(w10, rel=1e-6)
        assert turned == pytest.approx(spin * 568.0, rel=0.01), np.degrees(turned)
    else:
        # The air's own decay from the 0.6 deg/s it was given (0.551 deg/s at 10 s by the
        # closed form; measured 0.530 after the restart's transient), then the closed form
        # from there (measured within 0.26 %).
        tau = np.array(params.payload.inertia)[0, 0] / params.payload.drag.rotational_linear[0]
        assert w10 == pytest.approx(spin * np.exp(-10.0 / tau), rel=0.1), np.degrees(w10)
        for k in (np.searchsorted(t, 200.0), end):
            assert rate[k] == pytest.approx(w10 * np.exp(-(t[k] - t[start]) / tau), rel=0.01)


def test_plain_errors_lose_the_spinning_rod():
    """The same ten minutes on the paper's plain errors, in a vacuum: once the spin has
    turned the rod far enough, it reaches the follower and the loop diverges: the issue's
    crash was 'cable slack'; the crash rules (model/crash.py) now end it a moment before,
    when the diverging follower comes down onto its own cable's attachment."""
    (flight, logs, info), _, _ = _square_then_spinning_hover("plain", 0.0, 568.0)
    reason = info["crash_reason"] or ""
    assert info["crashed"] and ("slack" in reason or "its cable is in its rotors" in reason), info
