"""Every decoder on the wire, fuzzed: nothing raises out of the loop, nothing malformed is acted on.

The default run tries QPDRAKE_FUZZ_EXAMPLES (5 000) cases per test, derandomised so CI
is repeatable. The long run (docs/hardware.md) draws fresh random cases:

    QPDRAKE_FUZZ_EXAMPLES=200000 QPDRAKE_FUZZ_RANDOM=1 .venv/bin/python -m pytest tests/test_link_fuzz.py
"""

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qpdrake.link import messages as msgs
from qpdrake.link.hardware_vehicles import HardwareVehicles
from qpdrake.hwsim.server import Hwsim
from qpdrake.link.mavwire import mavlink, signing_timestamp
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

EXAMPLES = int(os.environ.get("QPDRAKE_FUZZ_EXAMPLES", "5000"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                derandomize=not os.environ.get("QPDRAKE_FUZZ_RANDOM"),
                suppress_health_check=list(HealthCheck))

floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
u8, u16, u32 = (st.integers(0, 2**b - 1) for b in (8, 16, 32))


@pytest.fixture(scope="module")
def link(tmp_path_factory):
    """A ground HardwareVehicles (its link open) and an hwsim, on free loopback ports."""
    folder = tmp_path_factory.mktemp("fuzz")
    key = folder / "key"
    key.write_text(os.urandom(32).hex())
    os.chmod(key, 0o600)
    text = ("{vehicles: hardware, hardware: {key_file: '%s', ground_address: '127.0.0.1:24550', "
            "mocap_address: '127.0.0.1:24570', drones: [{address: '127.0.0.1:24561', "
            "system_id: 1}, {address: '127.0.0.1:24562', system_id: 2}]}}" % key)
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text)
    params = scenario.system.build()
    hv = HardwareVehicles(params, scenario.hardware, scenario.link_rates())
    hv.ground_link.open()
    sim = Hwsim(scenario)
    yield hv, sim, bytes.fromhex(key.read_text())
    hv.ground_link.close()
    sim.close()


def _signed(key, system, component, msg, link_id=1):
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp() + _signed.count
    _signed.count += 1
    return msg.pack(mav)


_signed.count = 0


def _ground_view(hv):
    """What the ground believes: every body's newest pose and every drone's state."""
    return ([(b.t, None if b.p is None else tuple(b.p)) for b in hv.ground_link.bodies],
            tuple(hv.ground_link.reported_armed), tuple(hv.supervisor.modes))


# --- raw bytes ---------------------------------------------------------------------


@FUZZ
@given(data=st.binary(max_size=320), source=st.sampled_from(["mocap", "drone", "foreign"]))
def test_random_datagrams_never_raise_and_are_never_believed(link, data, source):
    hv, sim, _ = link
    addr = {"mocap": hv.ground_link.mocap, "drone": hv.ground_link.links[0][0],
            "foreign": ("127.0.0.1", 9)}[source]
    before = _ground_view(hv)
    got = hv.ground_link.endpoint.accept(data, addr, 0.0)
    hv.ground_link.handle(got)
    assert got == [] and _ground_view(hv) == before
    fw = sim.firmware[0]
    state = (fw.armed, fw.setpoint)
    assert sim.deliver(0, data, hv.ground_link.ground, 0.0) is False
    assert (fw.armed, fw.setpoint) == state


def _valid_frames(key):
    return [_signed(key, 250, 1, msgs.pose(1, [0, 0, 1], np.eye(3)), 250),
            _signed(key, 1, 1, msgs.drone_heartbeat(True), 1),
            _signed(key, 255, 190, msgs.setpoint(1, 0.1, 0.0, 0.0, 0.5), 0),
            _signed(key, 255, 190, msgs.arm_command(1, True), 0)]


@FUZZ
@given(which=st.integers(0, 3), edits=st.lists(st.tuples(st.integers(0, 400), u8,
                                                         st.sampled_from("fid")), min_size=1,
                                              max_size=4))
def test_edited_signed_frames_are_rejected(link, which, edits):
    """Flip, insert or delete bytes of genuine frames: no edit that changes them is accepted."""
    hv, sim, key = link
    frame = _valid_frames(key)[which]
    data = bytearray(frame)
    for pos, byte, op in edits:
        pos %= len(data) + 1
        if op == "f" and pos < len(data):
            data[pos] ^= byte or 1
        elif op == "i":
            data[pos:pos] = bytes([byte])
        elif op == "d" and pos < len(data):
            del data[pos]
    if bytes(data) == frame:
        return
    before = _ground_view(hv)
    source = hv.ground_link.mocap if which == 0 else hv.ground_link.links[0][0]
    hv.ground_link.handle(hv.ground_link.endpoint.accept(bytes(data), source, 0.0))
    assert _ground_view(hv) == before
    fw = sim.firmware[0]
    state = (fw.armed, fw.setpoint)
    assert sim.deliver(0, bytes(data), hv.ground_link.ground, 0.0) is False
    assert (fw.armed, fw.setpoint) == state


# --- well-formed, signed, with any values ------------------------------------------


@FUZZ
@given(time_usec=st.integers(0, 2**64 - 1), q=st.lists(floats, min_size=4, max_size=4),
       xyz=st.lists(floats, min_size=3, max_size=3), component=u8)
def test_any_signed_pose_is_checked_before_use(link, time_usec, q, xyz, component):
    hv, _, key = link
    msg = mavlink.MAVLink_att_pos_mocap_message(time_usec, q, *xyz)
    data = _signed(key, hv.settings.mocap_system_id, component, msg, 250)
    hv.ground_link.handle(hv.ground_link.endpoint.accept(data, hv.ground_link.mocap, 0.0))
    for b in hv.ground_link.bodies:
        if b.p is not None:
            assert np.all(np.isfinite(b.p)) and np.abs(b.p).max() <= 1000.0
            assert np.allclose(b.R.T @ b.R, np.eye(3), atol=1e-6)
    st_ = hv.estimate()
    if st_ is not None:
        assert np.all(np.isfinite(hv.layout.pack(st_)))


@FUZZ
@given(kind=st.sampled_from(["setpoint", "command"]), target=u8, mask=u8,
       q=st.lists(floats, min_size=4, max_size=4), thrust=floats, command=u16,
       params=st.lists(floats, min_size=7, max_size=7), stamp=u32)
def test_any_signed_command_leaves_the_firmware_sane(link, kind, target, mask, q, thrust,
                                                     command, params, stamp):
    hv, sim, key = link
    if kind == "setpoint":
        msg = mavlink.MAVLink_set_attitude_target_message(stamp, target, 1, mask, q, 0, 0, 0,
                                                          thrust)
    else:
        msg = mavlink.MAVLink_command_long_message(target, 1, command, 0, *params)
    sim.deliver(0, _signed(key, 255, 190, msg, 0), hv.ground_link.ground, 0.0)
    fw = sim.firmware[0]
    out = fw.output(0.0, 0.0)
    assert np.all(np.isfinite(out))
    limit = math.radians(fw.quad.max_tilt_deg) + 1e-12
    assert abs(out[0]) <= limit and abs(out[1]) <= limit
    assert 0.0 <= out[3] <= fw.quad.max_thrust
    if fw.setpoint is not None:
        assert np.all(np.isfinite(fw.setpoint)) and 0.0 <= fw.setpoint[3] <= 1.0
    if fw.armed:         # only a well-formed arm command for this drone arms it
        assert any(e[2] == "armed" for e in fw.events)


def test_heartbeats_with_any_flags_only_change_the_reported_arming(link):
    hv, _, key = link
    rng = np.random.default_rng(0)
    for _ in range(500):
        msg = mavlink.MAVLink_heartbeat_message(*rng.integers(0, 256, 5).tolist(), 3)
        before = hv.ground_link.reported_armed[0]
        hv.ground_link.handle(hv.ground_link.endpoint.accept(_signed(key, 1, 1, msg, 1), hv.ground_link.links[0][0],
                                               0.0))
        if msg.type == mavlink.MAV_TYPE_GCS:          # a GCS heartbeat says nothing of arming
            assert hv.ground_link.reported_armed[0] == before
        else:
            assert hv.ground_link.reported_armed[0] == bool(msg.base_mode
                                                     & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
