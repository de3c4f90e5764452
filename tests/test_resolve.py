"""One resolved set-up per run: built once, gains asked for in the open, blocks wired from
what they declare (qpdrake/resolve.py, sim/vehicles.py, docs/architecture.md)."""

import dataclasses

import pytest
from pydrake.systems.framework import LeafSystem

from qpdrake.design import analysis
from qpdrake.design.analysis import DesignInputs, design_key
from qpdrake.flight import build_diagram, fly
from qpdrake.model import truth
from qpdrake.resolve import design_gains, prepare, resolve
from qpdrake.scenario import ScenarioError, SystemSpec, load_scenario
from qpdrake.sim.vehicles import VehiclesContract

ROD = "two_quad_rod_airborne"


def _counting(monkeypatch, owner, name):
    calls = []
    real = getattr(owner, name)

    def counted(*args, **kwargs):
        calls.append(name)
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_a_run_builds_the_mechanism_and_its_true_world_once(monkeypatch):
    scenario = load_scenario(scenario_name=ROD, scenario_text="{simulation: {duration: 0.3}, "
                             "truth: {payload_mass_scale: 1.2}}")
    prepare(scenario)        # the design (its robust variants perturb the model too), cached
    builds = _counting(monkeypatch, SystemSpec, "build")
    applies = _counting(monkeypatch, truth.TruthSettings, "apply")
    scenario = load_scenario(scenario_name=ROD, scenario_text="{simulation: {duration: 0.3}, "
                             "truth: {payload_mass_scale: 1.2}}")
    assert builds == [] and applies == []           # loading checks fields only
    flight, logs, info = fly(prepare(scenario), progress=False)
    assert len(builds) == 1 and len(applies) == 1
    assert info["duration_s"] == pytest.approx(0.3)
    # ... and the flight is judged on that true world, not on the model the gains are for
    assert flight.params.payload.mass == pytest.approx(
        1.2 * resolve(scenario).nominal.payload.mass)


def test_building_a_flight_never_designs(monkeypatch):
    scenario = load_scenario(scenario_name=ROD)
    setup = resolve(scenario)
    assert setup.gains is None and setup.engine == "compiled"
    with pytest.raises(ValueError, match="design_gains"):
        build_diagram(setup)
    gains = design_gains(setup).gains

    def no_design(*_):
        raise AssertionError("build_diagram designed gains")

    monkeypatch.setattr(analysis, "_make_gains", no_design)
    monkeypatch.setattr(analysis, "gains_for", no_design)
    flight = build_diagram(resolve(scenario, gains=gains))
    assert flight.gains is gains


def test_the_design_cache_is_keyed_on_the_design_inputs_only(monkeypatch, tmp_path):
    monkeypatch.setenv("QPDRAKE_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(analysis, "_DESIGNED", {})
    designs = _counting(monkeypatch, analysis, "_make_gains")
    base = load_scenario(scenario_name=ROD)
    nominal = resolve(base).nominal
    key = design_key(DesignInputs.of(base, nominal))
    # Not a design input: the same key, no second design
    longer = dataclasses.replace(base, simulation=dataclasses.replace(base.simulation,
                                                                      duration=99.0))
    assert design_key(DesignInputs.of(longer, nominal)) == key
    first = analysis.gains_for(base, nominal)
    assert analysis.gains_for(longer, nominal)[0] == first[0]
    assert len(designs) == 1
    # A design input, however small the change: another key
    damped = dataclasses.replace(base, leader=dataclasses.replace(
        base.leader, damping=[d * (1 + 1e-12) for d in base.leader.damping]))
    assert design_key(DesignInputs.of(damped, nominal)) != key
    # On disk for another process: a fresh memory finds it without designing
    monkeypatch.setattr(analysis, "_DESIGNED", {})
    assert analysis.gains_for(base, nominal)[0] == first[0]
    assert len(designs) == 1 and len(list((tmp_path / "designs").glob("*.json"))) == 1


def test_world_errors_are_resolves_and_name_the_field():
    bad = load_scenario(scenario_name=ROD, scenario_text="{pilot: {waypoints: []}, target: [0, 0, -0.5]}")
    with pytest.raises(ScenarioError, match=r"simulation\.floor_z: the floor"):
        resolve(bad)


class _Mute(LeafSystem):
    """A block that promises more than it has."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("commands", 8)
        self.DeclareVectorOutputPort("measured_state", 1, lambda c, o: None)


def test_a_vehicles_contract_is_checked_against_the_ports():
    block = _Mute()
    with pytest.raises(TypeError, match="'true_state'"):
        VehiclesContract(holds_commands=True).verify(block)
    with pytest.raises(TypeError, match="unknown extra outputs"):
        VehiclesContract(holds_commands=True, extra_outputs=("radar",)).verify(block)
    flight = build_diagram(prepare(load_scenario(scenario_name=ROD,
                                                 scenario_text="{simulation: {engine: drake}}")))
    # The Drake engine's vehicles do not hold their commands: the command link does
    assert not flight.vehicles.contract.holds_commands and flight.command_hold is not None
    assert flight.physics is flight.vehicles.plant
