"""flight.mcap (sim/flight_log.py): what a run writes, read with the mcap library itself and
decoded by its embedded schemas; read back by our reader (sim/logs.py) to the very numbers
logged; plotted again by `qpdrake plot` to the run's own metrics; its clear errors."""

import json
import os

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import Writer

from link_helpers import free_udp_ports
from qpdrake.cli import main
from qpdrake.flight import fly, write_outputs
from qpdrake.link import messages as msgs
from qpdrake.link.ground import hardware_records
from qpdrake.link.mavwire import mavlink
from qpdrake.model import dynamics
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.sim.flight_log import field_name, write_flight_log
from qpdrake.sim.logs import read_flight_log

# Take-off and landing, the envelope, hybrid cables, compiled engine: every logger there is
# in a simulation (phase, envelope, cable_taut, cable_jerks, commands_sent beside the rest).
NAME, TEXT = "two_quad_rod", "{simulation: {duration: 5.0}}"   # lifted by 4.5 s
JSON_TOPICS = {"/state/true": "true_state", "/state/measured": "measured_state",
               "/cables": "tension", "/commands": "commands", "/commands/sent": "commands_sent",
               "/phase": "phase", "/envelope": "envelope", "/cable_modes": "cable_taut",
               "/cable_jerks": "cable_jerks", "/cable_stretch": "cable_stretch"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, NAME, TEXT)
    flight, logs, info = fly(scenario, progress=False)
    folder = tmp_path_factory.mktemp("flight_log")
    metrics, _ = write_outputs(str(folder), scenario, NAME, flight, logs, info, replay=False)
    return dict(flight=flight, logs=logs, info=info, folder=folder, metrics=metrics,
                path=str(folder / "flight.mcap"))


def _raw(path):
    """(summary, {topic: [(log_time, data)]}, attachments, metadata) by the mcap library."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        messages = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            messages.setdefault(channel.topic, []).append((message.log_time, message.data))
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, attachments, metadata


def _protobuf_class(schema):
    """The message class of a protobuf channel's schema, from the FileDescriptorSet the
    file embeds (nothing of Foxglove's own is used to decode)."""
    files = list(descriptor_pb2.FileDescriptorSet.FromString(schema.data).file)
    pool = descriptor_pool.DescriptorPool()
    while files:                      # dependencies first, whatever the set's order
        for fd in list(files):
            if all(dep not in [f.name for f in files] for dep in fd.dependency):
                pool.Add(fd)
                files.remove(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_channels_schemas_and_counts(run):
    summary, messages, _, _ = _raw(run["path"])
    logs, k = run["logs"], len(run["logs"]["true_state"][0])
    by_topic = {c.topic: c for c in summary.channels.values()}
    expected = {"/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
                "/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf")}
    expected.update({topic: (f"qpdrake.{name}", "jsonschema", "json")
                     for topic, name in JSON_TOPICS.items()})
    assert set(by_topic) == set(expected)
    assert set(JSON_TOPICS.values()) == set(logs), "a logger without a channel of its own " \
        "(sim/flight_log.py LOG_TOPICS; else it goes to /logs/NAME)"
    for topic, (schema_name, schema_encoding, encoding) in expected.items():
        channel = by_topic[topic]
        schema = summary.schemas[channel.schema_id]
        assert (schema.name, schema.encoding, channel.message_encoding) == \
            (schema_name, schema_encoding, encoding), topic
    counts = summary.statistics.channel_message_counts
    assert k == 501
    for topic in JSON_TOPICS:
        assert counts[by_topic[topic].id] == len(messages[topic]) == k, topic
    assert len(messages["/tf"]) == k
    # /scene at 20 Hz of a 100 Hz log: every fifth sample from the first.
    assert len(messages["/scene"]) == len(range(0, k, 5)) == 101
    # Log time: the run's start on the unix clock plus each sample's flight time.
    start_ns = round(run["info"]["start_unix_s"] * 1e9)
    t = logs["true_state"][0]
    assert [lt for lt, _ in messages["/state/true"]] == [start_ns + round(x * 1e9) for x in t]
    assert [lt for lt, _ in messages["/scene"]] == [start_ns + round(x * 1e9) for x in t[::5]]


def test_the_file_is_in_log_time_order(run):
    with open(run["path"], "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times) and len(times) == len(JSON_TOPICS) * 501 + 501 + 101


def test_frame_transforms_decode_to_the_logged_positions(run):
    summary, messages, _, _ = _raw(run["path"])
    flight, logs = run["flight"], run["logs"]
    channel = next(c for c in summary.channels.values() if c.topic == "/tf")
    FrameTransforms = _protobuf_class(summary.schemas[channel.schema_id])
    t, X = logs["true_state"]
    taut = logs["cable_taut"][1]
    p = flight.params.arrays()
    for k in (0, 250, 500):
        tf = FrameTransforms.FromString(messages["/tf"][k][1])
        names = [(f.parent_frame_id, f.child_frame_id) for f in tf.transforms]
        assert names == [("world", "payload"), ("world", "quad0"), ("world", "quad1")]
        st = flight.layout.unpack(X[k], taut[k])
        where = np.array([[f.translation.x, f.translation.y, f.translation.z]
                          for f in tf.transforms])
        np.testing.assert_allclose(where[0], X[k, :3], rtol=0, atol=0)
        np.testing.assert_allclose(where[1:], dynamics.quad_positions(p, st), rtol=0,
                                   atol=1e-12)
        quat0 = X[k, flight.layout["quat0"]] / np.linalg.norm(X[k, flight.layout["quat0"]])
        r = tf.transforms[0].rotation
        np.testing.assert_allclose([r.w, r.x, r.y, r.z], quat0, rtol=0, atol=1e-15)
        stamp = tf.transforms[0].timestamp
        assert stamp.seconds * 10**9 + stamp.nanos == messages["/tf"][k][0]


def test_scene_draws_the_cables_between_quads_and_attachments(run):
    summary, messages, _, _ = _raw(run["path"])
    flight, logs = run["flight"], run["logs"]
    channel = next(c for c in summary.channels.values() if c.topic == "/scene")
    SceneUpdate = _protobuf_class(summary.schemas[channel.schema_id])
    X, taut = logs["true_state"][1], logs["cable_taut"][1]
    p = flight.params.arrays()
    first, last = (SceneUpdate.FromString(messages["/scene"][j][1]) for j in (0, -1))
    ids = [e.id for e in first.entities]
    assert ids == ["payload", "quad0", "quad1", "cable0", "cable1"]
    box = first.entities[0].cubes[0].size
    assert [box.x, box.y, box.z] == [2 * h for h in flight.params.payload.half_extents]
    disc = first.entities[1].cylinders[0].size
    assert disc.x == 2 * flight.params.quads[0].rotor_radius
    for scene, k in ((first, 0), (last, 500)):
        st = flight.layout.unpack(X[k], taut[k])
        ends = np.stack([dynamics.quad_positions(p, st), dynamics.attachment_points(p, st)], 1)
        for i in range(2):
            line = scene.entities[3 + i].lines[0]
            np.testing.assert_allclose([[q.x, q.y, q.z] for q in line.points], ends[i],
                                       rtol=0, atol=1e-12)
    # On the floor at the start every cable is slack (grey); lifting, taut (not grey).
    assert taut[0].tolist() == [0.0, 0.0] and taut[500].tolist() == [1.0, 1.0]
    for i in range(2):
        c0, c1 = first.entities[3 + i].lines[0].color, last.entities[3 + i].lines[0].color
        assert (c0.r, c0.g, c0.b) == pytest.approx((0.6, 0.6, 0.6))
        assert c1.r > 0 and c1.b < 1 and (c1.r, c1.g, c1.b) != pytest.approx((0.6, 0.6, 0.6))


def test_json_messages_are_named_numbers(run):
    _, messages, attachments, metadata = _raw(run["path"])
    flight, logs = run["flight"], run["logs"]
    names = [field_name(s) for s in flight.layout.names()]
    assert "q_1_x" in names and "quat0_w" in names and "quat_0_w" in names
    m = json.loads(messages["/state/true"][200][1])
    assert list(m) == ["t"] + names
    assert [m[f] for f in names] == logs["true_state"][1][200].tolist()
    c = json.loads(messages["/commands"][200][1])
    assert [c[f"quad1_{f}"] for f in ("roll", "pitch", "yaw", "thrust")] == \
        logs["commands"][1][200, 4:8].tolist()
    phase = json.loads(messages["/phase"][0][1])
    assert (phase["code"], phase["name"]) == (0.0, "ground")
    cables = json.loads(messages["/cables"][500][1])
    assert cables["cable1_tension"] == logs["tension"][1][500, 1] > 0.1
    assert cables["cable1_taut"] == 1
    assert np.linalg.norm([cables[f"cable0_d{a}"] for a in "xyz"]) == pytest.approx(1, abs=1e-12)
    envelope = json.loads(messages["/envelope"][10][1])
    assert set(envelope) == {"t", "lean", "lean_rate", "speed", "climb", "floor", "geofence",
                             "spacing", "payload_rate", "yaw_rate"}
    with open(run["folder"] / "scenario.yaml") as f:
        assert attachments["scenario.yaml"].data.decode() == f.read()
    head = metadata["qpdrake"]
    assert (head["n"], head["scenario"], json.loads(head["state_names"])) == \
        ("2", NAME, flight.layout.names())
    assert float(head["log_period_s"]) == pytest.approx(0.01, abs=1e-12)
    assert json.loads(metadata["metrics"]["json"]) == run["metrics"]


def test_our_reader_gives_back_the_very_logs(run):
    log = read_flight_log(run["path"])
    assert set(log.logs) == set(run["logs"])
    for name, (t, data) in run["logs"].items():
        t2, data2 = log.logs[name]
        assert np.array_equal(t, t2) and np.array_equal(data, data2), name
        assert data2.shape == data.shape and data2.dtype == data.dtype
    assert log.state_names == run["flight"].layout.names()
    with open(run["folder"] / "scenario.yaml") as f:
        assert log.scenario_text == f.read()
    with open(run["folder"] / "metrics.json") as f:
        assert log.metrics == json.load(f) == run["metrics"]
    assert log.n == 2 and log.mocap_frames is None and log.telemetry is None


def test_plot_makes_the_runs_plots_and_metrics_again(run, tmp_path, capsys):
    out = tmp_path / "plot"
    assert main(["plot", run["path"], "--output_dir", str(out)]) == 0
    for png in ("positions", "errors", "attitudes", "path3d", "tensions"):
        assert (out / f"{png}.png").stat().st_size > 10_000, png
    with open(out / "metrics.json") as f:
        again = json.load(f)
    with open(run["folder"] / "metrics.json") as f:
        assert again == json.load(f)
    assert again["max_cable_error"] == run["metrics"]["max_cable_error"] > 0


def test_a_bad_file_is_a_clear_error(run, tmp_path, capsys):
    with pytest.raises(ValueError, match="no such file"):
        read_flight_log(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not a flight log\n")
    with pytest.raises(ValueError, match=f"{text}: not an MCAP file"):
        read_flight_log(text)
    data = open(run["path"], "rb").read()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(ValueError, match=f"{cut}: a damaged or truncated MCAP file"):
        read_flight_log(cut)
    with open(run["path"], "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2      # in its zstd data
    flipped = bytearray(data)
    for k in range(middle, middle + 64):
        flipped[k] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=f"{bad}: a damaged or truncated MCAP file"):
        read_flight_log(bad)
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("robot", {"name": "not ours"})
        w.finish()
    with pytest.raises(ValueError, match="not a qpdrake flight log"):
        read_flight_log(other)
    # ... and `qpdrake plot` says so in one line, status 2.
    assert main(["plot", str(cut), "--output_dir", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"qpdrake plot: {cut}: a damaged or truncated") and \
        "Traceback" not in err


def test_hardware_records_and_odd_numbers_round_trip(run, tmp_path):
    """What only a hardware run has (link health with NaN and infinity, the mocap frames and
    telemetry the ground's link recorded), through the link's own records into the file."""
    from qpdrake.link.hardware_vehicles import HardwareVehicles
    key = tmp_path / "key"
    key.write_text(os.urandom(32).hex())
    os.chmod(key, 0o600)
    ports = free_udp_ports(4)
    text = ("{vehicles: hardware, hardware: {key_file: '%s', ground_address: '127.0.0.1:%d', "
            "mocap_address: '127.0.0.1:%d', drones: [{address: '127.0.0.1:%d', system_id: 1}, "
            "{address: '127.0.0.1:%d', system_id: 2}]}}" % (key, *ports))
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text)
    hv = HardwareVehicles(scenario.system.build(), scenario.hardware, scenario.link_rates())
    link = hv.ground_link
    link.open()
    secret = bytes.fromhex(key.read_text())

    def signed(system, component, msg):
        mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        mav.signing.secret_key, mav.signing.sign_outgoing = secret, True
        mav.signing.link_id = system
        signed.stamp += 1
        mav.signing.timestamp = signed.stamp
        return msg.pack(mav)

    from qpdrake.link.mavwire import signing_timestamp
    signed.stamp = signing_timestamp()
    try:
        R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])    # yaw 90 deg
        sent = [(1_000_000, 0.1), (1_030_000, 0.2), (1_020_000, 0.3)]  # 2 lost, a late one
        for usec, arrival in sent:
            data = signed(250, msgs.PAYLOAD_COMPONENT, msgs.pose(usec, [0.5, 0.25, 1.0], R))
            link.handle(link.endpoint.accept(data, link.mocap, arrival))
        drone = link.links[1][0]
        for msg, arrival in ((msgs.drone_heartbeat(True), 0.4), (msgs.drone_heartbeat(True), 0.5),
                             (mavlink.MAVLink_statustext_message(4, b"tcp drop", 0, 0), 0.6),
                             (mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 3712, -1, -1, 0, 0,
                                                                 0, 0, 0, 0), 0.7)):
            link.handle(link.endpoint.accept(signed(2, 1, msg), drone, arrival))
        frames, telemetry = link.records()
    finally:
        link.close()
    assert [(f[0], f[1], f[4], f[5], f[6]) for f in frames] == \
        [(0, usec * 1e-6, arrival, gap, stale)
         for (usec, arrival), gap, stale in zip(sent, (0, 2, 0), (False, False, True))]
    # The repeated heartbeat is no change; the text and the battery are.
    assert [(e[0], e[1], e[2]) for e in telemetry] == \
        [(0.4, 1, "heartbeat"), (0.6, 1, "statustext"), (0.7, 1, "battery")]
    records = hardware_records(frames, telemetry, wall0=0.05, unix0=1000.0)
    m = records["mocap_frames"]
    np.testing.assert_allclose(m["t"], [0.05, 0.15, 0.25], atol=1e-15)
    np.testing.assert_allclose(m["arrival_unix_s"], [1000.05, 1000.15, 1000.25], atol=1e-9)
    np.testing.assert_allclose(m["quaternion"][0], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)],
                               atol=1e-6)          # float32 on the wire
    np.testing.assert_allclose(m["position"][0], [0.5, 0.25, 1.0], atol=1e-6)
    assert m["gap"].tolist() == [0, 2, 0] and m["stale"].tolist() == [False, False, True]
    tele = records["telemetry"]
    assert tele["kind"].tolist() == ["heartbeat", "statustext", "battery"]
    assert tele["armed"][0] == 1.0 and tele["text"][1] == "tcp drop"
    assert tele["battery_v"][2] == 3.712 and np.isnan(tele["battery_v"][0])

    logs = dict(run["logs"])
    t = logs["true_state"][0]
    health = ["payload.frame_age_s", "drone 0.battery_v", "latency_s"]
    odd = np.tile([np.inf, np.nan, -np.inf], (len(t), 1))
    odd[5] = [0.25, 12.0, -3.5]
    logs["link_health"] = (t, odd)
    crashed = logs["true_state"][1].copy()
    crashed[-2:] = np.nan                   # a non-finite state ends a run: still written
    logs["true_state"] = (t, crashed)
    path = str(tmp_path / "hardware.mcap")
    write_flight_log(path, run["flight"].params, run["flight"].layout, logs, health_names=health,
                     records=records, start_unix_s=1000.0)
    log = read_flight_log(path)
    assert np.array_equal(log.logs["link_health"][1], odd, equal_nan=True)
    assert np.isposinf(log.logs["link_health"][1][0, 0]) and log.health_names == health
    assert np.array_equal(log.logs["true_state"][1], crashed, equal_nan=True)
    for key_, value in m.items():
        assert np.array_equal(log.mocap_frames[key_], value), key_
    for key_, value in tele.items():
        assert np.array_equal(log.telemetry[key_], value, equal_nan=value.dtype.kind == "f"), key_
    _, messages, _, _ = _raw(path)
    frame = json.loads(messages["/mocap/frames"][1][1])
    assert frame["latency_s"] == m["arrival_unix_s"][1] - m["capture_s"][1] > 998
    assert frame["body_name"] == "payload" and frame["gap"] == 2
    assert messages["/mocap/frames"][0][0] == round(1000.05 * 1e9)
    health_msg = json.loads(messages["/link_health"][0][1])
    assert (health_msg["payload_frame_age_s"], health_msg["drone_0_battery_v"]) == \
        ("Infinity", "NaN")


def test_hwsim_writes_its_truth_as_a_flight_log(tmp_path):
    # hwsim's own log (no realtime run here: its buffers filled by hand, as its loop does).
    from link_helpers import link_text
    from qpdrake.hwsim.server import Hwsim
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, NAME, link_text(str(tmp_path), 5))
    sim = Hwsim(scenario)
    try:
        ph = sim.physics
        for k in range(7):
            sim.log_t.append(0.01 * k)
            sim.log_x.append(ph.x + 1e-3 * k)
            sim.log_taut.append(ph.taut.copy())
            sim.log_tension.append(ph.tension + 0.1 * k)
            sim.log_commands.append(ph.commands + k)
        sim.start_unix_s = 1.7e9
        sim.write(str(tmp_path / "out"))
    finally:
        sim.close()
    log = read_flight_log(tmp_path / "out" / "flight.mcap")
    assert log.metadata["source"] == "hwsim" and log.metrics is None
    assert json.loads(log.records["hwsim"]["json"]) == json.loads(
        (tmp_path / "out" / "hwsim.json").read_text())
    assert np.array_equal(log.logs["true_state"][1], np.array(sim.log_x))
    assert np.array_equal(log.logs["commands"][1], np.array(sim.log_commands))
    assert np.array_equal(log.logs["tension"][0], np.array(sim.log_t))
    assert set(log.logs) == {"true_state", "tension", "cable_taut", "commands"}
    assert log.scenario_text.startswith("hwsim:")
    _, messages, _, _ = _raw(str(tmp_path / "out" / "flight.mcap"))
    assert messages["/tf"][3][0] == round(1.7e9 * 1e9) + round(0.03 * 1e9)
