"""The PlutoX bridge against the Pluto-speaking simulator, in one process on a hand clock.

Real loopback sockets on both sides (TCP to the simulated PlutoX, signed UDP to a
stand-in ground station), the clock moved by hand, so every timing rule is checked
exactly: arming by AUX4, receiver loss at 0.5 s, the bridge's own landing at 0.3 s,
TCP drop and reconnect, sticks always in range.
"""

import math
import os
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from link_helpers import free_tcp_ports, free_udp_ports
from qpdrake.link import messages as msgs
from qpdrake.bridges import msp
from qpdrake.link.mavwire import MavEndpoint
from qpdrake.bridges.pluto_bridge import PlutoBridge
from qpdrake.bridges.pluto_profile import PlutoProfile, PlutoProfileError, load_pluto_profile
from qpdrake.hwsim.pluto_firmware import FAILSAFE_HOLD_S, FAILSAFE_THROTTLE_US, RC_LOSS_S, PlutoFirmware
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

HERE = os.path.dirname(__file__)
PROFILE_FILE = os.path.join(HERE, "..", "hardware", "profiles", "plutox.yaml")
QUAD = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne").system.build().quads[0]


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


class Sensors:
    """What the simulated drone's IMU and barometer read (set by the test)."""

    def __init__(self):
        self.roll = self.pitch = self.yaw = self.vz = 0.0

    def __call__(self):
        return self.roll, self.pitch, self.yaw, self.vz


def _settle():
    time.sleep(0.003)       # loopback delivery


class Client:
    """A bare MSP client: what a test sends the simulated firmware, byte for byte."""

    def __init__(self, fw):
        self.sock = socket.create_connection(fw.address, timeout=1)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)   # as the bridge does
        self.parser = msp.MspParser()

    def send(self, data, fw, now):
        self.sock.sendall(data)
        _settle()
        fw.poll(now, 0.0)

    def replies(self):
        _settle()
        self.sock.setblocking(False)
        try:
            return self.parser.feed(self.sock.recv(65536))
        except BlockingIOError:
            return []
        finally:
            self.sock.setblocking(True)


def _rc(roll=1500, pitch=1500, throttle=1000, yaw=1500, aux4=1500):
    return struct.pack("<8H", roll, pitch, throttle, yaw, 1000, 1000, 1000, aux4)


@pytest.fixture
def fw():
    sensors = Sensors()
    f = PlutoFirmware(0, QUAD, PlutoProfile(), ("127.0.0.1", free_tcp_ports(1)[0]), sensors,
                      battery_v=3.9)
    f.sensors = sensors
    yield f
    f.close()


def test_firmware_arms_by_aux4_only_with_throttle_low(fw):
    c = Client(fw)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1500)), fw, 0.0)
    assert not fw.armed and fw.counts["arming_refused"] == 1
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1000)), fw, 0.01)
    assert fw.armed
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1000, aux4=1200)), fw, 0.02)
    assert not fw.armed
    assert np.all(fw.output(0.03, 0.0) == 0)
    assert [e[2] for e in fw.events][-2:] == ["armed (AUX4)", "disarmed (AUX4)"]


def test_firmware_flies_the_sticks_and_ignores_bad_frames(fw):
    p = PlutoProfile()
    assert (p.angle_us_per_deg, p.yaw_rate_us_per_deg_s, p.hover_throttle_us) == (25, 2.5, 1550)
    c = Client(fw)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc()), fw, 0.0)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(roll=1600, pitch=1450, throttle=1550)), fw, 0.01)
    out = fw.output(0.01, 0.0)
    # 100 us right of centre at 25 us/deg banks 4 deg right; 50 us back raises the nose 2.
    assert out[0] == pytest.approx(math.radians(4.0))
    assert out[1] == pytest.approx(math.radians(-2.0))
    # The hover throttle gives the hover thrust: what the tethered calibration defines.
    assert out[3] == pytest.approx(p.hover_thrust_fraction * QUAD.max_thrust)
    # A checksum error: never acted on, counted.
    bad = bytearray(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1900)))
    bad[-1] ^= 0x01
    c.send(bytes(bad), fw, 0.02)
    assert fw.parser.bad_checksum == 1 and fw.rc[2] == 1550
    # A size that does not match MSP_SET_RAW_RC's 16 bytes, and a roll outside 885-2115
    # (receiver loss): not applied either.
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1900)[:14]), fw, 0.03)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(roll=800, throttle=1900)), fw, 0.04)
    assert fw.counts["rc_invalid"] == 2 and fw.rc[2] == 1550
    # A yaw stick right of centre turns clockwise (yaw falls in the z-up world).
    fw.output(0.05, 0.0)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1550, yaw=1600)), fw, 0.05)
    yaw = fw.output(0.55, 0.0)[2]
    # 100 us at 2.5 us per deg/s: 40 deg/s clockwise, for 0.5 s.
    assert yaw == pytest.approx(-math.radians(20.0))


def test_firmware_receiver_loss_after_half_a_second(fw):
    p = PlutoProfile()
    c = Client(fw)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc()), fw, 0.0)
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(roll=1700, throttle=1700)), fw, 0.1)
    flying = fw.output(0.1, 0.5)
    assert flying[0] > 0 and flying[3] > p.hover_thrust_fraction * QUAD.max_thrust
    # The last sticks are held until the loss is declared ...
    np.testing.assert_array_equal(fw.output(0.1 + RC_LOSS_S - 0.01, 0.5), flying)
    out = fw.output(0.1 + RC_LOSS_S + 0.01, 0.6)
    assert fw.mode == "failsafe" and out[0] == 0 and out[1] == 0
    assert out[3] == pytest.approx(p.thrust_fraction(FAILSAFE_THROTTLE_US) * QUAD.max_thrust)
    assert "receiver-loss failsafe" in fw.events[-1][2]
    # Valid sticks give control back; silence again, for 20 s, disarms.
    c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1700)), fw, 1.0)
    assert fw.mode == "normal"
    fw.output(1.0 + RC_LOSS_S + 0.01, 1.0)
    assert fw.armed
    fw.output(1.0 + RC_LOSS_S + FAILSAFE_HOLD_S + 0.02, 21.0)
    assert not fw.armed and fw.events[-1][2] == "failsafe: disarmed"


def test_firmware_answers_requests(fw):
    fw.sensors.roll, fw.sensors.pitch, fw.sensors.yaw = math.radians(10), math.radians(-5), \
        math.radians(30)
    c = Client(fw)
    c.send(msp.request(msp.MSP_ATTITUDE) + msp.request(msp.MSP_ANALOG) + msp.request(1), fw, 0)
    replies = {f.cmd: f for f in c.replies()}
    assert msp.decode_attitude(replies[msp.MSP_ATTITUDE].payload) == (10.0, -5.0, 330.0)
    assert msp.decode_analog(replies[msp.MSP_ANALOG].payload)[0] == pytest.approx(3.9)
    assert replies[1].direction == msp.ERROR and fw.counts["unknown_commands"] == 1


# --- the bridge ----------------------------------------------------------------------


class Rig:
    """Ground stand-in <-signed UDP-> PlutoBridge <-TCP-> PlutoFirmware, one hand clock."""

    def __init__(self, profile=None, battery_v=3.9):
        self.clock = Clock()
        self.sensors = Sensors()
        ground_port, drone_port = free_udp_ports(2)
        self.ground_addr, drone_addr = ("127.0.0.1", ground_port), ("127.0.0.1", drone_port)
        key = os.urandom(32)
        self.profile = profile or PlutoProfile()
        self.fw = PlutoFirmware(0, QUAD, self.profile, ("127.0.0.1", free_tcp_ports(1)[0]),
                                self.sensors, battery_v=battery_v)
        self.bridge = PlutoBridge(0, self.profile, drone_addr, 1, self.ground_addr, key,
                                  self.fw.address, clock=self.clock)
        self.ground = MavEndpoint(self.ground_addr, {self.bridge.endpoint.address: {1}},
                                  system_id=255, component_id=190, key=key, link_id=0)
        self.heard = []
        self.stamp = 0

    def step(self, dt=0.02, setpoint=None, command=None):
        """Advance the clock one bridge period; optionally the ground sends first."""
        self.clock.t += dt
        if command is not None:
            self.ground.send(msgs.arm_command(1, command == "arm", force=command == "force"),
                             self.bridge.endpoint.address)
        if setpoint is not None:
            self.stamp += 20
            self.ground.send(msgs.setpoint(1, *setpoint, time_boot_ms=self.stamp),
                             self.bridge.endpoint.address)
        _settle()
        self.bridge.tick(self.clock.t)
        _settle()
        self.fw.poll(self.clock.t, 0.0)
        self.heard += [r.msg for r in self.ground.poll()]

    def fly(self, seconds, setpoint, dt=0.02):
        for _ in range(round(seconds / dt)):
            self.step(dt, setpoint)

    def texts(self):
        return [m.text for m in self.heard if m.get_type() == "STATUSTEXT"]

    def heartbeats(self):
        return [msgs.decode_heartbeat(m) for m in self.heard if m.get_type() == "HEARTBEAT"]

    def close(self):
        self.bridge.close()
        self.fw.close()
        self.ground.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


SETPOINT = (0.1, -0.05, 0.0, 0.6)


def test_bridge_arms_with_throttle_low_then_flies_the_setpoints(rig):
    rig.step()                                   # connects
    rig.step(command="arm", setpoint=SETPOINT)
    assert rig.fw.armed, rig.fw.events           # armed: the bridge held the throttle low
    assert rig.fw.rc[2] == rig.profile.stick_min_us
    rig.fly(0.2, SETPOINT)                       # inside the 0.3 s arm hold
    assert not any(hb[0] for hb in rig.heartbeats())
    assert not rig.fw.ready()
    rig.fly(0.3, SETPOINT)
    assert rig.heartbeats()[-1] == (True, False) and rig.fw.ready()
    out = rig.fw.output(rig.clock.t, 1.0)
    p = rig.profile
    # Through the sticks and back: within one microsecond of stick.
    assert abs(out[0] - SETPOINT[0]) <= math.radians(0.5 / p.angle_us_per_deg) + 1e-12
    assert abs(out[1] - SETPOINT[1]) <= math.radians(0.5 / p.angle_us_per_deg) + 1e-12
    step = (1 - p.hover_thrust_fraction) / (p.max_throttle_us - p.hover_throttle_us)
    assert abs(out[3] / QUAD.max_thrust - SETPOINT[3]) <= step
    assert rig.fw.counts["rc_invalid"] == 0 and rig.fw.parser.bad_checksum == 0
    # Attitude and battery come back to the ground on the wire.
    rig.sensors.roll = math.radians(12)
    rig.fly(0.6, SETPOINT)
    att = [m for m in rig.heard if m.get_type() == "ATTITUDE"][-1]
    assert att.roll == pytest.approx(math.radians(12), abs=math.radians(0.1))
    volts = [m.voltage_battery for m in rig.heard if m.get_type() == "SYS_STATUS"]
    assert volts and volts[-1] == 3900


def test_bridge_sends_at_its_rate_and_disarms_on_command(rig):
    rig.step()
    rig.step(command="arm", setpoint=SETPOINT)
    before = rig.fw.counts["rc_frames"]
    rig.fly(1.0, SETPOINT)
    assert rig.fw.counts["rc_frames"] - before == 50           # 50 Hz on the bridge's clock
    rig.step(command="force")
    assert not rig.fw.armed
    assert "disarmed by the ground (forced)" in rig.texts()


def test_bridge_lands_before_the_firmware_failsafe(rig):
    rig.step()
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(1.0, SETPOINT)
    last = rig.clock.t
    while rig.bridge.landing is None:
        rig.step()
        assert rig.clock.t - last < 0.35
    assert rig.clock.t - last >= rig.profile.ground_link_timeout_s
    rig.step()
    assert rig.fw.mode == "landing" and rig.fw.counts["land_commands"] == 1
    for _ in range(100):                          # 2 s more with the ground silent
        rig.step()
    assert rig.fw.mode == "landing" and rig.fw.armed
    assert not any("failsafe" in e[2] for e in rig.fw.events)
    assert any(t.startswith("landing: no setpoint") for t in rig.texts())
    assert rig.heartbeats()[-1] == (True, True)    # the ground sees it in failsafe
    # The landing is latched: setpoints coming back do not lift the drone again ...
    rig.fly(0.5, SETPOINT)
    assert rig.bridge.landing is not None
    assert rig.fw.rc[2] == rig.profile.throttle_us(0.9 * rig.profile.hover_thrust_fraction)
    # ... until the ground disarms.
    rig.step(command="disarm")
    assert not rig.fw.armed and rig.bridge.landing is None


def test_bridge_disarms_its_own_landing_after_land_disarm_s(rig):
    """The ground gone for good: the drone lands itself and the bridge disarms it once the
    landing has lasted land_disarm_s (it is on the floor by then), and says so."""
    rig.step()
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(1.0, SETPOINT)
    while rig.bridge.landing is None:
        rig.step()
    began = rig.clock.t
    while rig.fw.armed and rig.clock.t - began < rig.profile.land_disarm_s + 1.0:
        rig.step()
    assert not rig.fw.armed and rig.bridge.landing is None
    assert rig.profile.land_disarm_s <= rig.clock.t - began <= rig.profile.land_disarm_s + 0.2
    assert any(t.startswith("landed: disarmed after") for t in rig.texts())


def test_bridge_reconnects_after_a_tcp_drop_within_the_failsafe_delay(rig):
    rig.step()
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(1.0, SETPOINT)
    rig.fw.drop_connection(1.0)
    dropped = rig.clock.t
    while rig.fw.counts["connections"] < 2:
        rig.step(setpoint=SETPOINT)
        assert rig.clock.t - dropped < 0.3
    rig.fly(0.2, SETPOINT)
    assert rig.fw.armed and rig.fw.mode == "normal"
    assert rig.bridge.pluto.drops == 1 and len(rig.bridge.pluto.outages) == 1
    texts = rig.texts()
    assert any("dropped" in t for t in texts) and any(t.startswith("reconnected") for t in texts)


def test_bridge_retries_an_absent_drone_without_blocking(rig):
    rig.fw.close()                         # nothing listens: refused at once, then back-off
    t0 = time.perf_counter()
    for _ in range(20):
        rig.clock.t += 0.02
        rig.bridge.tick(rig.clock.t)
    assert time.perf_counter() - t0 < 1.0
    assert not rig.bridge.pluto.connected()
    fails = [t for t in rig.bridge.events if "cannot reach" in t[2]]
    assert len(fails) == 1                 # logged once per reason, not on every retry
    rig.fw = PlutoFirmware(0, QUAD, rig.profile, rig.fw.address, rig.sensors)
    for _ in range(150):                   # back-off is at most 2 s
        rig.step()
        if rig.bridge.pluto.connected():
            break
    assert rig.bridge.pluto.connected()


def test_low_battery_lands():
    r = Rig(battery_v=3.2)
    try:
        r.step()
        r.step(command="arm", setpoint=SETPOINT)
        r.fly(1.0, SETPOINT)
        assert r.bridge.landing and "battery 3.2 V" in r.bridge.landing
        assert r.fw.mode == "landing"
    finally:
        r.close()


@settings(max_examples=int(os.environ.get("QPDRAKE_FUZZ_EXAMPLES", 2000)), deadline=None,
          derandomize=not os.environ.get("QPDRAKE_FUZZ_RANDOM"))
@given(st.tuples(*[st.floats(allow_nan=False, width=32)] * 3),
       st.floats(0, 1), st.floats(allow_nan=False, allow_infinity=False, width=32),
       st.booleans())
def test_sticks_never_leave_the_safe_range(angles, thrust, yaw_measured, armed):
    p = PlutoProfile()
    sticks = p.to_sticks(*angles, thrust, yaw_measured, armed=armed)
    assert len(sticks) == 8 and all(isinstance(v, int) for v in sticks)
    assert all(p.stick_min_us <= v <= p.stick_max_us for v in sticks)
    if armed:
        assert p.idle_throttle_us <= sticks[2] <= p.max_throttle_us
        assert sticks[4:] == [p.stick_min_us, p.stick_min_us, p.althold_off_aux3_us,
                              p.arm_aux4_us]
        assert abs(sticks[0] - p.center_us) <= p.max_angle_deg * p.angle_us_per_deg + 0.5
    msp.set_raw_rc(sticks, p.stick_min_us, p.stick_max_us)   # never refused


def test_profiles_load_and_errors_name_the_field(tmp_path):
    p = load_pluto_profile(PROFILE_FILE)
    assert p.send_rate_hz >= 45 and p.ground_link_timeout_s < RC_LOSS_S
    assert p == PlutoProfile()            # the built-in estimates are the packaged profile's
    bad = tmp_path / "bad.yaml"
    bad.write_text("ground_link_timeout_s: 0.6\n")
    with pytest.raises(PlutoProfileError, match="ground_link_timeout_s"):
        load_pluto_profile(str(bad))
    bad.write_text("send_rate_hz: 30\n")
    with pytest.raises(PlutoProfileError, match="send_rate_hz"):
        load_pluto_profile(str(bad))
    bad.write_text("althold_off_aux3_us: 1500\n")        # would switch altitude hold on
    with pytest.raises(PlutoProfileError, match="althold_off_aux3_us"):
        load_pluto_profile(str(bad))
    bad.write_text("sned_rate_hz: 50\n")
    with pytest.raises(PlutoProfileError, match="sned_rate_hz"):
        load_pluto_profile(str(bad))
    with pytest.raises(PlutoProfileError, match="template.yaml"):
        load_pluto_profile(os.path.join(HERE, "..", "hardware", "profiles", "template.yaml"))


def test_heading_offset_turns_the_firmware_heading_into_mocap_yaw():
    p = PlutoProfile(heading_offset_deg=40.0)
    # Heading 10 deg (clockwise from the compass's north), offset 40: mocap yaw +30 deg.
    assert p.yaw_from_heading(10.0) == pytest.approx(math.radians(30.0))


@settings(max_examples=max(1, int(os.environ.get("QPDRAKE_FUZZ_EXAMPLES", 10000)) // 100),
          deadline=None, derandomize=not os.environ.get("QPDRAKE_FUZZ_RANDOM"))
@given(st.lists(st.binary(max_size=80), min_size=1, max_size=8))
def test_fuzzed_bytes_never_crash_the_firmware_nor_move_its_sticks(chunks):
    """Whatever arrives on the TCP link, only a verified SET_RAW_RC with every stick in range
    changes what the firmware flies (checked by decoding what was sent independently)."""
    sensors = Sensors()
    fw = PlutoFirmware(0, QUAD, PlutoProfile(), ("127.0.0.1", 0), sensors)
    fw.address = fw.server.getsockname()
    c = Client(fw)
    try:
        c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1000)), fw, 0.0)
        c.send(msp.encode(msp.MSP_SET_RAW_RC, _rc(throttle=1500)), fw, 0.01)
        expected = fw.rc
        reference = msp.MspParser()
        for i, chunk in enumerate(chunks):
            c.send(chunk, fw, 0.02 + 0.01 * i)
            for frame in reference.feed(chunk):
                if frame.direction == msp.TO_DRONE and frame.cmd == msp.MSP_SET_RAW_RC and \
                        len(frame.payload) == 16:
                    ch = struct.unpack("<8H", frame.payload)
                    if all(msp.RC_FAILSAFE_LO <= v <= msp.RC_FAILSAFE_HI for v in ch[:4]):
                        expected = ch
            assert fw.rc == expected
            out = fw.output(0.03 + 0.01 * i, 0.0)
            assert np.all(np.isfinite(out)) and 0 <= out[3] <= QUAD.max_thrust
    finally:
        c.sock.close()
        fw.close()


def test_bridge_configuration_errors_name_the_field(tmp_path):
    from link_helpers import link_text
    from qpdrake.bridges.pluto_bridge import make_bridges
    text = link_text(str(tmp_path), 1.0, pluto=True)
    sc = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text)
    sc.hardware.drones[1].pluto_address = sc.hardware.drones[0].pluto_address
    with pytest.raises(PlutoProfileError, match="needs its own pluto_address"):
        make_bridges(sc)
    sc.hardware.drones[1].pluto_address = "192.168.4.1"
    with pytest.raises(ValueError, match=r"hardware.drones\[1\].pluto_address"):
        make_bridges(sc)
    sc.hardware.drones[1].profile = str(tmp_path / "missing.yaml")
    with pytest.raises(PlutoProfileError, match="missing.yaml"):
        make_bridges(sc)
    sc = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", link_text(str(tmp_path), 1.0))
    sc.hardware.drones = []
    with pytest.raises(PlutoProfileError, match="one entry per quad"):
        make_bridges(sc)
    sc = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text)
    with pytest.raises(ValueError, match="--drone 5"):
        make_bridges(sc, [5])


def test_hwsim_pluto_mode_refuses_mismatched_cuts(tmp_path):
    from link_helpers import link_text
    from qpdrake.hwsim.server import Hwsim, LinkCut
    from qpdrake.link.mavwire import LinkConfigError
    sc = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne",
                       link_text(str(tmp_path), 1.0, pluto=True))
    with pytest.raises(LinkConfigError, match="a PlutoX's link is TCP"):
        Hwsim(sc, cuts=[LinkCut(1, 4.0)])
    with pytest.raises(LinkConfigError, match="needs hwsim.mocap_output: mavlink"):
        Hwsim(sc, attacks_hz=10)
    sc = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", link_text(str(tmp_path), 1.0))
    with pytest.raises(LinkConfigError, match="':tcp' needs hwsim.firmware: pluto"):
        Hwsim(sc, cuts=[LinkCut(1, 4.0, "tcp")])


def test_land_command_reaches_a_drone_that_was_unreachable_when_the_landing_began(rig):
    rig.step()
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(1.0, SETPOINT)
    rig.fw.drop_connection(1.0)
    rig.bridge.start_landing("test")     # written into a connection the drone has closed
    for _ in range(25):
        rig.step()
    assert rig.fw.counts["connections"] == 2         # reconnected ...
    assert rig.fw.mode == "landing"                 # ... and the repeated command got through
    assert rig.fw.counts["land_commands"] == 1
