"""Air drag and wind: the strip's spin decays as the closed form says, the wind reaches the
plant (and only the plant), the gusts are seeded and have the asked statistics.

The power balance with drag and wind is in test_energy.py; MultibodyPlant applies the same
forces in test_cross_check_mbp.py.
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from qpdrake import PayloadQuadsPlant, paper_rod_system
from qpdrake.model.presets import AIR_VISCOSITY, strip_drag
from qpdrake.model.wind import WindField, WindSettings
from qpdrake.scenario import load_scenario
from qpdrake.resolve import prepare


def test_strip_spin_decays_as_the_closed_form_says():
    """The paper's strip hanging at hover, spinning about its own axis (which the cables,
    attached on that axis, can neither drive nor brake): J w' = -(c1 + c2 |w|) w, whose
    solution is w(t) = c1 w0 e^(-t/tau) / (c1 + c2 w0 (1 - e^(-t/tau))), tau = J / c1.
    c1 is the slow-flow (Stokes) torque of a rotating flat ellipse, 2 pi mu (a^2 + b^2) L."""
    sysp = paper_rod_system()
    J = np.array(sysp.payload.inertia)[0, 0]
    drag = sysp.payload.drag
    c1, c2 = drag.rotational_linear[0], drag.rotational_quadratic[0]
    assert c1 == pytest.approx(2 * np.pi * AIR_VISCOSITY * (0.0075**2 + 0.0015**2) * 0.60)
    tau = J / c1
    assert 60 < tau < 240            # minutes, not seconds: air barely touches a thin strip
    plant = PayloadQuadsPlant(sysp, input_mode="thrust_vector")
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    st = plant.HoverState()
    w0 = 2.0                          # rad/s: fast enough for the quadratic term to matter
    assert c2 * w0 > 0.2 * c1
    st.Omega0 = np.array([w0, 0.0, 0.0])
    plant.SetState(context, st)
    plant.get_input_port().FixValue(context, plant.HoverInput())
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    for t in (0.5 * tau, tau, 2 * tau):
        simulator.AdvanceTo(t)
        got = plant.GetState(context)
        decay = np.exp(-t / tau)
        want = c1 * w0 * decay / (c1 + c2 * w0 * (1 - decay))
        assert got.Omega0[0] == pytest.approx(want, rel=1e-6)
        # Nothing else moved: the spin is decoupled from the cables.
        assert np.linalg.norm(got.v0) < 1e-9 and abs(got.Omega0[1]) + abs(got.Omega0[2]) < 1e-9


def test_strip_drag_has_the_shape_of_a_strip():
    """Broadside to its face the strip meets the most air, end-on the least; spinning about
    its long axis the least torque; everything scales as the formulas say."""
    d = strip_drag(0.6, 0.015, 0.003)
    assert d.quadratic[2] > d.quadratic[1] > d.quadratic[0] > 0
    assert d.rotational_quadratic[1] > d.rotational_quadratic[2] > d.rotational_quadratic[0]
    # Twice as wide: the face's pressure drag doubles; the long-axis spin drag goes as w^4.
    wide = strip_drag(0.6, 0.030, 0.003)
    assert wide.quadratic[2] == pytest.approx(2 * d.quadratic[2])
    assert wide.rotational_quadratic[0] == pytest.approx(16 * d.rotational_quadratic[0])


def test_gusts_are_seeded_and_have_the_asked_statistics():
    settings = WindSettings(velocity=[1.0, -0.5, 0.0], gust_std=[0.8, 0.4, 0.1],
                            gust_bandwidth_hz=0.5, seed=3)
    t = np.arange(0.0, 2000.0, 0.05)
    a = np.array([WindField(settings).velocity(s) for s in t])
    b = np.array([WindField(settings).velocity(s) for s in t])
    np.testing.assert_array_equal(a, b)              # same seed, same gusts
    other = WindSettings(**{**settings.__dict__, "seed": 4})
    assert np.max(np.abs(WindField(other).velocity(7.0) - a[140])) > 1e-3
    # 2000 s of gusts below 0.5 Hz hold some 6000 independent samples: the mean's standard
    # error is ~1 % of the spread and the spread's ~1 % of itself (measured off by 6e-4 m/s
    # and 0.19 %); the bounds are 5 of those.
    np.testing.assert_array_less(np.abs(a.mean(axis=0) - settings.velocity),
                                 0.05 * np.asarray(settings.gust_std))     # per axis
    np.testing.assert_allclose(a.std(axis=0), settings.gust_std, rtol=0.05)
    # Gusts, not noise: white noise of that spread would change by sqrt(2) std between
    # samples; gusts below 0.5 Hz change by far less in 0.05 s.
    assert np.std(np.diff(a[:, 0])) < 0.4 * settings.gust_std[0]
    assert WindSettings().is_still() and not settings.is_still()


@pytest.mark.parametrize("field, value, named", [
    ("velocity", [1.0, 2.0], "truth.wind.velocity"),
    ("gust_std", [0.0, -1.0, 0.0], "truth.wind.gust_std"),
    ("gust_bandwidth_hz", 0.0, "truth.wind.gust_bandwidth_hz"),
])
def test_bad_wind_fields_are_named(field, value, named):
    text = f"{{truth: {{wind: {{{field}: {value}}}}}}}"
    with pytest.raises(ValueError, match=named.replace(".", r"\.")):
        load_scenario(scenario_name="two_quad_rod_airborne", scenario_text=text)


def _cable_tilt_y(flight_states, layout, n, tensions=None):
    """Mean over the samples of the cables' lean towards +y (rad), from the true state; with
    ``tensions`` (samples x n, N), the lean of the cables' resultant pull on the payload."""
    q = flight_states[:, layout["q"]].reshape(len(flight_states), n, 3)
    if tensions is None:
        return np.mean(np.arctan2(q[:, :, 1], -q[:, :, 2]))
    pull = np.einsum("ki,kij->kj", tensions, q)
    return np.mean(np.arctan2(pull[:, 1], -pull[:, 2]))


@pytest.mark.parametrize("engine", ["compiled", "drake"])
def test_steady_wind_leans_the_cables_by_the_payloads_drag(engine):
    """A steady 1.5 m/s side wind on the hovering rod: once still, the cables carry the
    payload's weight and its drag, so their resultant pull leans downwind by
    atan(F_drag / m0 g), with F_drag = (c_lin + c_quad w) w from the payload's own
    coefficients (each cable's own lean depends on how the gains share the load). The
    design, and so the gains, are the same as in still air."""
    from qpdrake.flight import build_diagram, fly
    wind = 1.5
    text = (f"{{simulation: {{duration: 25.0, engine: {engine}}}, pilot: {{waypoints: []}}, "
            f"truth: {{wind: {{velocity: [0.0, {wind}, 0.0]}}}}}}")
    scenario = load_scenario(scenario_name="two_quad_rod_airborne", scenario_text=text)
    still = load_scenario(scenario_name="two_quad_rod_airborne",
                          scenario_text=text.replace(f"{wind}, 0.0]", "0.0, 0.0]"))
    flight = build_diagram(prepare(scenario))
    assert flight.gains == build_diagram(prepare(still)).gains
    flight, logs, info = fly(scenario, flight=flight, progress=False)
    assert not info["crashed"], info
    t, X = logs["true_state"]
    late = X[t > 20.0]
    layout, p = flight.layout, scenario.system.build()
    c = np.array(p.payload.drag.vector()).reshape(4, 3)
    # The payload's drag by the law, per body axis, on its true attitude (the gains let the
    # strip turn a little in the wind, which changes what it shows the air).
    air = np.array([0.0, -wind, 0.0])                   # the air's velocity past the payload
    force = []
    for x in late:
        R0 = layout.unpack(x).R0
        b = R0.T @ air
        force.append(R0 @ (-(c[0] + c[1] * np.abs(b)) * b))
    force = np.mean(force, axis=0)
    want = np.arctan2(force[1], p.payload.mass * p.gravity - force[2])
    assert np.degrees(want) > 0.5                       # a lean worth measuring (1.11 deg)
    nominal = (c[0, 1] + c[1, 1] * wind) * wind          # the strip square to the wind
    assert force[1] == pytest.approx(nominal, rel=0.2)
    t_tension, tension = logs["tension"]
    assert len(t_tension) == len(t)
    assert _cable_tilt_y(late, layout, 2, tension[t > 20.0]) == pytest.approx(want, rel=1e-4)   # measured 1.1e-6
