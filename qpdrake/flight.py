"""A scenario's flight, end to end: the one place that picks simulated or hardware vehicles.

    build_diagram(scenario) -> FlightDiagram  (sim.simulate.assemble_flight around the
                                               vehicles the scenario names)
    fly(scenario)           -> (flight, logs, info), simulated (sim.simulate) or over the
                               real link (link.ground), always the same Diagram otherwise
    write_outputs(...)      -> the run's files (sim.outputs) and its resolved scenario.yaml

Swapping simulated vehicles for hardware is the scenario's ``vehicles`` field only.
"""

import os

from .design.analysis import resolve_gains
from .scenario import dump_scenario, with_gains
from .sim import outputs
from .sim.simulate import assemble_flight, run_simulation
from .sim.compiled_vehicles import CompiledVehicles
from .sim.vehicles import make_simulated_vehicles


def make_vehicles(scenario, params):
    """The Vehicles block the scenario names: (system, hardware?). Simulated vehicles are
    made of the scenario's true world (``truth.apply(params)``), never of ``params``
    itself unless the truth is nominal."""
    if scenario.vehicles == "hardware":
        # The link's sockets are imported only when a flight uses them (import qpdrake opens
        # none).
        from .link.hardware_vehicles import HardwareVehicles
        return HardwareVehicles(params, scenario.hardware, scenario.link_rates()), True
    params = scenario.truth.apply(params)
    sim = scenario.simulation
    physics = dict(hybrid=sim.cables == "hybrid",
                   floor=sim.floor_contact if sim.floor_contact.enabled else None,
                   floor_z=sim.floor_z, wind=scenario.truth.wind)
    if sim.engine == "compiled":
        return CompiledVehicles(params, scenario.mocap, scenario.compute_delay_s, sim.step_s,
                                link=scenario.truth, **physics), False
    return make_simulated_vehicles(params, scenario.mocap, **physics), False


def build_diagram(scenario, gains=None, human=None, extras=None):
    """The scenario's closed-loop Diagram with loggers (FlightDiagram).

    gains: FollowerGains (default: the scenario's own, or designed now, resolve_gains);
    ``human`` and ``extras`` as in sim.simulate.assemble_flight."""
    params = scenario.system.build()
    if gains is None:
        gains, _ = resolve_gains(scenario, params)
    vehicles, hardware = make_vehicles(scenario, params)
    return assemble_flight(scenario, params, gains, vehicles, hardware=hardware, human=human,
                           extras=extras)


def fly(scenario, gains=None, progress=True, initial_state=None, flight=None, realtime_rate=0.0,
        monitor_hook=None, keyboard=None):
    """Fly the scenario; returns (flight, logs dict, run info dict).

    ``flight`` is a prebuilt FlightDiagram (default: build_diagram(scenario, gains));
    ``realtime_rate`` 1 paces a simulation to the wall clock (0: as fast as it goes);
    ``monitor_hook(root)`` runs at every step and may return an EventStatus to end the
    run (a person quitting). With ``vehicles: hardware`` it flies the real link
    (link.ground), always in realtime."""
    flight = flight or build_diagram(scenario, gains)
    if flight.hardware:
        from .link.ground import fly_hardware
        return fly_hardware(flight, scenario, progress=progress, keyboard=keyboard,
                            monitor_hook=monitor_hook)
    return run_simulation(flight, scenario, progress=progress, initial_state=initial_state,
                          realtime_rate=realtime_rate, monitor_hook=monitor_hook)


def write_outputs(folder, scenario, scenario_name, flight, logs, info, replay=True):
    """Write the run's files (docs/outputs.md) and the scenario it flew, gains included
    (scenario.yaml: ``qpdrake simulate --scenario_file`` on it flies the same again);
    returns (metrics dict, a note on the diagram picture or None)."""
    result = outputs.write_outputs(folder, scenario_name, flight, logs, info, replay=replay)
    with open(os.path.join(folder, "scenario.yaml"), "w") as f:
        f.write(dump_scenario(with_gains(scenario, flight.gains), scenario_name or "scenario"))
    return result
