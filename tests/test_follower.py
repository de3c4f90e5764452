"""The followers' controller as Drake blocks: FollowerErrors -> PAC and CAC[j] MatrixGains ->
u_id = u_ie - PAC - CAC -> ThrustToAttitude, checked block by block and as a whole against
an independent computation from the state."""

import numpy as np
import pytest
from pydrake.systems.primitives import MatrixGain

from helpers import random_state
from qpdrake import PayloadQuadsPlant
from qpdrake.control.follower import ErrorLayout, error_gain, make_follower_controller
from qpdrake.control.gains import FollowerGains
from qpdrake.flight import build_diagram
from qpdrake.model.hover import hover_equilibrium
from qpdrake.model.linalg import vee
from qpdrake.resolve import resolve
from qpdrake.scenario import load_scenario


def _random_gains(rng, n, scale=1.0):
    """FollowerGains with every entry different (a swapped block or sign shows), N/rad and
    N s/rad of about ``scale``."""
    m = n - 1
    return FollowerGains(*[(scale * rng.normal(size=(m, 3, k))).tolist() for k in (3, 3, 2, 2)])


def _hexagon(rng):
    """The hexagon's flight Diagram (five followers) flown with random gains (the envelope,
    whose model needs gains that brake, left out)."""
    scenario = load_scenario(scenario_name="six_quad_hexagon",
                             scenario_text="{envelope: {enabled: false}}")
    setup = resolve(scenario)
    gains = _random_gains(rng, setup.n)
    return build_diagram(resolve(scenario, gains=gains)), gains


def _controller_in(flight):
    """The follower controller inside a flight Diagram, as the only user of its name."""
    (controller,) = [s for s in flight.diagram.GetSystems()
                     if s.get_name() == "follower_controller"]
    return controller


def _state(rng, params):
    """A random flying state, tilted and turning, in the plant layout."""
    st = random_state(rng, params.n, max_cable_angle_deg=10, max_payload_angle=0.15,
                      rate_scale=0.3)
    return PayloadQuadsPlant(params).layout.pack(st)


def test_the_flight_diagram_shows_pac_and_cac_blocks():
    """The flown Diagram holds PAC (3(n-1) x 6) and one CAC[j] (3 x 4) per follower, all
    MatrixGains, and the picture of it (outputs.write_diagram_picture's depth) names them."""
    flight, _ = _hexagon(np.random.default_rng(1))
    controller = _controller_in(flight)
    n = flight.params.n
    pac = controller.GetSubsystemByName("PAC")
    assert isinstance(pac, MatrixGain)
    assert (pac.get_output_port().size(), pac.get_input_port().size()) == (3 * (n - 1), 6)
    for j in range(n - 1):
        cac = controller.GetSubsystemByName(f"CAC[{j}]")
        assert isinstance(cac, MatrixGain)
        assert (cac.get_output_port().size(), cac.get_input_port().size()) == (3, 4)
    with pytest.raises(RuntimeError):
        controller.GetSubsystemByName(f"CAC[{n - 1}]")
    # Drake labels each block "<B>MatrixGain</B><BR/>" then "name=..." on a line of its own.
    lines = flight.diagram.GetGraphvizString(max_depth=2).splitlines()
    for name in ["PAC"] + [f"CAC[{j}]" for j in range(n - 1)]:
        k = lines.index(f"name={name}")
        assert lines[k - 1] == "<B>MatrixGain</B><BR/>", lines[k - 1]


def test_the_blocks_are_minus_k_err_on_their_errors():
    """On random states, PAC's output is -K_err[:, payload] e_payload and CAC[j]'s is
    -K_err[rows j, follower j] e_j; together (u_id - u_ie) they are -K_err e."""
    rng = np.random.default_rng(2)
    flight, gains = _hexagon(rng)
    controller = _controller_in(flight)
    params, n = flight.params, flight.params.n
    E, K = ErrorLayout(n), error_gain(gains, n)
    # The controller's own Context (its blocks' from it), fed the state directly.
    context = controller.CreateDefaultContext()
    errors = controller.GetSubsystemByName("errors")
    u_ie = hover_equilibrium(params, check_thrust_limits=False).thrust_vectors[1:].ravel()
    for _ in range(5):
        controller.GetInputPort("measured_state").FixValue(context, _state(rng, params))
        e = errors.get_output_port().Eval(controller.GetSubsystemContext(errors, context))
        assert np.all(np.abs(e) > 1e-6)          # every error felt, so a wrong column shows

        def out(name):
            block = controller.GetSubsystemByName(name)
            return block.get_output_port().Eval(controller.GetSubsystemContext(block, context))

        np.testing.assert_allclose(out("PAC"), -K[:, E.payload] @ e[E.payload], rtol=1e-14,
                                   atol=1e-15)
        for j in range(n - 1):
            np.testing.assert_allclose(out(f"CAC[{j}]"),
                                       -K[3 * j:3 * j + 3, E.follower(j)] @ e[E.follower(j)],
                                       rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(out("u_id") - u_ie, -K @ e, rtol=1e-12, atol=1e-14)


def _independent_commands(params, gains, x):
    """[roll_d, pitch_d, yaw_d, thrust_d] per follower straight from the paper: the plain
    errors from the state, u_id = u_ie - K_err e, then the small-angle map
    (pitch = u_x / f_ie, roll = -u_y / f_ie, thrust = u_z; yaw held at 0)."""
    n = params.n
    st = PayloadQuadsPlant(params).layout.unpack(x)
    per = []
    for i in range(1, n):
        q, w = st.q[i], st.omega[i]
        per += [q[1], -q[0], w[0], w[1]]         # C^T ((-e3) x q), C^T omega
    e = np.concatenate([0.5 * vee(st.R0 - st.R0.T), st.Omega0, per])
    hover = hover_equilibrium(params, check_thrust_limits=False)
    u = (hover.thrust_vectors[1:].ravel() - error_gain(gains, n) @ e).reshape(-1, 3)
    f = hover.thrusts[1:]
    return np.stack([-u[:, 1] / f, u[:, 0] / f, np.zeros(n - 1), u[:, 2]], axis=1).ravel()


@pytest.mark.parametrize("scenario_name", ["three_quad_triangle_airborne", "six_quad_hexagon"])
def test_the_controller_is_the_papers_law(scenario_name):
    """The whole controller (and its AutoDiffXd copy) against _independent_commands on random
    states small enough that no tilt or thrust limit acts; disabled, it holds hover thrust
    and level attitude whatever the state."""
    rng = np.random.default_rng(3)
    scenario = load_scenario(scenario_name=scenario_name)
    params = scenario.system.build()
    # Gains of 0.02 N/rad against hover thrusts of about 0.3 N: tilts within max_tilt.
    gains = _random_gains(rng, params.n, scale=0.02)
    controller = make_follower_controller(params, gains, "small_angle")
    off = make_follower_controller(params, gains, "small_angle", enabled=False)
    autodiff = controller.ToAutoDiffXd()
    hover = hover_equilibrium(params, check_thrust_limits=False)
    zero = np.zeros(params.n - 1)
    level = np.stack([zero, zero, zero, hover.thrusts[1:]], axis=1).ravel()
    for _ in range(5):
        x = _state(rng, params)
        expected = _independent_commands(params, gains, x)
        # Roll and pitch below 12 deg each: a tilt below max_tilt_deg (20), no clamp.
        assert np.max(np.abs(expected.reshape(-1, 4)[:, :2])) < np.radians(12)
        for system in (controller, autodiff):
            context = system.CreateDefaultContext()
            system.GetInputPort("measured_state").FixValue(context, x)
            got = np.array([v if isinstance(v, float) else v.value()
                            for v in system.GetOutputPort("commands").Eval(context)])
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)
        context = off.CreateDefaultContext()
        off.GetInputPort("measured_state").FixValue(context, x)
        np.testing.assert_array_equal(off.GetOutputPort("commands").Eval(context), level)
