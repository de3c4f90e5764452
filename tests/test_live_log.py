"""The live view (sim/live_log.py): a Foxglove WebSocket client (the `websockets` package,
subprotocol foxglove.sdk.v1) sees flight.mcap's channels advertised, subscribes, and
receives the messages the file's own builders make of the same numbers."""

import asyncio
import base64
import json
import struct

import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from helpers import random_state
from qpdrake.flight import build_diagram, fly
from qpdrake.model import dynamics
from qpdrake.model.state import StateLayout
from qpdrake.resolve import prepare
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.sim.flight_log import FlightChannels, body_poses, pose_row
from qpdrake.sim.live_log import (PUBLISH_HZ, LiveLog, LiveServerError, add_live_log,
                                  start_live_server)

TIMEOUT_S = 10.0      # the longest any exchange may take before the test fails


@pytest.fixture
def server():
    server, context = start_live_server(0)
    yield server, context
    server.stop()


def _rig(context, seed=3):
    """A LiveLog on constant inputs (a random state, tensions, commands, phase, modes) in a
    Simulator; returns (simulator, live, params, layout, inputs)."""
    params = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod").system.build()
    layout = StateLayout(2, True)
    rng = np.random.default_rng(seed)
    x = layout.pack(random_state(rng, 2))
    inputs = dict(true_state=x, measured_state=x + 1e-3, tension=np.array([0.11, 0.13]),
                  commands=rng.normal(size=8), phase=np.array([3.0]),
                  cable_taut=np.array([1.0, 0.0]))
    builder = DiagramBuilder()
    live = builder.AddSystem(LiveLog(params, layout, context,
                                     {name: len(v) for name, v in inputs.items()}))
    for name, value in inputs.items():
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), live.ports[name])
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    return simulator, live, params, layout, inputs


def _protobuf_class(name, schema_b64):
    files = list(descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64)).file)
    pool = descriptor_pool.DescriptorPool()
    while files:
        for fd in list(files):
            if all(dep not in [f.name for f in files] for dep in fd.dependency):
                pool.Add(fd)
                files.remove(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


async def _session(port, simulator, live, wanted=3):
    """Connect, read serverInfo and the advertisements, subscribe to /tf and /state/true,
    and flight-time-step the rig until ``wanted`` messages of each came; returns
    (serverInfo, {topic: channel}, {topic: [(log_time, payload)]})."""
    loop = asyncio.get_running_loop()
    end = loop.time() + TIMEOUT_S
    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1"]) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        info = json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT_S))
        channels = {}
        while len(channels) < len(live.channels.specs):
            message = json.loads(await asyncio.wait_for(ws.recv(), end - loop.time()))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
        subscriptions = {1: "/tf", 2: "/state/true"}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": k, "channelId": channels[topic]["id"]} for k, topic in subscriptions.items()]}))
        got = {topic: [] for topic in subscriptions.values()}
        while min(map(len, got.values())) < wanted:
            assert loop.time() < end, f"received only {({k: len(v) for k, v in got.items()})}"
            # Publish a frame (a subscription takes effect when the server has read it, so
            # the first frames may go to nobody), then take what has come.
            simulator.AdvanceTo(simulator.get_context().get_time() + 1.0 / PUBLISH_HZ)
            try:
                while True:
                    data = await asyncio.wait_for(ws.recv(), 0.05)
                    if isinstance(data, bytes) and data[0] == 1:        # message data
                        sub, log_time = struct.unpack_from("<IQ", data, 1)
                        got[subscriptions[sub]].append((log_time, data[13:]))
            except asyncio.TimeoutError:
                pass
    return info, channels, got


def test_a_client_sees_the_channels_and_the_messages_the_file_would_have(server):
    srv, context = server
    simulator, live, params, layout, inputs = _rig(context)
    info, channels, got = asyncio.run(_session(srv.port, simulator, live))
    assert info["op"] == "serverInfo"
    assert set(channels) == {"/tf", "/scene", "/state/true", "/state/measured", "/cables",
                             "/commands", "/phase", "/cable_modes"}
    assert (channels["/tf"]["schemaName"], channels["/tf"]["encoding"]) == \
        ("foxglove.FrameTransforms", "protobuf")
    assert (channels["/state/true"]["encoding"], channels["/state/true"]["schemaEncoding"]) == \
        ("json", "jsonschema")
    assert json.loads(channels["/state/true"]["metadata"]["columns"])[:4] == \
        ["x0_x", "x0_y", "x0_z", "q_0_x"]
    # The frames' values: the state's poses, by the mcap file's own builders too.
    FrameTransforms = _protobuf_class("foxglove.FrameTransforms", channels["/tf"]["schema"])
    x = inputs["true_state"]
    st = layout.unpack(x, inputs["cable_taut"])
    quads = dynamics.quad_positions(params.arrays(), st)
    file_side = FlightChannels(params, layout, live.widths)
    pose = pose_row(body_poses(layout, params.arrays(), x[None], inputs["cable_taut"][None]), 0)
    for log_time, payload in got["/tf"]:
        tf = FrameTransforms.FromString(payload)
        where = np.array([[f.translation.x, f.translation.y, f.translation.z]
                          for f in tf.transforms])
        assert [f.child_frame_id for f in tf.transforms] == ["payload", "quad0", "quad1"]
        np.testing.assert_array_equal(where[0], x[:3])
        np.testing.assert_allclose(where[1:], quads, rtol=0, atol=1e-12)
        assert payload == file_side.tf(log_time, pose)
    times = []
    for log_time, payload in got["/state/true"]:
        m = json.loads(payload)
        assert [m[c] for c in file_side.columns["true_state"]] == x.tolist()
        t = m["t"]
        times.append(t)
        # log time: the server's start on the unix clock plus the flight time
        assert log_time == live.start_ns + round(t * 1e9)
        assert payload == file_side.log("true_state", t, x)
    assert times == sorted(times) and len(set(times)) == len(times)
    assert all(abs(t * PUBLISH_HZ - round(t * PUBLISH_HZ)) < 1e-6 for t in times)


def test_a_busy_port_is_a_clear_error(server):
    srv, _ = server
    with pytest.raises(LiveServerError, match=f"127.0.0.1:{srv.port}.*--foxglove PORT"):
        start_live_server(srv.port)


def test_a_flight_publishes_its_channels_live(server):
    # Wired into a whole flight (assemble_flight's extras hook): every port connected, one
    # publish per 1/PUBLISH_HZ of flight time.
    _, context = server
    setup = prepare(load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod",
                                  "{simulation: {duration: 0.5}}"))
    parts = {}

    def extras(builder, vehicles, _human):
        parts["live"] = add_live_log(builder, setup, vehicles, context)

    flight = build_diagram(setup, extras=extras)
    live = parts["live"]
    # Every logger's signal, the loggers' own names (sim/simulate.py add_loggers).
    assert set(live.ports) == set(flight.loggers)
    _, logs, _ = fly(setup, progress=False, flight=flight)
    assert live.published == 16            # t = 0, 1/30, ..., 15/30 s
    assert logs["true_state"][1].shape == (51, StateLayout(setup.n, True).size)
