"""The world as Context parameters: one built flight flies many worlds, bit for bit as
flights built for each (sim.compiled_vehicles, sim.vehicles, FlightSetup.structure)."""

import copy

import numpy as np
import pytest

from qpdrake.flight import build_diagram, fly
from qpdrake.model.plant import PayloadQuadsPlant
from qpdrake.resolve import prepare
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.sim.metrics import flight_metrics
from qpdrake.sweep import run as sweep_run
from qpdrake.sweep.spec import load_sweep

from helpers import asymmetric_system, random_inputs, random_state, with_random_drag

SCENARIO = "two_quad_rod_airborne"
# Short flights with mocap noise, so a noise generator left running would show.
BASE = "simulation: {engine: %s, duration: 2.0}, mocap: {position_noise_m: 0.001}"
# Link faults and the thrust map are the compiled engine's own (truth.py).
FAULTS = "command_loss: 0.15, command_jitter_s: 0.003, command_latency_frames: 1, "
WORLDS = [
    "payload_mass_scale: 1.15, cable_length_scale: 0.95, pid_gain_scale: 0.85, seed: 3, "
    "wind: {velocity: [0.4, 0, 0], gust_std: [0.2, 0.2, 0.1], seed: 4}",
    "payload_mass_scale: 0.85, quad_mass_scale: 1.08, payload_inertia_scale: 1.3, seed: 5, "
    "wind: {velocity: [0, 0.4, 0], gust_std: [0.1, 0.1, 0.0], seed: 9}",
    "cable_length_scale: 1.07, quad_inertia_scale: 0.9, drag_scale: 1.5, "
    "attachment_offsets_m: [[0.01, 0, 0], [-0.005, 0, 0]], wind: {velocity: [0.1, 0.1, 0]}",
]


def _setup(engine, world):
    faults = FAULTS + "thrust_scale: 1.06, " if engine == "compiled" else ""
    text = "{" + BASE % engine + ", truth: {" + faults + world + "}}"
    return prepare(load_scenario(None, SCENARIO, text))


def _logs(logs):
    return {k: (np.asarray(v[0]), np.asarray(v[1])) for k, v in logs.items()
            if isinstance(v, tuple)}


def _equal(a, b):
    return a.keys() == b.keys() and all(
        np.array_equal(a[k][0], b[k][0]) and np.array_equal(a[k][1], b[k][1]) for k in a)


@pytest.mark.parametrize("engine", ["compiled", "drake"])
def test_a_built_flight_flies_other_worlds_bit_for_bit_as_fresh_builds(engine):
    setups = [_setup(engine, w) for w in WORLDS]
    assert len({s.structure for s in setups}) == 1
    fresh = [_logs(fly(s, progress=False)[1]) for s in setups]
    # The worlds differ in what they fly (else the test below could not fail).
    for a, b in ((0, 1), (1, 2)):
        assert not np.array_equal(fresh[a]["true_state"][1], fresh[b]["true_state"][1])
    built = build_diagram(setups[1])
    # Several in a row on one Diagram, its own world among them and the first one twice.
    for k in (0, 1, 2, 0):
        flight, logs, info = fly(setups[k], progress=False, flight=built)
        assert flight.diagram is built.diagram
        assert flight.params is setups[k].world        # judged on the world it flew
        assert _equal(_logs(logs), fresh[k]), f"world {k} on the reused {engine} Diagram"


def test_from_the_floor_too_with_the_phases_and_metrics_of_each_flight():
    """Take-off, slack cables and floor contact on a reused Diagram: the logs, the phase
    events and every metric are those of the flight built for its world."""
    text = "{simulation: {duration: 6.0}, truth: {%s}}"
    worlds = ["payload_mass_scale: 1.1, cable_length_scale: 0.97, command_loss: 0.05",
              "quad_mass_scale: 0.93, pid_gain_scale: 1.15, seed: 4"]
    setups = [prepare(load_scenario(None, "two_quad_rod", text % w)) for w in worlds]
    assert setups[0].structure == setups[1].structure
    built = build_diagram(setups[0])
    for k in (1, 0, 1):
        fresh_flight, fresh_logs, fresh_info = fly(setups[k], progress=False)
        flight, logs, info = fly(setups[k], progress=False, flight=built)
        assert _equal(_logs(logs), _logs(fresh_logs)), k
        assert info["phase_events"] == fresh_info["phase_events"] and info["phase_events"]
        m, fresh_m = (flight_metrics(f.layout, f.params, g, i, f.floor_z, f.envelope)
                      for f, g, i in ((flight, logs, info),
                                      (fresh_flight, fresh_logs, fresh_info)))
        for timing in ("wall_s", "realtime_factor"):       # the machine's, not the flight's
            m.pop(timing), fresh_m.pop(timing)
        assert m == fresh_m


def test_plant_set_world_flies_what_a_plant_built_on_it_flies():
    rng = np.random.default_rng(3)
    a = with_random_drag(asymmetric_system(3, seed=1), rng)
    b = copy.deepcopy(a)
    b.payload.mass *= 1.3
    b.cables[1].length *= 0.8
    b.quads[2].mass *= 0.9
    b.payload.attachment_points[0][0] += 0.02
    built_on_a, built_on_b = PayloadQuadsPlant(a), PayloadQuadsPlant(b)
    ca, cb = built_on_a.CreateDefaultContext(), built_on_b.CreateDefaultContext()
    built_on_a.SetWorld(ca, b)
    for _ in range(3):
        st = random_state(rng, 3)
        for plant, c in ((built_on_a, ca), (built_on_b, cb)):
            plant.SetState(c, st)
        u = random_inputs(rng, built_on_b)
        built_on_a.get_input_port().FixValue(ca, u)
        built_on_b.get_input_port().FixValue(cb, u)
        assert np.array_equal(built_on_a.EvalTimeDerivatives(ca).CopyToVector(),
                              built_on_b.EvalTimeDerivatives(cb).CopyToVector())
        for port in ("energy", "quad_positions", "cable_tensions"):
            assert np.array_equal(built_on_a.GetOutputPort(port).Eval(ca),
                                  built_on_b.GetOutputPort(port).Eval(cb)), port
    # and a default context still flies the world it was built on
    c0 = built_on_a.CreateDefaultContext()
    built_on_a.SetState(c0, st)
    assert not np.array_equal(built_on_a.GetOutputPort("energy").Eval(c0),
                              built_on_b.GetOutputPort("energy").Eval(cb))


def test_a_world_of_another_structure_is_refused_by_name():
    compiled = _setup("compiled", WORLDS[0])
    built = build_diagram(compiled)
    text = "{" + BASE % "compiled" + ", truth: {command_latency_frames: 2}}"
    other = prepare(load_scenario(None, SCENARIO, text))
    assert other.structure != compiled.structure
    with pytest.raises(ValueError, match="FlightSetup.structure"):
        fly(other, progress=False, flight=built)
    vehicles = built.vehicles
    context = vehicles.CreateDefaultContext()
    with pytest.raises(ValueError, match=r"truth\.command_latency_frames: .* built for 1 "):
        vehicles.SetWorld(context, other.world, other.scenario.truth)
    drake = build_diagram(_setup("drake", WORLDS[0]))
    still = prepare(load_scenario(None, SCENARIO, "{" + BASE % "drake" + "}"))
    with pytest.raises(ValueError, match=r"truth\.wind: .* built with a wind source"):
        drake.vehicles.SetWorld(drake.vehicles.CreateDefaultContext(), still.world,
                                still.scenario.truth)


def test_a_sweep_worker_builds_once_per_structure(tmp_path):
    path = tmp_path / "sweeps.yaml"
    path.write_text("""
worlds:
  samples: 4
  seed: 2
  parameters:
    truth.payload_mass_scale: {uniform: [0.8, 1.2]}
    truth.pid_gain_scale: {uniform: [0.8, 1.2]}
    truth.command_loss: {uniform: [0.0, 0.2]}
    mocap.latency_frames: {grid: [0, 2]}
    simulation.duration: {choice: [2.0]}
""")
    spec = load_sweep(str(path), "worlds")
    out = str(tmp_path / "out")
    sweep_run.prepare(out, DEFAULT_SCENARIO_FILE, SCENARIO, None, spec)
    nominal = str(tmp_path / "out" / "nominal.yaml")
    sweep_run._built.clear()
    reused = [sweep_run.run_sample(nominal, SCENARIO, spec, k) for k in range(spec.size)]
    assert len(sweep_run._built) == 2            # one Diagram per mocap latency
    rebuilt = [sweep_run.run_sample(nominal, SCENARIO, spec, k, reuse=False)
               for k in range(spec.size)]
    assert not any(r["error"] for r in reused)
    for a, b in zip(reused, rebuilt):
        assert {k: v for k, v in a.items() if k not in ("wall_s", "flight_wall_s")} == \
            {k: v for k, v in b.items() if k not in ("wall_s", "flight_wall_s")}
    assert len({r["max_cable_error"] for r in reused}) == spec.size   # each its own world
