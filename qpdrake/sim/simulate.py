"""A flight's Diagram around its Vehicles block, and its simulation with crash judging.

    HumanInput (pilot model | recorded) --> leader commands --+
    FollowerController (PAC + CAC) ------> follower commands -+--> Vehicles
    Vehicles.measured_state ----------> pilot model, FollowerController
    Vehicles.true_state, cable_tensions --> loggers, crash monitor

A crash (below the floor, tilted past the limit, a cable slack too long, a
non-finite state) ends the run cleanly; it is a result, not an exception.
"""

import time
from dataclasses import dataclass

from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, ZeroOrderHold

from ..control.loop import connect_followers
from ..control.phases import FlightPhases, floor_start_state
from ..control.envelope import Envelope
from ..design.envelope_model import envelope_model
from ..model import jit
from ..pilot.human_input import make_human_input, pilot_land_time
from .monitors import CrashMonitor
from .progress import Progress
from .run_tail import run_tail, watched


@dataclass
class FlightDiagram:
    """The built Diagram, its parts, and its loggers."""

    diagram: object
    vehicles: object
    plant: object     # the simulated plant, or the CompiledVehicles that hold its state
                      # (None on hardware)
    link: object      # the command link (ZeroOrderHold; None on hardware, which samples
    mux: object       # itself) and what feeds it: the multiplexer of every quad's command,
                      # or FlightPhases (take-off and landing) after it
    params: object
    gains: object
    loggers: dict
    layout: object    # the state layout of measured_state and true_state
    hardware: bool = False
    phases: object = None   # the FlightPhases system (take-off and landing), or None
    floor_z: float = 0.0    # the floor's height, m (touchdowns are judged against it)
    envelope: object = None  # the EnvelopeSettings the leader is protected by, or None


def assemble_flight(scenario, params, gains, vehicles, hardware=False, human=None, extras=None):
    """The closed-loop Diagram with loggers around ``vehicles`` (see the module docstring).

    vehicles: the Vehicles system (sim.vehicles, or link.hardware_vehicles when
    ``hardware``: it then samples its commands itself); ``human`` replaces the scenario's
    pilot with another Diagram of the same ports (a live gamepad or keyboard,
    pilot.live_input); ``extras(builder, vehicles, human)`` adds more systems (live view,
    recorder) before the build."""
    n = params.n
    builder = DiagramBuilder()
    vehicles = builder.AddNamedSystem("vehicles", vehicles)
    mux = builder.AddNamedSystem("commands", Multiplexer([4] * n))
    human = builder.AddSystem(human or make_human_input(scenario, params))
    builder.Connect(vehicles.GetOutputPort("measured_state"), human.GetInputPort("measured_state"))
    envelope = None
    if scenario.envelope.enabled:
        # Between the pilot and the leader, remembering what was sent at the instants the
        # link samples (compiled vehicles: at the frame; else compute_delay_s after it).
        compiled = vehicles.HasOutputPort("applied_commands")
        period = 1.0 / scenario.command_rate_hz
        model = envelope_model(params, gains, scenario.envelope, period, scenario.target,
                               scenario.thrust_map, scenario.pac_cac)
        envelope = builder.AddNamedSystem("envelope", Envelope(
            params, scenario.envelope, period, model,
            0.0 if compiled else scenario.compute_delay_s, scenario.simulation.floor_z))
        builder.Connect(human.GetOutputPort("commands"), envelope.GetInputPort("commands"))
        builder.Connect(vehicles.GetOutputPort("measured_state"),
                        envelope.GetInputPort("measured_state"))
        builder.Connect(envelope.GetOutputPort("commands"), mux.get_input_port(0))
    else:
        builder.Connect(human.GetOutputPort("commands"), mux.get_input_port(0))
    connect_followers(builder, params, gains, vehicles.GetOutputPort("measured_state"), mux,
                      scenario.thrust_map, scenario.pac_cac)
    commands = mux
    phases = None
    if scenario.phases.enabled:
        # Take-off and landing: FlightPhases decides, frame by frame, whether the loop's
        # commands or its own (position holds, the lowering) reach the vehicles.
        phases = builder.AddNamedSystem("flight_phases", FlightPhases(
            params, scenario.phases, scenario.leader, scenario.thrust_map,
            1.0 / scenario.mocap.rate_hz, scenario.simulation.floor_z,
            land_at_s=pilot_land_time(scenario)))
        builder.Connect(vehicles.GetOutputPort("measured_state"),
                        phases.GetInputPort("measured_state"))
        builder.Connect(vehicles.GetOutputPort("cable_stretch"), phases.GetInputPort("cable_stretch"))
        builder.Connect(mux.get_output_port(), phases.GetInputPort("flight_commands"))
        if envelope is not None:
            builder.Connect(phases.GetOutputPort("phase"), envelope.GetInputPort("phase"))
        if human.HasInputPort("pilot_clock"):
            builder.Connect(phases.GetOutputPort("pilot_clock"), human.GetInputPort("pilot_clock"))
        if human.HasOutputPort("phase_request"):          # a person's buttons or keys
            builder.Connect(human.GetOutputPort("phase_request"), phases.GetInputPort("request"))
        commands = phases
    # The ground station sends commands at a fixed rate and each drone holds the last
    # one (as a radio link does); it also means the controllers run at that rate only.
    # It samples `compute_delay_s` after each mocap frame: Drake updates simultaneous
    # events from the same old state, so sampling exactly with the frame would act on
    # the frame before and add a whole period of delay the real ground station has not.
    # On hardware, HardwareVehicles samples its `commands` input on the same schedule.
    link = None
    compiled = vehicles.HasOutputPort("applied_commands")
    if not hardware and not compiled:
        link = builder.AddNamedSystem("command_link", ZeroOrderHold(
            1.0 / scenario.command_rate_hz, 4 * n, offset_sec=scenario.compute_delay_s))
        builder.Connect(commands.get_output_port(0), link.get_input_port())
        builder.Connect(link.get_output_port(), vehicles.GetInputPort("commands"))
    else:
        # HardwareVehicles samples its input on the link's schedule; CompiledVehicles holds
        # the command of each frame from compute_delay_s after it (its own link).
        builder.Connect(commands.get_output_port(0), vehicles.GetInputPort("commands"))
    period = scenario.simulation.log_period
    loggers = dict(
        true_state=LogVectorOutput(vehicles.GetOutputPort("true_state"), builder, period),
        measured_state=LogVectorOutput(vehicles.GetOutputPort("measured_state"), builder, period),
        tension=LogVectorOutput(vehicles.GetOutputPort("cable_tensions"), builder, period),
        commands=LogVectorOutput(vehicles.GetOutputPort("applied_commands") if compiled
                                 else link.get_output_port() if link
                                 else commands.get_output_port(0), builder, period),
    )
    if phases is not None:
        loggers["phase"] = LogVectorOutput(phases.GetOutputPort("phase"), builder, period)
    if envelope is not None:
        loggers["envelope"] = LogVectorOutput(envelope.GetOutputPort("active"), builder, period)
    # Cable modes and jerks, where the vehicles have them (hybrid cables).
    for name in ("cable_taut", "cable_jerks"):
        if vehicles.HasOutputPort(name):
            loggers[name] = LogVectorOutput(vehicles.GetOutputPort(name), builder, period)
    if hardware:
        loggers["link_health"] = LogVectorOutput(vehicles.GetOutputPort("link_health"), builder,
                                                 period)
    if extras:
        extras(builder, vehicles, human)
    diagram = builder.Build()
    diagram.set_name("qpdrake_flight")
    # The compiled vehicles hold the plant's state themselves and serve its set-up calls.
    plant = None if hardware else vehicles if compiled else vehicles.GetSubsystemByName("plant")
    # The flight is judged on the world the vehicles are made of (truth), which the
    # controllers above were not designed on.
    world = params if hardware else plant.params
    return FlightDiagram(diagram=diagram, vehicles=vehicles, plant=plant, link=link,
                         mux=commands, params=world, gains=gains, loggers=loggers, phases=phases,
                         floor_z=scenario.simulation.floor_z,
                         layout=vehicles.layout if hardware else plant.layout, hardware=hardware,
                         envelope=scenario.envelope if envelope is not None else None)


def run_simulation(flight, scenario, progress=True, initial_state=None, realtime_rate=0.0,
                   monitor_hook=None):
    """Simulate a built FlightDiagram of simulated vehicles; returns (flight, logs, info).

    ``realtime_rate`` 1 paces it to the wall clock (0: as fast as it goes);
    ``monitor_hook(root)`` runs at every step and may return an EventStatus to end the
    run (a person quitting)."""
    sim_settings = scenario.simulation
    simulator = Simulator(flight.diagram)
    ApplySimulatorConfig(sim_settings.simulator_config, simulator)
    # Witness functions (hybrid cables) isolate their instants to the context's accuracy.
    simulator.get_mutable_context().SetAccuracy(sim_settings.simulator_config.accuracy)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    plant = flight.plant
    where = scenario.target if not scenario.pilot.waypoints else \
        scenario.pilot.waypoints[0].position
    if scenario.phases.enabled:
        # On the floor, motors off, cables slack: the take-off is part of the flight.
        contact = sim_settings.floor_contact
        start = initial_state or floor_start_state(flight.params, scenario.phases,
                                                   sim_settings.floor_z, where[:2],
                                                   contact.sink_m)
    else:
        # truth.initial_*_angle_deg disturb the hover start (a region-of-attraction sweep).
        start = initial_state or scenario.truth.disturb(plant.HoverState(x0=where))
    if initial_state is None:
        start = scenario.truth.nudge(start)
    plant.SetState(plant.GetMyMutableContextFromRoot(context), start, taut=start.taut)
    bar = Progress(sim_settings.duration) if progress else None
    monitor = CrashMonitor(flight, sim_settings, bar)
    simulator.set_monitor(watched(monitor, monitor_hook))
    # Until its first tick the link would hold zeros (motors off): start it on the commands
    # the controllers give for the first mocap frame, as a ground station does before
    # take-off, and do it before Initialize so the t = 0 log rows are right too.
    mux_context = flight.mux.GetMyContextFromRoot(context)
    if flight.link is None:          # CompiledVehicles: SetState measured the first frame
        initial = flight.mux.get_output_port(0).Eval(mux_context)
        flight.vehicles.SetCommands(flight.vehicles.GetMyMutableContextFromRoot(context), initial)
    else:
        mocap = flight.vehicles.GetSubsystemByName("mocap")
        mocap.InitializeFrames(mocap.GetMyMutableContextFromRoot(context))
        initial = flight.mux.get_output_port(0).Eval(mux_context)
        flight.link.GetMyMutableContextFromRoot(context).SetDiscreteState(initial)
    wall = time.perf_counter()
    compiled_before = jit.compilations()
    simulator.Initialize()
    simulator.AdvanceTo(sim_settings.duration)
    wall = time.perf_counter() - wall
    if bar:
        bar.close()
    logs, info = run_tail(flight, context, monitor, compiled_before, wall)
    return flight, logs, info
