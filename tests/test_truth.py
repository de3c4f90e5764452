"""Truth versus design (model/truth.py): the simulated world perturbed, the design kept."""

import numpy as np
import pytest

from qpdrake.flight import build_diagram, fly
from qpdrake.model.params import ParameterError
from qpdrake.model.truth import TruthSettings
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario
from qpdrake.resolve import prepare, resolve

ROD = "two_quad_rod_airborne"


def test_apply_perturbs_a_copy_and_nominal_is_exact():
    params = load_scenario(DEFAULT_SCENARIO_FILE, ROD).system.build()
    assert TruthSettings().apply(params) == params and TruthSettings().is_nominal()
    t = TruthSettings(payload_mass_scale=1.2, payload_inertia_scale=0.5,
                      payload_com_offset_m=[0.01, 0.0, 0.0],
                      attachment_offsets_m=[[0.0, 0.002, 0.0], [0.0, 0.0, 0.0]],
                      cable_length_scale=1.1, cable_length_scales=[1.0, 0.9],
                      quad_mass_scale=0.9, pid_gain_scale=2.0)
    w = t.apply(params)
    a, b = params.arrays(), w.arrays()
    assert b["m0"] == pytest.approx(1.2 * a["m0"])
    np.testing.assert_allclose(b["J0"], 0.5 * a["J0"])
    # seen from the true centre of mass, the attachment points move the other way
    np.testing.assert_allclose(b["rho"], a["rho"] - [0.01, 0, 0] + [[0, 0.002, 0], [0, 0, 0]])
    np.testing.assert_allclose(b["l"], a["l"] * 1.1 * np.array([1.0, 0.9]))
    np.testing.assert_allclose(b["m"], 0.9 * a["m"])
    assert w.quads[1].attitude_pid.kd[0] == pytest.approx(2 * params.quads[1].attitude_pid.kd[0])
    assert params.arrays()["m0"] == a["m0"]                      # the design is untouched
    assert not t.is_nominal()


def test_the_world_is_truth_and_the_controller_is_the_design():
    text = "{truth: {payload_mass_scale: 1.3}, simulation: {duration: 3.0}}"
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, ROD, text)
    flight = build_diagram(prepare(scenario))
    nominal = scenario.system.build()
    assert flight.params.payload.mass == pytest.approx(1.3 * nominal.payload.mass)
    assert flight.vehicles.params.payload.mass == pytest.approx(1.3 * nominal.payload.mass)
    # the gains are the nominal scenario's, designed once
    plain = build_diagram(prepare(load_scenario(DEFAULT_SCENARIO_FILE, ROD,
                                                "{simulation: {duration: 3.0}}")))
    assert flight.gains == plain.gains
    _, logs, info = fly(scenario, flight=flight, progress=False)
    assert not info["crashed"]
    # a heavier payload than designed for sags: the hover thrust no longer holds it
    t, X = logs["true_state"]
    _, Xn = fly(load_scenario(DEFAULT_SCENARIO_FILE, ROD, "{simulation: {duration: 3.0}}"),
                flight=plain, progress=False)[1]["true_state"]
    assert X[-1, 2] < Xn[-1, 2] - 0.05             # measured 0.130 m lower after 3 s


def test_command_loss_is_seeded_and_held():
    text = "{truth: {command_loss: 0.3, seed: 4}, simulation: {duration: 2.0}}"
    runs = []
    for _ in range(2):
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, ROD, text)
        flight = build_diagram(prepare(scenario))
        _, logs, info = fly(scenario, flight=flight, progress=False)
        runs.append((flight.vehicles.commands_lost, logs["true_state"][1]))
    (lost, x), (lost2, x2) = runs
    assert 0.2 * 200 < lost < 0.4 * 200 and lost == lost2
    np.testing.assert_array_equal(x, x2)                 # the same frames lost: the same flight


def test_disturbed_start_tilts_cables_and_payload_by_the_angles():
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, ROD)
    st = build_diagram(prepare(scenario)).physics.HoverState((0, 0, 1))
    t = TruthSettings(initial_cable_angle_deg=12.0, initial_payload_angle_deg=4.0, seed=2)
    d = t.disturb(st)
    cos = np.sum(d.q * st.q, axis=1)
    np.testing.assert_allclose(np.degrees(np.arccos(cos)), 12.0)
    np.testing.assert_allclose(np.degrees(np.arccos((np.trace(d.R0.T @ st.R0) - 1) / 2)), 4.0)
    # the axes are horizontal: the tilt moves a hanging cable off the vertical by the angle
    np.testing.assert_allclose(-d.q[:, 2], np.cos(np.radians(12.0)))
    assert np.linalg.norm(d.q[0] - d.q[1]) > 1e-3                  # each cable its own axis


@pytest.mark.parametrize("text, message", [
    ("{truth: {payload_mass_scale: 0}}", r"truth\.payload_mass_scale: must be a positive"),
    ("{truth: {cable_length_scales: [1.0]}}", r"truth\.cable_length_scales: expected 2"),
    ("{truth: {attachment_offsets_m: [[0, 0]]}}", r"truth\.attachment_offsets_m: expected 2"),
    ("{truth: {command_loss: 1.0}}", r"truth\.command_loss: must be in \[0, 1\)"),
    ("{truth: {initial_cable_angle_deg: 95}}", r"truth\.initial_cable_angle_deg"),
    ("{truth: {command_loss: 0.1}, simulation: {engine: drake}}",
     r"truth\.command_loss, command_latency_frames, command_jitter_s, thrust_scale: the"),
    ("{truth: {nope: 1}}", r"truth\.nope: unknown field"),
])
def test_bad_truth_fields_are_named(text, message):
    with pytest.raises(ScenarioError, match=message):
        resolve(load_scenario(DEFAULT_SCENARIO_FILE, ROD, text))
    assert issubclass(ParameterError, ValueError)


def _first_applied(link, t_step=0.105, duration=0.3):
    """When the vehicles first apply a command the ground switches to at ``t_step``."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial
    from qpdrake.sim.compiled_vehicles import CompiledVehicles
    params = load_scenario(DEFAULT_SCENARIO_FILE, ROD).system.build()
    n = params.n
    hover = np.tile([0.0, 0.0, 0.0, 0.6], n)
    step = hover + np.tile([0.05, 0.0, 0.0, 0.0], n)
    builder = DiagramBuilder()
    v = builder.AddSystem(CompiledVehicles(params, faults=link))
    src = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        [0.0, t_step, 10.0], np.column_stack([hover, step, step]))))
    builder.Connect(src.get_output_port(), v.GetInputPort("commands"))
    log = LogVectorOutput(v.GetOutputPort("applied_commands"), builder, 0.01)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = v.GetMyMutableContextFromRoot(sim.get_mutable_context())
    v.SetState(ctx, v.HoverState((0, 0, 1)), commands=hover)
    sim.AdvanceTo(duration)
    data = log.FindLog(sim.get_context())
    t, u = data.sample_times(), data.data()[0]
    return t[np.argmax(u > 0.01)]


def test_command_latency_delays_the_commands_by_whole_frames():
    base = _first_applied(TruthSettings())
    assert _first_applied(TruthSettings(command_latency_frames=2)) == pytest.approx(base + 0.02)
    assert _first_applied(TruthSettings(command_latency_frames=5)) == pytest.approx(base + 0.05)


def test_thrust_scale_and_jitter_change_the_flight_as_stated():
    def final(text):
        # the first 8 s of the square: hover, then a side under way (commands changing)
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, ROD,
                                 "{" + text + "simulation: {duration: 8}}")
        _, logs, info = fly(scenario, progress=False)
        assert not info["crashed"], (text, info["crash_reason"])
        return logs["true_state"][1]
    nominal = final("")
    # weaker motors than modelled: the PD pilot holds the payload lower (no integrator)
    assert final("truth: {thrust_scale: 0.9}, ")[-1, 2] < nominal[-1, 2] - 0.05
    # jitter: seeded, so one seed flies one flight; another seed another
    a = final("truth: {command_jitter_s: 0.006, seed: 1}, ")
    np.testing.assert_array_equal(a, final("truth: {command_jitter_s: 0.006, seed: 1}, "))
    assert np.abs(a - final("truth: {command_jitter_s: 0.006, seed: 2}, ")).max() > 1e-9
    assert np.abs(a - nominal).max() > 1e-9
    with pytest.raises(ScenarioError, match=r"truth\.command_jitter_s: compute_delay_s \+ jitter"):
        resolve(load_scenario(DEFAULT_SCENARIO_FILE, ROD, "{truth: {command_jitter_s: 0.009}}"))
