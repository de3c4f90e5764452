"""The flight's channels live, to Foxglove, while it flies (``--foxglove [PORT]``).

    server, context = start_live_server(port)           # loopback only
    flight = build_diagram(setup, extras=lambda b, v, h: add_live_log(b, setup, v, context))
    ...                                                  # fly it; server.stop() after

``LiveLog`` reads the vehicles' outputs at PUBLISH_HZ and publishes them on the channels
flight.mcap has (sim/flight_log.py), built by the same builders, so a live view and the
file of the same flight show the same messages. The hardware's records (mocap frames as
received, telemetry) are the file's only: they are taken from the link after the flight.
"""

import time

from pydrake.systems.framework import LeafSystem

from ..control.envelope import LIMITS
from ..model.switches import JERK_FIELDS
from .flight_log import SCENE_HZ, FlightChannels, body_poses, pose_row

PUBLISH_HZ = 30.0        # how often the live channels are published, Hz (flight time)
DEFAULT_PORT = 8765      # Foxglove's own default port (the bare --foxglove)


class LiveServerError(RuntimeError):
    """The live server could not start (its port is taken, say); names the port."""


def start_live_server(port=DEFAULT_PORT, name="qpdrake"):
    """(server, context): a Foxglove WebSocket server on 127.0.0.1:``port`` (0: any free
    port, ``server.port`` says which) with a foxglove.Context of its own, which the
    channels of add_live_log log into. Loopback only: nothing off this machine can connect
    (a lab network would need the link's own care first)."""
    import foxglove
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=name, host="127.0.0.1", port=port, context=context)
    except RuntimeError as e:
        raise LiveServerError(f"--foxglove: cannot serve on 127.0.0.1:{port} ({e}); another "
                              f"program has that port: name another with --foxglove PORT")
    return server, context


class LiveLog(LeafSystem):
    """Publishes the flight's channels (sim/flight_log.py) to a foxglove.Context at
    PUBLISH_HZ of flight time: /tf, /scene (at most SCENE_HZ) and one JSON channel per
    input port, each named as the logger of the same signal (sim/simulate.py add_loggers)
    and published on that logger's channel (``/state/true``, ``/cables``, ...)."""

    def __init__(self, params, layout, context, widths, health_names=None):
        """params: SystemParams drawn; layout: StateLayout of the state ports; context: the
        foxglove.Context the channels go to (start_live_server); widths: {port name: size},
        true_state and tension among them (live_ports gives a flight's); health_names: the
        link_health entries (hardware)."""
        super().__init__()
        self.widths = dict(widths)
        # true_state, measured_state: the plant's state and the mocap estimate (layout);
        # tension: each cable's tension, N; commands, commands_sent: per quad roll, pitch,
        # yaw (rad), thrust (N) as the vehicles get them and as the ground sent them;
        # phase: FlightPhases' code; envelope: 1 per envelope limit acting (LIMITS order);
        # cable_taut: 1 taut, 0 slack; cable_jerks: model/switches.py's jerk record;
        # cable_stretch: |attachment - quad| / length; link_health: health_names' entries.
        self.ports = {name: self.DeclareVectorInputPort(name, size)
                      for name, size in self.widths.items()}
        self.channels = FlightChannels(params, layout, widths, health_names)
        from foxglove import Schema
        from foxglove.channel import Channel
        self.outputs = {key: Channel(spec.topic, message_encoding=spec.message_encoding,
                                     schema=Schema(name=spec.schema_name,
                                                   encoding=spec.schema_encoding,
                                                   data=spec.schema_data),
                                     context=context, metadata=spec.metadata)
                        for key, spec in self.channels.specs.items()}
        self.layout, self.p = layout, params.arrays()
        self.start_ns = None         # unix ns of flight time 0, set at the first publish
        self._last_scene = -float("inf")     # flight time of the last /scene, s
        self.published = 0           # publish events so far (watched or not)
        self.DeclarePeriodicPublishEvent(1.0 / PUBLISH_HZ, 0.0, self.publish)

    def publish(self, context):
        """Publish every watched channel's message of now (the periodic event; callable
        directly). A channel nobody subscribes to costs nothing: the ground's realtime loop
        runs this."""
        t = context.get_time()
        if self.start_ns is None:
            self.start_ns = time.time_ns() - round(t * 1e9)
        self.published += 1
        out = {key: ch for key, ch in self.outputs.items() if ch.has_sinks()}
        if not out:
            return
        stamp = self.start_ns + round(t * 1e9)
        rows = {name: self.ports[name].Eval(context) for name in self.ports
                if name in out or name in ("true_state", "tension", "cable_taut")}
        taut = rows.get("cable_taut")
        pose = pose_row(body_poses(self.layout, self.p, rows["true_state"][None],
                                   None if taut is None else taut[None]), 0)
        c = self.channels
        if "tf" in out:
            out["tf"].log(c.tf(stamp, pose), log_time=stamp)
        if "scene" in out and t - self._last_scene >= (1.0 / SCENE_HZ) * (1 - 1e-6):
            self._last_scene = t
            out["scene"].log(c.scene(stamp, pose, rows["tension"], taut), log_time=stamp)
        for name, row in rows.items():
            if name in out:
                out[name].log(c.log(name, t, row, pose if name == "tension" else None,
                                    taut if name == "tension" else None), log_time=stamp)


# The Vehicles block's output each live port reads, where it reads one of theirs.
_VEHICLE_PORTS = dict(true_state="true_state", measured_state="measured_state",
                      tension="cable_tensions", cable_stretch="cable_stretch",
                      cable_taut="cable_taut", cable_jerks="cable_jerks",
                      link_health="link_health")


def live_ports(setup, vehicles):
    """{port name: size} of a flight's LiveLog: the signals its loggers log (add_loggers)."""
    n, size, extra = setup.n, vehicles.layout.size, vehicles.contract.extra_outputs
    widths = dict(true_state=size, measured_state=size, tension=n, cable_stretch=n,
                  commands=4 * n)
    if "applied_commands" in extra:
        widths["commands_sent"] = 4 * n
    if setup.scenario.phases.enabled:
        widths["phase"] = 1
    if setup.scenario.envelope.enabled:
        widths["envelope"] = len(LIMITS)
    if "cable_taut" in extra:
        widths["cable_taut"] = n
    if "cable_jerks" in extra:
        widths["cable_jerks"] = JERK_FIELDS * n
    if "link_health" in extra:
        widths["link_health"] = len(vehicles.health_names())
    return widths


def add_live_log(builder, setup, vehicles, context):
    """A LiveLog (named ``live_log``) wired to ``vehicles`` and the commands they get, in a
    flight being built (sim.simulate.assemble_flight's ``extras`` hook); ``setup`` the
    FlightSetup it is built of, ``context`` the foxglove.Context of start_live_server."""
    sc = setup.scenario
    contract = vehicles.contract
    widths = live_ports(setup, vehicles)
    live = builder.AddNamedSystem("live_log", LiveLog(
        setup.world, vehicles.layout, context, widths,
        health_names=vehicles.health_names() if "link_health" in widths else None))
    for name, port in _VEHICLE_PORTS.items():
        if name in widths:
            builder.Connect(vehicles.GetOutputPort(port), live.ports[name])
    # The commands as the loggers take them (add_loggers): as the vehicles hold them (and
    # then as sent, before the link), or the command link's hold, else what the phases
    # (or the Multiplexer) give.
    sent = builder.GetSubsystemByName(
        "flight_phases" if sc.phases.enabled else "commands").get_output_port(0)
    if "applied_commands" in contract.extra_outputs:
        builder.Connect(vehicles.GetOutputPort("applied_commands"), live.ports["commands"])
        builder.Connect(sent, live.ports["commands_sent"])
    elif not contract.holds_commands:
        builder.Connect(builder.GetSubsystemByName("command_link").get_output_port(),
                        live.ports["commands"])
    else:
        builder.Connect(sent, live.ports["commands"])
    if "phase" in widths:
        builder.Connect(builder.GetSubsystemByName("flight_phases").GetOutputPort("phase"),
                        live.ports["phase"])
    if "envelope" in widths:
        builder.Connect(builder.GetSubsystemByName("envelope").GetOutputPort("active"),
                        live.ports["envelope"])
    return live
