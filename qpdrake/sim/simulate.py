"""A flight's Diagram around its Vehicles block, and its simulation with crash judging.

    HumanInput (pilot model | recorded) --> leader commands --+
    FollowerController (PAC + CAC) ------> follower commands -+--> Vehicles
    Vehicles.measured_state ----------> pilot model, FollowerController
    Vehicles.true_state, cable_tensions --> loggers, crash monitor

A crash (below the floor, tilted past the limit, a cable slack too long, a
non-finite state) ends the run cleanly; it is a result, not an exception.
"""

import dataclasses
import time
from dataclasses import dataclass

from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, ZeroOrderHold

from ..control.loop import connect_followers
from ..control.phases import FlightPhases, floor_start_state
from ..control.envelope import Envelope
from ..control.excitation import Excitation
from ..design.envelope_model import envelope_model
from ..common import jit
from ..pilot.human_input import make_human_input, pilot_land_time
from .monitors import CrashMonitor
from .progress import Progress
from .run_tail import run_tail, watched


@dataclass
class FlightDiagram:
    """The built Diagram, its parts, and its loggers."""

    diagram: object
    vehicles: object          # the Vehicles block (its ``contract`` says what it is)
    physics: object           # what holds and sets the simulated state: the PayloadQuadsPlant
                              # (Drake engine) or the CompiledVehicles; None on hardware
    command_hold: object      # the command link's ZeroOrderHold, when the vehicles do not
                              # hold their commands themselves (contract.holds_commands)
    commands: object          # the block whose output 0 the vehicles are sent: the
                              # Multiplexer of every quad's command, or FlightPhases after it
    params: object            # the world the flight is judged on (truth; nominal on hardware)
    gains: object             # the FollowerGains flown
    loggers: dict
    layout: object            # the state layout of measured_state and true_state
    hardware: bool = False    # real drones over the link (vehicles.contract.hardware)
    phases: object = None     # the FlightPhases system (take-off and landing), or None
    floor_z: float = 0.0      # the floor's height, m (touchdowns are judged against it)
    envelope: object = None   # the EnvelopeSettings the leader is protected by, or None
    envelope_system: object = None   # the Envelope block, or None
    structure: str = None     # qpdrake.resolve.FlightSetup.structure of the set-up built


def add_vehicles(builder, vehicles):
    """The Vehicles block, checked against the contract it declares."""
    return builder.AddNamedSystem("vehicles", vehicles.contract.verify(vehicles))


def add_pilot(builder, setup, vehicles, human=None):
    """The person on the leader (the scenario's pilot, or ``human``: a live gamepad or
    keyboard Diagram with the same ports and a PilotContract)."""
    human = builder.AddSystem(human or make_human_input(setup.scenario, setup.nominal))
    builder.Connect(vehicles.GetOutputPort("measured_state"), human.GetInputPort("measured_state"))
    return human


def add_envelope(builder, settings, setup, vehicles, pilot_commands):
    """The envelope between the pilot and the leader (control/envelope.py), or None when
    ``settings`` (EnvelopeSettings) is off; returns (envelope, its commands output)."""
    if not settings.enabled:
        return None, pilot_commands
    sc = setup.scenario
    period = 1.0 / sc.command_rate_hz
    model = envelope_model(setup.nominal, setup.gains, settings, period, sc.target,
                           sc.thrust_map, sc.pac_cac)
    # It remembers what was sent at the instants the link samples: at the frame when the
    # vehicles hold their commands, else compute_delay_s after it.
    delay = 0.0 if vehicles.contract.holds_commands else sc.compute_delay_s
    envelope = builder.AddNamedSystem("envelope", Envelope(
        setup.nominal, settings, period, model, delay, sc.simulation.floor_z))
    builder.Connect(pilot_commands, envelope.GetInputPort("commands"))
    builder.Connect(vehicles.GetOutputPort("measured_state"), envelope.GetInputPort("measured_state"))
    return envelope, envelope.GetOutputPort("commands")


def add_followers(builder, setup, vehicles, mux):
    """PAC + CAC on quads 1..n-1 into inputs 1..n-1 of ``mux`` (control.loop)."""
    sc = setup.scenario
    connect_followers(builder, setup.nominal, setup.gains, vehicles.GetOutputPort("measured_state"),
                      mux, sc.thrust_map, sc.pac_cac)


def add_phases(builder, settings, setup, vehicles, human, envelope, mux):
    """Take-off and landing (FlightPhases) after ``mux``, or None when ``settings``
    (PhaseSettings) is off: it decides, frame by frame, whether the loop's commands or its
    own (position holds, the lowering) reach the vehicles."""
    if not settings.enabled:
        return None
    sc = setup.scenario
    phases = builder.AddNamedSystem("flight_phases", FlightPhases(
        setup.nominal, settings, sc.leader, sc.thrust_map, 1.0 / sc.mocap.rate_hz,
        sc.simulation.floor_z, land_at_s=pilot_land_time(sc)))
    builder.Connect(vehicles.GetOutputPort("measured_state"), phases.GetInputPort("measured_state"))
    builder.Connect(vehicles.GetOutputPort("cable_stretch"), phases.GetInputPort("cable_stretch"))
    builder.Connect(mux.get_output_port(), phases.GetInputPort("flight_commands"))
    if envelope is not None:
        builder.Connect(phases.GetOutputPort("phase"), envelope.GetInputPort("phase"))
    if human.contract.follows_pilot_clock:
        builder.Connect(phases.GetOutputPort("pilot_clock"), human.GetInputPort("pilot_clock"))
    if human.contract.requests_phases:               # a person's buttons or keys
        builder.Connect(human.GetOutputPort("phase_request"), phases.GetInputPort("request"))
    return phases


def add_excitation(builder, settings, setup, source, phases):
    """Calibration inputs (control.excitation.Excitation) after ``source`` (the phases, or
    the commands multiplexer), or None when ``settings.step`` is none: the block whose
    output then reaches the vehicles."""
    if settings.step == "none":
        return None
    excite = builder.AddNamedSystem("excitation", Excitation(
        settings, setup.n, setup.hover.thrusts, clocked=phases is not None))
    builder.Connect(source.get_output_port(0), excite.GetInputPort("commands"))
    if phases is not None:
        builder.Connect(phases.GetOutputPort("pilot_clock"), excite.GetInputPort("pilot_clock"))
    return excite


def add_command_hold(builder, setup, vehicles, commands):
    """The command link into the vehicles; returns its ZeroOrderHold, or None when the
    vehicles hold their commands themselves.

    The ground station sends commands at a fixed rate and each drone holds the last one (as
    a radio link does); it also means the controllers run at that rate only. It samples
    ``compute_delay_s`` after each mocap frame: Drake updates simultaneous events from the
    same old state, so sampling exactly with the frame would act on the frame before and add
    a whole period of delay the real ground station has not. HardwareVehicles samples its
    ``commands`` input on the same schedule; CompiledVehicles holds the command of each
    frame from compute_delay_s after it (its own link)."""
    if vehicles.contract.holds_commands:
        builder.Connect(commands, vehicles.GetInputPort("commands"))
        return None
    sc = setup.scenario
    hold = builder.AddNamedSystem("command_link", ZeroOrderHold(
        1.0 / sc.command_rate_hz, 4 * setup.n, offset_sec=sc.compute_delay_s))
    builder.Connect(commands, hold.get_input_port())
    builder.Connect(hold.get_output_port(), vehicles.GetInputPort("commands"))
    return hold


def add_loggers(builder, period, vehicles, commands, phases, envelope):
    """LogVectorOutput of every output the vehicles declare, the commands they get (as they
    hold them, when they do), the flight phase and the envelope's activity, every
    ``period`` s."""
    contract = vehicles.contract
    # cable_stretch: each cable's measured |attachment - quad| over its length, so a log
    # holds where the mocap saw the quads (qpdrake identify measures the cables with it).
    names = dict(true_state="true_state", measured_state="measured_state",
                 tension="cable_tensions", cable_stretch="cable_stretch")
    loggers = {key: LogVectorOutput(vehicles.GetOutputPort(name), builder, period)
               for key, name in names.items()}
    holds = "applied_commands" in contract.extra_outputs
    loggers["commands"] = LogVectorOutput(
        vehicles.GetOutputPort("applied_commands") if holds else commands, builder, period)
    if holds:
        # The commands as the ground sent them, before the link's latency: what calibration
        # (qpdrake identify) measures the delay from.
        loggers["commands_sent"] = LogVectorOutput(commands, builder, period)
    if phases is not None:
        loggers["phase"] = LogVectorOutput(phases.GetOutputPort("phase"), builder, period)
    if envelope is not None:
        loggers["envelope"] = LogVectorOutput(envelope.GetOutputPort("active"), builder, period)
    for name in ("cable_taut", "cable_jerks", "link_health"):
        if name in contract.extra_outputs:
            loggers[name] = LogVectorOutput(vehicles.GetOutputPort(name), builder, period)
    for key, logger in loggers.items():
        logger.set_name(f"log_{key}")     # else a memory address, in every picture
    return loggers


def assemble_flight(setup, vehicles, human=None, extras=None):
    """The closed-loop Diagram with loggers around ``vehicles`` (module docstring), block
    by block, each from its own settings.

    setup: the resolved set-up with its gains (qpdrake.resolve.FlightSetup); vehicles: a
    Vehicles block (sim.vehicles' contract); ``human`` replaces the scenario's pilot with
    another Diagram of the same ports (a live gamepad or keyboard, pilot.live_input);
    ``extras(builder, vehicles, human)`` adds more systems (live view, recorder) before the
    build."""
    sc = setup.scenario
    builder = DiagramBuilder()
    vehicles = add_vehicles(builder, vehicles)
    mux = builder.AddNamedSystem("commands", Multiplexer([4] * setup.n))
    human = add_pilot(builder, setup, vehicles, human)
    envelope, leader = add_envelope(builder, sc.envelope, setup, vehicles,
                                    human.GetOutputPort("commands"))
    builder.Connect(leader, mux.get_input_port(0))
    add_followers(builder, setup, vehicles, mux)
    phases = add_phases(builder, sc.phases, setup, vehicles, human, envelope, mux)
    commands = add_excitation(builder, sc.excitation, setup, phases or mux, phases) or phases or mux
    hold = add_command_hold(builder, setup, vehicles, commands.get_output_port(0))
    loggers = add_loggers(builder, sc.simulation.log_period, vehicles,
                          (hold or commands).get_output_port(0), phases, envelope)
    if extras:
        extras(builder, vehicles, human)
    diagram = builder.Build()
    diagram.set_name("qpdrake_flight")
    physics = vehicles.physics
    hardware = vehicles.contract.hardware
    # The flight is judged on the world the vehicles are made of (truth), which the
    # controllers above were not designed on.
    return FlightDiagram(diagram=diagram, vehicles=vehicles, physics=physics, command_hold=hold,
                         commands=commands, params=setup.world, gains=setup.gains,
                         loggers=loggers, phases=phases, floor_z=sc.simulation.floor_z,
                         layout=vehicles.layout, hardware=hardware,
                         envelope=sc.envelope if envelope is not None else None,
                         envelope_system=envelope, structure=setup.structure)


def run_simulation(flight, scenario, progress=True, initial_state=None, realtime_rate=0.0,
                   monitor_hook=None, world=None):
    """Simulate a built FlightDiagram of simulated vehicles; returns (flight, logs, info),
    the flight with ``params`` the world it flew.

    ``world``: the SystemParams the vehicles are made of in this flight (default the one
    they were built of, flight.params), set with the scenario's truth in a fresh Context:
    a flight built once flies many worlds (FlightSetup.structure says which).
    ``realtime_rate`` 1 paces it to the wall clock (0: as fast as it goes);
    ``monitor_hook(root)`` runs at every step and may return an EventStatus to end the
    run (a person quitting)."""
    sim_settings = scenario.simulation
    flight = dataclasses.replace(flight, params=world if world is not None else flight.params)
    simulator = Simulator(flight.diagram)
    ApplySimulatorConfig(sim_settings.simulator_config, simulator)
    # Witness functions (hybrid cables) isolate their instants to the context's accuracy.
    simulator.get_mutable_context().SetAccuracy(sim_settings.simulator_config.accuracy)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    flight.vehicles.SetWorld(flight.vehicles.GetMyMutableContextFromRoot(context), flight.params,
                             scenario.truth)
    plant = flight.physics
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
    commands_context = flight.commands.GetMyContextFromRoot(context)
    if flight.vehicles.contract.holds_commands:   # SetState measured the first frame
        initial = flight.commands.get_output_port(0).Eval(commands_context)
        flight.vehicles.SetCommands(flight.vehicles.GetMyMutableContextFromRoot(context), initial)
    else:
        mocap = flight.vehicles.mocap
        mocap.InitializeFrames(mocap.GetMyMutableContextFromRoot(context))
        initial = flight.commands.get_output_port(0).Eval(commands_context)
        flight.command_hold.GetMyMutableContextFromRoot(context).SetDiscreteState(initial)
    wall = time.perf_counter()
    compiled_before = jit.compilations()
    simulator.Initialize()
    simulator.AdvanceTo(sim_settings.duration)
    wall = time.perf_counter() - wall
    if bar:
        bar.close()
    logs, info = run_tail(flight, context, monitor, compiled_before, wall)
    return flight, logs, info
