"""``qpdrake fly``: a person flies the leader, live, in realtime; the followers keep the payload.

    input (gamepad | keyboard | replay FILE) --> leader commands  (live_input.py)
    the scenario's diagram (simulated vehicles, or ``vehicles: hardware``)
    LiveView: Meshcat (URL printed) and a terminal line of errors, tensions, link health
    LiveLog (``foxglove``: a port): flight.mcap's channels live to Foxglove (sim/live_log.py)
    InputRecorder: the leader's commands -> OUT/sticks.csv (replays with qpdrake simulate)

It ends at ``duration`` s, on the key ``q`` (keyboard input; on real drones ``q`` lands
them first), Ctrl-C in the simulator (on real drones Ctrl-C is the emergency stop), or a crash, and always writes what it has: the usual outputs plus ``sticks.csv``
and ``input_events.json`` (deadman, device loss, key presses, with times).
"""

import dataclasses
import json
import os
import signal
import sys

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

from .control.envelope import LIMITS
from .sim.metrics import performance
from .model.state import StateLayout


def envelope_text(active):
    """The readout's envelope field: 'envelope ok', or the limits acting ('envelope: SPEED
    LEAN'), so a pilot pushing against the envelope sees which limit holds them."""
    acting = [name.upper() for name, a in zip(LIMITS, active) if a > 0.5]
    return "envelope: " + " ".join(acting) if acting else "envelope ok"


class LiveView(LeafSystem):
    """Meshcat poses at 30 Hz and a terminal readout at 2 Hz of the flight as it happens."""

    def __init__(self, params, meshcat=None, stream=sys.stderr, health_names=None,
                 envelope=False):
        super().__init__()
        self.params, self.meshcat, self.stream = params, meshcat, stream
        self._p = params.arrays()
        self.layout = StateLayout(params.n, quad_attitudes=True)
        self.health_names = health_names
        self.DeclareVectorInputPort("true_state", self.layout.size)
        self.DeclareVectorInputPort("cable_tensions", params.n)
        if health_names:
            self.DeclareVectorInputPort("link_health", len(health_names))
        # Which envelope limits act on the pilot's commands (control/envelope.py LIMITS).
        self._envelope = self.DeclareVectorInputPort("envelope", len(LIMITS)) if envelope \
            else None
        if meshcat is not None:
            from .sim.replay import add_geometry
            add_geometry(meshcat, params)
            self.DeclarePeriodicPublishEvent(1.0 / 30.0, 0.0, self._draw)
        if stream is not None:
            self.DeclarePeriodicPublishEvent(0.5, 0.0, self._readout)

    def _state(self, context):
        return self.layout.unpack(self.get_input_port(0).Eval(context))

    def _draw(self, context):
        from .sim.replay import pose_bodies
        pose_bodies(self.meshcat.SetTransform, self.meshcat.SetProperty, self._p,
                    self._state(context))

    def _readout(self, context):
        x = self.get_input_port(0).Eval(context)
        psi_q, psi_R, _, _ = performance(self.layout, self.params, x[None])
        tensions = self.get_input_port(1).Eval(context)
        line = (f"\r t {context.get_time():6.1f} s | cable err {psi_q.max():.4f} | payload err "
                f"{psi_R.max():.4f} | tensions {np.array2string(tensions, precision=3)} N")
        if self.health_names:
            h = dict(zip(self.health_names, self.get_input_port(2).Eval(context)))
            age = max(v for k, v in h.items() if k.endswith("frame_age_s"))
            bad = sum(v for k, v in h.items() if k.startswith("rejected_"))
            line += f" | pose age {age * 1e3:.0f} ms, rejected {bad:.0f}"
        if self._envelope is not None:
            line += f" | {envelope_text(self._envelope.Eval(context))}"
        self.stream.write(line + "   ")
        self.stream.flush()


def live_server(port, who):
    """(server, foxglove context) on 127.0.0.1:``port`` (sim/live_log.py), its address said
    on stderr; (None, None) when ``port`` is None (no live view asked for)."""
    if port is None:
        return None, None
    from .sim.live_log import start_live_server
    server, context = start_live_server(port)
    print(f"{who}: Foxglove live view at ws://127.0.0.1:{server.port} (Foxglove: Open "
          f"connection, Foxglove WebSocket)", file=sys.stderr, flush=True)
    return server, context


def fly_viewed(setup, foxglove=None, progress=True):
    """flight.fly(setup) (a FlightSetup with its gains), with flight.mcap's channels live on
    Foxglove port ``foxglove`` while it flies (None: no live view); returns (flight, logs,
    info). The hardware ground station (``qpdrake simulate`` with ``vehicles: hardware``)
    flies through here."""
    from .flight import build_diagram, fly
    server, context = live_server(foxglove, "qpdrake simulate")
    if server is None:
        return fly(setup, progress=progress)
    from .sim.live_log import add_live_log
    try:
        flight = build_diagram(setup, extras=lambda builder, vehicles, _human: add_live_log(
            builder, setup, vehicles, context))
        return fly(setup, progress=progress, flight=flight)
    finally:
        server.stop()


def fly_live(setup, input_kind, output_dir, replay_file=None, profile=None, duration=None,
             meshcat=True, source=None, keyboard=None, realtime_rate=1.0, readout=sys.stderr,
             scenario_name="fly", foxglove=None):
    """Fly ``setup`` (a FlightSetup, or a Scenario resolved here: qpdrake.resolve) with a
    live person (module docstring); returns (metrics, info).

    ``source``: a gamepad-like object with ``read()`` (default: the first SDL gamepad);
    ``keyboard``: a terminal.Keyboard (default: this terminal); ``foxglove``: a port to
    serve the flight's channels on live (None: none)."""
    from .pilot.live_input import InputRecorder, make_live_input
    from .flight import build_diagram
    from .pilot.sticks import StickProfile
    from .pilot.keyboard import Keyboard
    from .resolve import FlightSetup, design_gains, resolve
    if not isinstance(setup, FlightSetup):
        setup = resolve(setup)
    scenario, params = setup.scenario, setup.nominal
    if duration is not None:
        scenario = dataclasses.replace(scenario, simulation=dataclasses.replace(
            scenario.simulation, duration=float(duration)))
    keyboard = keyboard or Keyboard()
    human, live = None, None
    if input_kind == "replay":
        if not replay_file:
            raise ValueError("--input replay: name the recorded file (--input replay FILE)")
        scenario = dataclasses.replace(scenario, pilot=dataclasses.replace(
            scenario.pilot, kind="recorded", recorded_file=replay_file))
        scenario.validate()
    elif input_kind == "gamepad":
        profile = profile or StickProfile()
        if source is None:
            from .pilot.gamepad import Gamepad
            source = Gamepad(profile)
        human, live = make_live_input("gamepad", scenario, params, source, profile)
    elif input_kind == "keyboard":
        human, live = make_live_input("keyboard", scenario, params, keyboard)
    else:
        raise ValueError(f"--input: expected gamepad, keyboard or replay, got {input_kind!r}")
    setup = design_gains(dataclasses.replace(setup, scenario=scenario))
    period = 1.0 / scenario.command_rate_hz
    parts = {}
    view = None
    if meshcat:
        from pydrake.geometry import Meshcat
        view = Meshcat()
        print(f"qpdrake fly: live 3-D view at {view.web_url()}", file=sys.stderr, flush=True)

    def extras(builder, vehicles, human_system):
        rec = builder.AddNamedSystem("input_recorder", InputRecorder(period,
                                                                     scenario.compute_delay_s))
        builder.Connect(human_system.GetOutputPort("commands"), rec.get_input_port(0))
        names = vehicles.health_names() if scenario.vehicles == "hardware" else None
        enveloped = scenario.envelope.enabled          # the flight adds it then
        lv = builder.AddNamedSystem("live_view", LiveView(params, view, readout, names,
                                                          envelope=enveloped))
        builder.Connect(vehicles.GetOutputPort("true_state"), lv.get_input_port(0))
        builder.Connect(vehicles.GetOutputPort("cable_tensions"), lv.get_input_port(1))
        if names:
            builder.Connect(vehicles.GetOutputPort("link_health"), lv.get_input_port(2))
        if enveloped:
            builder.Connect(builder.GetSubsystemByName("envelope").GetOutputPort("active"),
                            lv.GetInputPort("envelope"))
        parts["recorder"] = rec
        if context is not None:
            from .sim.live_log import add_live_log
            add_live_log(builder, setup, vehicles, context)

    server, context = live_server(foxglove, "qpdrake fly")
    try:
        flight = build_diagram(setup, human=human, extras=extras)
        return _fly_and_write(flight, setup, scenario, input_kind, keyboard, realtime_rate,
                              readout, output_dir, scenario_name, parts, live)
    finally:
        if server is not None:
            server.stop()


def _fly_and_write(flight, setup, scenario, input_kind, keyboard, realtime_rate, readout,
                   output_dir, scenario_name, parts, live):
    """fly_live's flight of the built ``flight`` and its outputs (fly_live's return)."""
    from .flight import fly, write_outputs
    stop = {"why": None}

    def on_sigint(*_):
        stop["why"] = "Ctrl-C"

    def hook(root):
        if input_kind == "keyboard" and "q" in keyboard.keys("quit"):
            stop["why"] = "key 'q'"
            if flight.hardware:
                # Real drones cannot just stop in the air: 'q' lands them, and the run ends
                # when the safety layer has them all down (link/ground.py).
                flight.vehicles.supervisor.start_descent("key 'q': land and end the flight")
        if stop["why"] and not flight.hardware:
            return EventStatus.ReachedTermination(flight.diagram, f"stopped: {stop['why']}")
        return None

    old = signal.getsignal(signal.SIGINT)
    if not flight.hardware:         # on hardware Ctrl-C is the emergency stop (link/ground.py)
        signal.signal(signal.SIGINT, on_sigint)
    try:
        with keyboard:
            flight, logs, info = fly(setup, progress=False, flight=flight,
                                     realtime_rate=realtime_rate, monitor_hook=hook,
                                     keyboard=keyboard)
    finally:
        signal.signal(signal.SIGINT, old)
        if readout is not None:
            readout.write("\n")
    info["stopped_by"] = stop["why"]
    os.makedirs(output_dir, exist_ok=True)
    recorder = parts["recorder"]
    recorder.write(os.path.join(output_dir, "sticks.csv"))
    with open(os.path.join(output_dir, "input_events.json"), "w") as f:
        json.dump([dict(t=t, what=w) for t, w in (live.events if live else [])], f, indent=2)
    metrics, _ = write_outputs(output_dir, scenario, scenario_name, flight, logs, info,
                               replay=True)
    metrics["stopped_by"] = stop["why"]
    return metrics, info, (live.events if live else [])
