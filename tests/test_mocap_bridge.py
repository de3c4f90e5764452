"""The mocap bridge: motioncapture's mock backend -> signed ATT_POS_MOCAP, as the ground reads it."""

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from link_helpers import ENV, free_tcp_ports, free_udp_ports, link_text
from qpdrake.link import messages as msgs
from qpdrake.hwsim.server import feed_text
from qpdrake.link.mavwire import LinkConfigError, MavEndpoint, load_key
from qpdrake.bridges.mocap_bridge import (MocapBridge, MocapConfig, MocapSource, RigidBodyNames,
                                       load_mocap_config)
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

HERE = os.path.dirname(__file__)


def _scenario(folder):
    return load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", link_text(folder, 1.0))


class Ground:
    """The ground's socket, trusting only the scenario's mocap address and system id."""

    def __init__(self, scenario):
        hw = scenario.hardware
        host, port = hw.ground_address.split(":")
        mhost, mport = hw.mocap_address.split(":")
        self.ep = MavEndpoint((host, int(port)), {(mhost, int(mport)): {hw.mocap_system_id}},
                              system_id=255, key=load_key(hw.key_file))

    def poses(self, wait=0.05):
        time.sleep(wait)
        out = []
        for r in self.ep.poll():
            out.append((r.msg.get_srcComponent(), msgs.decode_pose(r.msg)))
        return out

    def close(self):
        self.ep.close()


POSES = {"rod": ([0.1, -0.2, 1.0], RollPitchYaw(0.0, 0.0, 0.3)),
         "pluto1": ([0.4, -0.2, 1.6], RollPitchYaw(0.05, -0.02, 0.3)),
         "pluto2": ([-0.2, -0.2, 1.6], RollPitchYaw(-0.05, 0.02, 0.3))}


def _mock_config(names=("rod", "pluto1", "pluto2"), **mocap):
    bodies = feed_text([(n, p, RotationMatrix(rpy).matrix()) for n, (p, rpy) in POSES.items()])
    return MocapConfig(mocap=MocapSource(backend="mock", options={"rigid_bodies": bodies},
                                         rate_hz=100, **mocap),
                       rigid_bodies=RigidBodyNames(payload=names[0], quads=list(names[1:])))


def test_mock_backend_poses_reach_the_ground_mapped_and_stamped(tmp_path):
    scenario = _scenario(str(tmp_path))
    ground = Ground(scenario)
    bridge = MocapBridge(scenario, _mock_config())
    try:
        t0 = time.monotonic()
        for _ in range(20):
            assert bridge.step()
        elapsed = time.monotonic() - t0
        got = ground.poses()
    finally:
        bridge.close()
        ground.close()
    # The mock paces itself at its frequency: 20 frames at 100 Hz.
    assert 0.15 < elapsed < 0.4, elapsed
    assert len(got) == 60
    stamps = {}
    for comp, (t, p, R) in got:
        name = {1: "rod", 2: "pluto1", 3: "pluto2"}[comp]
        p_true, rpy = POSES[name]
        # float32 on the mock's side and on the wire
        np.testing.assert_allclose(p, p_true, atol=1e-6)
        np.testing.assert_allclose(R, RotationMatrix(rpy).matrix(), atol=1e-6)
        stamps.setdefault(comp, []).append(t)
    # One capture time per frame, the same for every body, strictly increasing.
    assert stamps[1] == stamps[2] == stamps[3]
    assert np.all(np.diff(stamps[1]) > 0)
    assert abs(stamps[1][-1] - time.time()) < 1.0


def test_a_missing_body_is_not_sent_and_is_named(tmp_path, capsys):
    scenario = _scenario(str(tmp_path))
    ground = Ground(scenario)
    bridge = MocapBridge(scenario, _mock_config(names=("rod", "pluto1", "pluto3")))
    try:
        for _ in range(5):
            bridge.step()
        got = ground.poses()
    finally:
        bridge.close()
        ground.close()
    assert sorted({c for c, _ in got}) == [1, 2]
    assert bridge.summary()["bodies"]["pluto3"] == dict(body="quad 1", sent=0, missing=5,
                                                        invalid=0)
    err = capsys.readouterr().err
    assert "rigid body 'pluto3' (quad 1) not in the frame" in err
    assert "pluto1, pluto2, rod" in err          # what the mocap does have
    assert err.count("pluto3") == 1              # logged once, not every frame


def test_y_up_stream_is_turned_to_z_up(tmp_path):
    scenario = _scenario(str(tmp_path))
    ground = Ground(scenario)
    # A y-up stream: the rod 1 m up is at y = 1; a turn about the vertical is about y.
    Ry = RotationMatrix.MakeYRotation(0.4).matrix()
    cfg = _mock_config(up_axis="y")
    cfg.mocap.options["rigid_bodies"] = feed_text([("rod", [0.3, 1.0, -0.5], Ry),
                                                   ("pluto1", [0, 1.6, 0], np.eye(3)),
                                                   ("pluto2", [0, 1.6, 0], np.eye(3))])
    bridge = MocapBridge(scenario, cfg)
    try:
        bridge.step()
        got = dict(ground.poses())
    finally:
        bridge.close()
        ground.close()
    _, p, R = got[1]
    np.testing.assert_allclose(p, [0.3, 0.5, 1.0], atol=1e-6)       # x, -z, y
    np.testing.assert_allclose(R, RotationMatrix.MakeZRotation(0.4).matrix(), atol=1e-6)


def test_feed_stops_is_logged_stale_and_its_end(tmp_path, capsys):
    scenario = _scenario(str(tmp_path))
    feed_port = free_udp_ports(1)[0]
    cfg = _mock_config(feed_address=f"127.0.0.1:{feed_port}")
    ground = Ground(scenario)
    bridge = MocapBridge(scenario, cfg)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    text = cfg.mocap.options["rigid_bodies"]
    captured = []

    def send():
        captured.append(time.time() - 0.003)      # taken 3 ms before it is sent
        sender.sendto(f"{captured[-1]!r}\n{text}".encode(), ("127.0.0.1", feed_port))

    try:
        for _ in range(3):
            send()
            assert bridge.step()
        assert not bridge.step()                 # nothing for stale_after_s (0.1 s)
        assert not bridge.step()
        sender.sendto(b"not(a,frame", ("127.0.0.1", feed_port))   # no capture time
        bridge.step()
        send()
        assert bridge.step()
        got = ground.poses()
    finally:
        sender.close()
        bridge.close()
        ground.close()
    s = bridge.summary()
    # The malformed frame: counted, and nothing of it sent.
    assert s["frames"] == 5 and len(got) == 12 and s["bad_feed_frames"] == 1
    assert [b["missing"] for b in s["bodies"].values()] == [1, 1, 1]
    # Stamped with the capture times the feed gave, not the arrival times.
    stamps = sorted({t for comp, (t, _, _) in got if comp == 1})
    np.testing.assert_allclose(stamps, captured, atol=2e-6)
    assert len(s["stale_periods"]) == 1 and 0.2 <= s["stale_periods"][0]["duration_s"] < 0.5
    err = capsys.readouterr().err
    assert "no frame from mock" in err and "again after" in err and "seen again" in err


def test_unreachable_server_times_out_naming_backend_and_address(tmp_path):
    """motioncapture's Vicon client waits forever for a server that is not there."""
    text = link_text(str(tmp_path), 1.0)
    port = free_tcp_ports(1)[0]
    config = tmp_path / "vicon.yaml"
    config.write_text(f"mocap: {{backend: vicon, hostname: '127.0.0.1:{port}', "
                      "connect_timeout_s: 1.0}\nrigid_bodies: {payload: rod, quads: [a, b]}\n")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "qpdrake.cli", "mocap-bridge", "--scenario_name",
                        "two_quad_rod_airborne", "--scenario_text", text, "--config", str(config)],
                       capture_output=True, text=True, timeout=30, env=ENV)
    assert r.returncode == 2, r.stderr
    assert time.monotonic() - t0 < 15
    assert f"mocap vicon at '127.0.0.1:{port}': no answer within 1 s" in r.stderr


def test_config_errors_name_the_field(tmp_path):
    example = os.path.join(HERE, "..", "hardware", "mocap.example.yaml")
    cfg = load_mocap_config(example, 2)
    assert cfg.mocap.backend == "vicon" and cfg.rigid_bodies.quads == ["pluto1", "pluto2"]
    with pytest.raises(LinkConfigError, match="rigid_bodies.quads: 2 names for the scenario's 3"):
        load_mocap_config(example, 3)
    bad = tmp_path / "bad.yaml"
    for text, field in [("mocap: {backend: vikon, hostname: h}", "mocap.backend"),
                        ("mocap: {backend: vicon}", "mocap.hostname"),
                        ("mocap: {backend: mock, up_axis: x}", "mocap.up_axis"),
                        ("mocap: {backend: vicon, hostname: h, feed_address: '1.2.3.4:5'}",
                         "mocap.feed_address"),
                        ("mocap: {backend: mock, rate_hz: 0}", "mocap.rate_hz"),
                        ("mocap: {backend: mock, hostnme: h}", "hostnme")]:
        bad.write_text(text + "\nrigid_bodies: {payload: rod, quads: [a, b]}\n")
        with pytest.raises(LinkConfigError, match=field):
            load_mocap_config(str(bad), 2)
    bad.write_text("mocap: {backend: mock}\nrigid_bodies: {payload: a, quads: [a, b]}\n")
    with pytest.raises(LinkConfigError, match="distinct"):
        load_mocap_config(str(bad), 2)
    with pytest.raises(LinkConfigError, match="cannot read mocap config"):
        load_mocap_config(str(tmp_path / "none.yaml"), 2)


def test_frame_clock_rebuilds_capture_times_from_jittery_arrivals():
    from qpdrake.bridges.mocap_bridge import FrameClock
    rng = np.random.default_rng(3)
    captured = 1.7e9 + np.arange(300) * 0.01
    keep = rng.random(300) > 0.1                       # 10 % of the frames lost
    arrivals = captured + 0.002 + rng.uniform(0, 0.007, 300)     # 2 ms + up to 7 ms
    clock = FrameClock(100.0)
    stamps = np.array([clock.stamp(a) for a in arrivals[keep]])
    truth = captured[keep] + 0.002
    assert np.all(np.diff(stamps) > 0)
    # After the first second (the window has seen nearly unjittered frames), stamps sit on
    # the capture grid plus the least latency seen: within 0.3 ms, where arrivals spread 7.
    late = slice(np.searchsorted(captured[keep], captured[0] + 1.0), None)
    err = stamps[late] - truth[late]
    assert np.ptp(err) < 3e-4 and -1e-6 <= err.min() and err.max() < 5e-4, (np.ptp(err),
                                                                          err.min())
    assert np.std(np.diff(arrivals[keep])) > 2e-3       # what stamping on arrival gives
    # A wrong rate_hz (twice or half the stream's) never makes a stamp later than its
    # arrival or older than 3/4 of a (configured) period before it.
    for configured in (50.0, 200.0):
        wrong = FrameClock(configured)
        s = np.array([wrong.stamp(a) for a in arrivals])
        age = arrivals - s
        assert np.all(np.diff(s) > 0)
        assert age.min() >= 0 and age.max() <= 0.75 / configured + 0.007, (configured, age.max())
