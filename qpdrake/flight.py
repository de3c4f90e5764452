"""A scenario's flight, end to end: the one place that picks simulated or hardware vehicles.

    make_vehicles(setup)    -> the Vehicles block the set-up names (sim.vehicles' contract)
    build_diagram(setup)    -> FlightDiagram (sim.simulate.assemble_flight around them);
                               builds only: the set-up brings its gains (qpdrake.resolve)
    fly(setup)              -> (flight, logs, info), simulated (sim.simulate) or over the
                               real link (link.ground), always the same Diagram otherwise
    write_outputs(...)      -> the run's files (sim.outputs) and its resolved scenario.yaml

Swapping simulated vehicles for hardware is the scenario's ``vehicles`` field only.
"""

import os

from .resolve import FlightSetup, prepare
from .scenario import dump_scenario, with_gains
from .sim import outputs
from .sim.simulate import assemble_flight, run_simulation
from .sim.compiled_vehicles import CompiledVehicles
from .sim.vehicles import SimulatedVehicles


def make_vehicles(setup):
    """The Vehicles block of ``setup`` (FlightSetup): real drones on the nominal model's
    numbers, or simulated vehicles made of its true world (``setup.world``)."""
    sc = setup.scenario
    if setup.engine == "hardware":
        # The link's sockets are imported only when a flight uses them (import qpdrake opens
        # none).
        from .link.hardware_vehicles import HardwareVehicles
        return HardwareVehicles(setup.nominal, sc.hardware, setup.rates)
    sim = sc.simulation
    # The ground divides its thrust by the model's calibrated map, whatever the world's is.
    ground = [q.thrust_scale for q in setup.nominal.quads]
    physics = dict(hybrid=sim.cables == "hybrid",
                   floor=sim.floor_contact if sim.floor_contact.enabled else None,
                   floor_z=sim.floor_z, wind=sc.truth.wind)
    if setup.engine == "compiled":
        return CompiledVehicles(setup.world, sc.mocap, sc.compute_delay_s, sim.step_s,
                                faults=sc.truth, **physics, ground_thrust_scales=ground)
    return SimulatedVehicles(setup.world, sc.mocap, **physics, ground_thrust_scales=ground)


def build_diagram(setup, human=None, extras=None):
    """The set-up's closed-loop Diagram with loggers (FlightDiagram); ``human`` and
    ``extras`` as in sim.simulate.assemble_flight. Never designs: ``setup`` must carry its
    gains (qpdrake.resolve.design_gains, or resolve(scenario, gains=...))."""
    if not isinstance(setup, FlightSetup):
        raise TypeError(f"build_diagram: expected a FlightSetup (qpdrake.resolve.resolve), "
                        f"got {type(setup).__name__}")
    if setup.gains is None:
        raise ValueError("build_diagram: the FlightSetup has no gains; ask for them with "
                         "qpdrake.resolve.design_gains(setup) or resolve(scenario, gains=...)")
    return assemble_flight(setup, make_vehicles(setup), human=human, extras=extras)


def fly(setup, progress=True, initial_state=None, flight=None, realtime_rate=0.0,
        monitor_hook=None, keyboard=None):
    """Fly a FlightSetup (or a Scenario: resolved, and its gains designed, here with
    qpdrake.resolve.prepare); returns (flight, logs dict, run info dict).

    ``flight`` is a prebuilt FlightDiagram (default: build_diagram(setup)) of the same
    ``setup.structure``: it flies this set-up's world, set in its Context, no rebuild;
    ``realtime_rate`` 1 paces a simulation to the wall clock (0: as fast as it goes);
    ``monitor_hook(root)`` runs at every step and may return an EventStatus to end the
    run (a person quitting). With ``vehicles: hardware`` it flies the real link
    (link.ground), always in realtime."""
    if not isinstance(setup, FlightSetup):
        setup = prepare(setup)
    if flight is not None and flight.structure != setup.structure:
        raise ValueError("fly: the prebuilt flight was built for another structure than this "
                         "set-up's (FlightSetup.structure: the scenario but for truth's "
                         "parameters, the engine, the gains); build one for it")
    flight = flight or build_diagram(setup)
    if flight.hardware:
        from .link.ground import fly_hardware
        return fly_hardware(flight, setup.scenario, progress=progress, keyboard=keyboard,
                            monitor_hook=monitor_hook)
    return run_simulation(flight, setup.scenario, progress=progress, initial_state=initial_state,
                          realtime_rate=realtime_rate, monitor_hook=monitor_hook,
                          world=setup.world)


def write_outputs(folder, scenario, scenario_name, flight, logs, info, replay=True):
    """Write the run's files (docs/outputs.md) and the scenario it flew, gains included
    (scenario.yaml: ``qpdrake simulate --scenario_file`` on it flies the same again);
    returns (metrics dict, a note on the diagram picture or None)."""
    text = dump_scenario(with_gains(scenario, flight.gains), scenario_name or "scenario")
    result = outputs.write_outputs(folder, scenario_name, flight, logs, info, replay=replay,
                                   scenario_text=text)      # flight.mcap attaches it too
    with open(os.path.join(folder, "scenario.yaml"), "w") as f:
        f.write(text)
    return result
