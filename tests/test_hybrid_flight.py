"""Hybrid cables and the floor in a scenario: the fields, both engines, logs, metrics and
the crash rules with floor contact."""

import numpy as np
import pytest

from qpdrake.model.switches import JERK_FIELDS
from qpdrake.design.analysis import gains_for
from qpdrake.flight import fly
from qpdrake.model.crash import CrashRules
from qpdrake.model.floor import FloorContact
from qpdrake.model.presets import paper_triangle_system
from qpdrake.model.state import StateLayout
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario
from qpdrake.sim.metrics import flight_metrics
from qpdrake.resolve import prepare, resolve

HYBRID = "cables: hybrid, floor_contact: {enabled: true}"


@pytest.mark.parametrize("text, message", [
    ("{simulation: {cables: loose}}", r"simulation\.cables: expected one of taut, hybrid"),
    ("{simulation: {floor_contact: {sink_m: 0}}}",
     r"simulation\.floor_contact\.sink_m: must be positive"),
    ("{simulation: {floor_contact: {friction: -1}}}",
     r"simulation\.floor_contact\.friction: must be >= 0"),
    ("{simulation: {max_touchdown_speed: 0}}",
     r"simulation\.max_touchdown_speed: must be positive"),
    ("{simulation: {floor_z: 1.5}}", r"simulation\.floor_z: the floor \(1\.5 m\) is above "
     r"the payload's start"),
])
def test_bad_cable_and_floor_fields_are_named(text, message):
    with pytest.raises(ScenarioError, match=message):
        resolve(load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text))


def test_hybrid_flight_agrees_with_the_taut_one_when_nothing_goes_slack():
    """The triangle's flight never slackens a cable nor touches the floor: with hybrid
    cables and floor contact on it flies as with the taut model, on both engines, and its
    metrics report the cables' slack time and jerks (none)."""
    results = {}
    for engine in ("compiled", "drake"):
        for physics in ("", HYBRID):
            scenario = load_scenario(
                DEFAULT_SCENARIO_FILE, "three_quad_triangle_airborne",
                f"{{simulation: {{duration: 6.0, engine: {engine}"
                f"{', ' + physics if physics else ''}}}}}")
            params = scenario.system.build()
            gains, _ = gains_for(scenario, params)
            flight, logs, info = fly(resolve(scenario, gains=gains), progress=False)
            assert not info["crashed"], info["crash_reason"]
            results[engine, bool(physics)] = (logs, flight_metrics(flight.layout, params,
                                                                   logs, info))
    for engine in ("compiled", "drake"):
        (la, ma), (lb, mb) = results[engine, False], results[engine, True]
        assert "cable_taut" in lb
        assert "cable_taut" not in la or la["cable_taut"][1].min() == 1.0
        assert mb["slack_time_s"] == [0.0, 0.0, 0.0] and mb["jerks"] == [0, 0, 0]
        # Same flight: the floor is never reached and no cable switches.
        np.testing.assert_allclose(lb["true_state"][1], la["true_state"][1], atol=1e-9)


def test_floor_contact_makes_touching_no_crash_but_a_hard_landing_one():
    params = paper_triangle_system()
    layout = StateLayout(params.n, quad_attitudes=True)
    contact = FloorContact()
    depth = contact.crash_depth(1.0)
    assert 2e-3 < depth < 5e-3                  # ~3 mm: a 1 m/s landing on a 0.1 mm sink
    soft = CrashRules(params, layout, floor_z=0.0, floor_depth=depth)
    hard = CrashRules(params, layout, floor_z=0.0)
    from qpdrake.model.plant import PayloadQuadsPlant
    st = PayloadQuadsPlant(params).HoverState(x0=[0.0, 0.0, 0.0])
    low = min(params.arrays()["rho"][:, 2])
    for sink, crashes_soft in ((0.5 * depth, False), (2.0 * depth, True)):
        st.x0 = np.array([0.0, 0.0, -low - sink])
        x = layout.pack(st)
        assert (soft.judge_state(x) is not None) == crashes_soft
        assert hard.judge_state(x) is not None           # without contact: below the floor
    assert "too fast" in soft.judge_state(layout.pack(st))


def test_tension_plot_shades_slack_and_marks_jerks(tmp_path):
    """tensions.png from logs where cable 1 hangs slack from 1 s to 1.5 s and jerks taut."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from qpdrake.sim.outputs import _tension_plot
    t = np.linspace(0, 3, 301)
    slack = (t >= 1.0) & (t < 1.5)
    tension = np.tile([0.08, 0.07, 0.08], (len(t), 1))
    tension[slack, 1] = 0.0
    modes = np.ones((len(t), 3))
    modes[slack, 1] = 0.0
    jerks = np.zeros((len(t), 3 * JERK_FIELDS))
    jerks[t >= 1.5, JERK_FIELDS] = 1.0             # cable 1's count
    logs = dict(tension=(t, tension), cable_taut=(t, modes), cable_jerks=(t, jerks))
    _tension_plot(plt, tmp_path, 3, logs)
    assert (tmp_path / "tensions.png").stat().st_size > 10_000


@pytest.mark.parametrize("engine", ["compiled", "drake"])
def test_vehicles_measure_each_cables_stretch_from_the_poses(engine):
    """cable_stretch is |attachment - quad| / length from the mocap poses: 1 for a taut
    cable, the slack fraction for a slack one (cable 1 started 10 % inside its length)."""
    from qpdrake.flight import build_diagram
    from qpdrake.model import switches
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle_airborne",
                             f"{{simulation: {{duration: 0.02, engine: {engine}, {HYBRID}}}}}")
    flight = build_diagram(prepare(scenario))
    vehicles = flight.vehicles
    root = flight.diagram.CreateDefaultContext()
    vc = vehicles.GetMyMutableContextFromRoot(root)
    start = flight.physics.HoverState(x0=[0.0, 0.0, 1.0])
    if engine == "compiled":
        x = flight.layout.pack(start)
        switches.slacken(x, 1, 3, True)
        x[flight.layout["q"].start + 3:flight.layout["q"].start + 6] *= 0.9
        taut = np.array([1.0, 0.0, 1.0])
        vehicles.SetState(vc, flight.layout.unpack(x, taut), taut=taut)
        got = vehicles.GetOutputPort("cable_stretch").Eval(vc)
        np.testing.assert_allclose(got, [1.0, 0.9 * (1 - switches.INSIDE), 1.0], atol=1e-9)
    else:
        mocap = vehicles.GetSubsystemByName("mocap")
        flight.physics.SetState(flight.physics.GetMyMutableContextFromRoot(root), start)
        mocap.InitializeFrames(mocap.GetMyMutableContextFromRoot(root))
        got = vehicles.GetOutputPort("cable_stretch").Eval(vc)
        np.testing.assert_allclose(got, [1.0, 1.0, 1.0], atol=1e-12)
