"""hwsim's Crazyflie (hwsim/crazyflie_firmware.py, codec bridges/crtp.py) against the stock
cflib client: the connect handshake, parameters, the TOC cache, log streaming, arming,
the rpyt commander's thrust rules and signs, the supervisor's watchdog and emergency stop,
hwsim's Crazyflie mode, and fuzzed datagrams.

The firmware runs on a hand clock: ``Rig.pump`` polls it at that clock while cflib's own
threads talk to it over loopback UDP, so every timed verdict (a period, a watchdog) is
on the firmware's clock, and wall time only bounds how long a reply may take to come.
"""

import math
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crtp.crtpstack import CRTPPort

from link_helpers import free_udp_ports, link_text
from qpdrake.bridges import crtp
from qpdrake.hwsim import crazyflie_firmware as cfw
from qpdrake.hwsim.crazyflie_firmware import LOG_TOC, PARAM_TOC, CrazyflieFirmware
from qpdrake.hwsim.faults import LinkCut
from qpdrake.link.mavwire import LinkConfigError
from qpdrake.model.crazyflie import load_crazyflie_profile
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

PROFILE = load_crazyflie_profile("crazyflie21")
QUAD = PROFILE.quad_params()
cflib.crtp.init_drivers()


class Sensors:
    """What the simulated Crazyflie's IMU and estimator read (set by the test)."""

    def __init__(self):
        self.roll = self.pitch = self.yaw = self.vz = 0.0

    def __call__(self):
        return self.roll, self.pitch, self.yaw, self.vz


class Rig:
    """A CrazyflieFirmware on a free loopback port, the stock cflib client connected to it,
    and the firmware's hand clock ``now`` (s)."""

    def __init__(self, cache=None, battery_v=3.9, drain=0.01):
        self.sensors = Sensors()
        self.now, self.flight_t = 1000.0, 0.0
        self.fw = CrazyflieFirmware(0, QUAD, PROFILE, ("127.0.0.1", free_udp_ports(1)[0]),
                                    self.sensors, battery_v, drain)
        self.uri = f"udp://127.0.0.1:{self.fw.address[1]}"
        self.cf = None
        self.supervisor_answers = []       # data of every supervisor packet cflib got

    def connect(self, cache=None):
        """Open the link; returns the wall time from open_link to fully_connected, s."""
        self.cf = Crazyflie(rw_cache=cache)
        done = threading.Event()
        self.cf.fully_connected.add_callback(lambda uri: done.set())
        self.cf.add_port_callback(CRTPPort.SUPERVISOR,
                                  lambda pk: self.supervisor_answers.append(bytes(pk.data)))
        t0 = time.perf_counter()
        self.cf.open_link(self.uri)
        self.pump(done.is_set)
        return time.perf_counter() - t0

    def pump(self, until, timeout=5.0):
        """Poll the firmware at ``now`` until ``until()``; fail after ``timeout`` wall s."""
        end = time.monotonic() + timeout
        while True:
            self.fw.poll(self.now, self.flight_t)
            if until():
                return
            assert time.monotonic() < end, f"timed out; firmware: {self.fw.summary()}"
            time.sleep(0.0003)

    def took(self, count, n=1):
        """Pump until the firmware's counter ``count`` has grown by ``n``."""
        start = self.fw.counts[count]
        self.pump(lambda: self.fw.counts[count] >= start + n)

    def answer(self):
        """The next supervisor answer cflib receives."""
        k = len(self.supervisor_answers)
        self.pump(lambda: len(self.supervisor_answers) > k)
        return self.supervisor_answers[k]

    def out(self, dt=0.0):
        """The firmware's output after ``dt`` more seconds on its clock."""
        self.now += dt
        return self.fw.output(self.now, self.flight_t)

    def setpoint(self, roll, pitch, yaw, thrust):
        self.cf.commander.send_setpoint(roll, pitch, yaw, thrust)
        self.took("setpoints")
        return self.out()

    def extpose(self, x=0.1, y=0.2, z=0.3):
        self.cf.extpos.send_extpose(x, y, z, 0.0, 0.0, 0.0, 1.0)
        self.took("extpose")

    def arm(self):
        self.extpose()
        self.cf.supervisor.send_arming_request(True)
        assert self.answer() == bytes((0x81, 1, 1))

    def set_param(self, name, value):
        self.cf.param.set_value(name, value)
        group, short = name.split(".")
        self.pump(lambda: self.cf.param.values[group][short] == str(value))

    def disconnect(self):
        """Close cflib's link in the background: its threads take up to 2 s to notice."""
        if self.cf is not None:
            threading.Thread(target=self.cf.close_link, daemon=True).start()
            self.cf = None

    def close(self):
        self.disconnect()
        self.fw.close()


@pytest.fixture
def rig():
    r = Rig()
    r.connect()
    yield r
    r.close()


def test_cflib_connects_reads_and_writes_a_parameter(rig):
    assert rig.cf.is_connected()
    # The firmware's defaults, read by cflib over the param port (crtp_commander_rpyt.c).
    assert rig.cf.param.get_value("flightmode.stabModeYaw") == "0"
    assert rig.cf.param.get_value("flightmode.stabModeRoll") == "1"
    assert rig.cf.platform.get_protocol_version() == crtp.PROTOCOL_VERSION
    rig.set_param("flightmode.stabModeYaw", 1)
    assert rig.fw.params["flightmode.stabModeYaw"] == 1
    assert any("param flightmode.stabModeYaw = 1" in e[2] for e in rig.fw.events)
    # A write of a parameter the TOC lacks is refused by cflib itself, not sent.
    with pytest.raises(KeyError):
        rig.cf.param.set_value("flightmode.nonesuch", 1)
    # cflib's UDP scan probes with the null packet and takes any answer as a Crazyflie.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.settimeout(0.01)
        probe.sendto(crtp.NULL_PACKET, rig.fw.address)
        got = []

        def answered():
            try:
                got.append(probe.recv(64))
            except socket.timeout:
                pass
            return got
        rig.pump(answered)
        assert got == [crtp.NULL_PACKET]


def test_toc_cache_skips_the_download_on_the_second_connect(tmp_path):
    # cflib names cached TOCs by CRC alone: a log and a param TOC must never share one.
    assert LOG_TOC.crc != PARAM_TOC.crc
    r = Rig()
    try:
        cold = r.connect(str(tmp_path))
        c = r.fw.counts
        assert (c["log_info"], c["log_items"]) == (1, len(LOG_TOC))
        assert (c["param_info"], c["param_items"]) == (1, len(PARAM_TOC))
        assert sorted(os.listdir(tmp_path)) == sorted(
            [f"{LOG_TOC.crc:08X}.json", f"{PARAM_TOC.crc:08X}.json"])
        r.disconnect()
        warm = r.connect(str(tmp_path))       # a new client, the same cache folder
        # Only the two CRC checks; no item is downloaded again, every value is read again.
        assert (c["log_info"], c["log_items"]) == (2, len(LOG_TOC))
        assert (c["param_info"], c["param_items"]) == (2, len(PARAM_TOC))
        assert c["param_reads"] == 2 * len(PARAM_TOC)
        assert r.cf.param.get_value("flightmode.stabModePitch") == "1"
        print(f"cflib connect: cold {cold * 1e3:.1f} ms, cached {warm * 1e3:.1f} ms")
    finally:
        r.close()


def test_log_block_streams_at_its_period_with_the_sensed_values(rig):
    s = rig.sensors
    s.roll, s.pitch, s.yaw = 0.1, 0.2, -0.5
    rig.flight_t = 10.0                   # battery 3.9 V - 0.01 V/s * 10 s
    rig.extpose()                         # "can be armed" (bit 0) from here on
    conf = LogConfig(name="t", period_in_ms=50)
    for name in ("stabilizer.roll", "stabilizer.pitch", "stabilizer.yaw", "pm.vbat",
                 "supervisor.info"):
        conf.add_variable(name)
    got = []
    conf.data_received_cb.add_callback(lambda stamp, data, _: got.append((stamp, data)))
    rig.cf.log.add_config(conf)
    conf.start()
    rig.pump(lambda: any(b.period for b in rig.fw.log.blocks.values()))
    for _ in range(50):                   # 0.5 s of the firmware's clock in 10 ms ticks
        rig.now += 0.01
        rig.fw.poll(rig.now, rig.flight_t)
        time.sleep(0.0003)
    rig.pump(lambda: len(got) >= 10)
    assert len(got) == 10
    assert np.all(np.diff([stamp for stamp, _ in got]) == 50)
    d = got[-1][1]
    assert d["stabilizer.roll"] == pytest.approx(math.degrees(0.1), rel=1e-6)
    assert d["stabilizer.pitch"] == pytest.approx(-math.degrees(0.2), rel=1e-6)   # nose up +
    assert d["stabilizer.yaw"] == pytest.approx(math.degrees(-0.5), rel=1e-6)
    assert d["pm.vbat"] == pytest.approx(3.8, rel=1e-6)
    assert d["supervisor.info"] == 0b1
    conf.stop()
    rig.pump(lambda: not any(b.period for b in rig.fw.log.blocks.values()))
    sent = rig.fw.counts["log_packets"]
    rig.out(1.0)
    rig.fw.poll(rig.now, rig.flight_t)
    assert rig.fw.counts["log_packets"] == sent


def test_arming_needs_a_fresh_external_pose(rig):
    rig.cf.supervisor.send_arming_request(True)
    assert rig.answer() == bytes((0x81, 0, 0))           # refused, not armed
    assert not rig.fw.armed and rig.fw.counts["arming_refused"] == 1
    rig.extpose(1.5, -2.0, 0.25)
    assert rig.fw.position == pytest.approx((1.5, -2.0, 0.25))
    rig.cf.supervisor.send_arming_request(True)
    assert rig.answer() == bytes((0x81, 1, 1))
    assert rig.fw.armed and rig.fw.info_bitfield(rig.now) & 0b10
    rig.cf.supervisor.send_arming_request(False)
    assert rig.answer() == bytes((0x81, 1, 0))
    assert not rig.fw.armed
    rig.out(cfw.EXTPOSE_FRESH_S + 0.01)                   # the pose is stale now
    rig.cf.supervisor.send_arming_request(True)
    assert rig.answer() == bytes((0x81, 0, 0))
    assert rig.fw.summary()["extpose_max_gap_s"] == 0.0   # one pose: no gap yet
    rig.extpose()
    assert rig.fw.summary()["extpose_max_gap_s"] == pytest.approx(cfw.EXTPOSE_FRESH_S + 0.01)


def test_thrust_is_locked_until_a_zero_setpoint_and_clamped(rig):
    rig.arm()
    assert np.all(rig.setpoint(0, 0, 0, 30000) == 0)       # thrust locked: nothing moves
    assert not rig.fw.ready()
    rig.setpoint(0, 0, 0, 0)
    out = rig.setpoint(0, 0, 0, 30000)
    assert out[3] == pytest.approx(PROFILE.thrust_newtons(30000)) and 0 < out[3] < QUAD.max_thrust
    assert rig.fw.ready()
    assert rig.setpoint(0, 0, 0, 500)[3] == 0.0             # below 1000 units: 0
    assert rig.setpoint(0, 0, 0, 65000)[3] == pytest.approx(QUAD.max_thrust)
    assert rig.fw.units == 60000                            # the commander's clamp


def test_angles_round_trip_in_qpdrakes_convention(rig):
    rig.arm()
    rig.setpoint(0, 0, 0, 0)
    rig.set_param("flightmode.stabModeYaw", 1)
    out = rig.setpoint(5.0, 3.0, 30.0, 30000)
    assert out[:3] == pytest.approx(np.radians([5.0, 3.0, 30.0]), abs=1e-6)
    # Yaw rate mode (the legacy inverted sign): +10 deg/s to cflib turns clockwise.
    rig.sensors.yaw = 0.2
    rig.set_param("flightmode.stabModeYaw", 0)
    yaw0 = rig.setpoint(5.0, 3.0, 10.0, 30000)[2]
    assert yaw0 == pytest.approx(0.2)                       # restarts from the measured yaw
    assert rig.out(0.25)[2] == pytest.approx(0.2 - math.radians(2.5), abs=1e-9)


def test_watchdog_levels_out_then_locks_until_reboot(rig):
    rig.arm()
    rig.setpoint(0, 0, 0, 0)
    rig.set_param("flightmode.stabModeYaw", 1)
    thrust = PROFILE.thrust_newtons(30000)
    assert rig.setpoint(5.0, 3.0, 30.0, 30000)[0] == pytest.approx(math.radians(5))
    assert rig.out(0.49)[0] == pytest.approx(math.radians(5))
    assert rig.out(0.02) == pytest.approx([0, 0, math.radians(30), thrust])   # level out
    assert rig.fw.state == cfw.LEVEL_OUT
    assert rig.setpoint(5.0, 3.0, 30.0, 30000)[0] == pytest.approx(math.radians(5))  # back
    assert rig.out(1.99)[3] == pytest.approx(thrust)
    assert np.all(rig.out(0.02) == 0) and not rig.fw.armed   # 2 s: motors off, locked
    assert rig.fw.summary()["lock_reason"] == "commander watchdog"
    rig.extpose()
    rig.cf.supervisor.send_arming_request(True)
    assert rig.answer() == bytes((0x81, 0, 0))
    assert np.all(rig.setpoint(5.0, 3.0, 30.0, 30000) == 0)


def test_emergency_stop_latches(rig):
    rig.arm()
    rig.setpoint(0, 0, 0, 0)
    assert rig.setpoint(0, 0, 0, 30000)[3] > 0
    rig.cf.supervisor.send_emergency_stop()
    rig.pump(lambda: rig.fw.state == cfw.LOCKED)
    assert np.all(rig.out() == 0) and not rig.fw.armed
    assert np.all(rig.setpoint(0, 0, 0, 30000) == 0)
    rig.extpose()
    rig.cf.supervisor.send_arming_request(True)
    assert rig.answer() == bytes((0x81, 0, 0))
    assert np.all(rig.out(10.0) == 0)
    assert rig.fw.info_bitfield(rig.now) == 0b1000000        # locked, nothing else


# --- hwsim's Crazyflie mode ---------------------------------------------------------------


def _scenario(tmp_path, hwsim="", top="system: {quad: crazyflie21}", extra=""):
    return load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne",
                         link_text(str(tmp_path), 1.0, crazyflie=True, hwsim=hwsim, top=top,
                                   extra=extra))


def test_hwsim_serves_cflib_through_its_faults(tmp_path):
    from qpdrake.hwsim.server import Hwsim
    sim = Hwsim(_scenario(tmp_path, hwsim="latency_s: 0.01"))
    thread = threading.Thread(target=sim.run, args=(60.0,), daemon=True)
    cf = Crazyflie()
    try:
        assert [type(f) for f in sim.firmware] == [CrazyflieFirmware] * 2
        assert sim.firmware[1].profile.name == "crazyflie21"
        thread.start()
        done = threading.Event()
        cf.fully_connected.add_callback(lambda uri: done.set())
        addr = sim.firmware[1].address
        cf.open_link(f"udp://{addr[0]}:{addr[1]}")
        assert done.wait(10.0)
        assert sim.firmware[1].counts["param_reads"] == len(PARAM_TOC)
        assert sim.firmware[0].counts["clients"] == 0
    finally:
        cf.close_link()
        sim.stop()
        thread.join(5.0)
        sim.close()


def test_hwsim_delays_and_cuts_crtp_datagrams(tmp_path):
    from qpdrake.hwsim.server import Hwsim
    sim = Hwsim(_scenario(tmp_path, hwsim="latency_s: 0.2"),
                cuts=[LinkCut(0, 1.0), LinkCut(1, 1.0, "telemetry")])
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(0.05)
    try:
        echo = crtp.packet(crtp.LINK, crtp.LINK_ECHO, b"hi")
        client.sendto(echo, sim.firmware[0].address)
        time.sleep(0.01)
        sim._receive(100.0)
        assert sim.firmware[0].counts["echoes"] == 0               # 0.2 s on its way
        sim._receive(100.21)
        assert sim.firmware[0].counts["echoes"] == 1
        sim._send_due(100.4)
        with pytest.raises(socket.timeout):
            client.recvfrom(64)
        sim._send_due(100.42)
        assert client.recvfrom(64)[0] == echo                     # ... and 0.2 s back
        assert sim.summary()["faults"]["cut"] == 0
        # In flight past the cuts: drone 0's link is cut both ways, drone 1's answers.
        sim.physics.released_at, sim.physics.flight_t = 100.0, 2.0
        sp = crtp.packet(crtp.COMMANDER, 0, crtp.encode_setpoint(0.0, 0.0, 0.0, 0))
        for fw in sim.firmware:
            client.sendto(sp, fw.address)
        time.sleep(0.01)
        sim._receive(101.0)
        sim._receive(101.3)
        assert [fw.counts["setpoints"] for fw in sim.firmware] == [0, 1]
        client.sendto(echo, sim.firmware[1].address)
        time.sleep(0.01)
        sim._receive(102.0)
        sim._receive(102.3)
        sim._send_due(102.6)
        assert sim.firmware[1].counts["echoes"] == 1
        with pytest.raises(socket.timeout):
            client.recvfrom(64)
        assert sim.summary()["faults"]["cut"] == 2
    finally:
        client.close()
        sim.close()


def test_hwsim_crazyflie_mode_errors_name_the_field(tmp_path):
    from qpdrake.hwsim.server import Hwsim
    with pytest.raises(LinkConfigError, match=r"hardware.drones\[0\].profile: .*system.quad"):
        Hwsim(_scenario(tmp_path, top=""))                       # the PlutoX: no Crazyflie
    for uri, why in (("radio://0/80/2M/E7E7E7E7E2", "expected 'udp://"),
                     ("udp://10.1.2.3:19851", "not loopback"), (None, "cannot listen")):
        sc = _scenario(tmp_path)
        sc.hardware.drones[1].crazyflie_uri = uri or sc.hardware.drones[0].crazyflie_uri
        with pytest.raises(LinkConfigError, match=r"hardware.drones\[1\].crazyflie_uri: .*" + why):
            Hwsim(sc)
    sc = _scenario(tmp_path)
    sc.hardware.drones[0].profile = "no_such_profile.yaml"
    with pytest.raises(LinkConfigError, match=r"hardware.drones\[0\].profile: "):
        Hwsim(sc)
    sc.hardware.drones[0].profile = ""
    Hwsim(sc).close()          # the sockets of the failed attempts were all released
    with pytest.raises(LinkConfigError, match="':tcp' needs hwsim.firmware: pluto"):
        Hwsim(_scenario(tmp_path), cuts=[LinkCut(1, 4.0, "tcp")])


# --- fuzz ---------------------------------------------------------------------------------


def _valid_packets():
    """One valid datagram of each kind the firmware acts on."""
    P = crtp.packet
    return [P(crtp.COMMANDER, 0, crtp.encode_setpoint(5.0, -3.0, 30.0, 30000)),
            P(crtp.LOCALIZATION, 1, crtp.encode_extpose(0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0)),
            P(crtp.LOCALIZATION, 0, struct.pack("<3f", 0.1, 0.2, 0.3)),
            P(crtp.SUPERVISOR, 1, bytes((crtp.ARM, 1))),
            P(crtp.SUPERVISOR, 0, bytes((crtp.STATE_BITFIELD,))),
            P(crtp.PARAM, 2, struct.pack("<HB", 2, 1)),
            P(crtp.PARAM, 1, struct.pack("<H", 0)),
            P(crtp.PARAM, 3, b"\0flightmode\0stabModeYaw\0\x08\x01"),
            P(crtp.LOG, 1, bytes((crtp.LOG_CREATE, 3, 7, 0, 0, 2, 9, 0))),
            P(crtp.LOG, 1, bytes((crtp.LOG_START, 3, 1))),
            P(crtp.LOG, 0, bytes((crtp.TOC_ITEM, 1, 0))),
            P(crtp.LINK, 0, b"ping"), P(crtp.PLATFORM, 1, b"\0"), P(crtp.MEMORY, 0, b"\1")]


def _fuzz(rng, valid, n):
    """n datagrams: random bytes, random headers with random data, mutated valid packets
    (bytes flipped, cut, extended, or a float replaced by NaN or inf)."""
    bad_floats = [struct.pack("<f", v) for v in (math.nan, math.inf, -math.inf, 3e38)]
    for _ in range(n):
        kind = rng.integers(3)
        if kind == 0:
            yield rng.bytes(int(rng.integers(0, 41)))
        elif kind == 1:
            yield bytes((int(rng.integers(256)),)) + rng.bytes(int(rng.integers(0, 31)))
        else:
            d = bytearray(valid[rng.integers(len(valid))])
            how = rng.integers(4)
            if how == 0 and len(d) > 1:
                d[rng.integers(len(d))] = int(rng.integers(256))
            elif how == 1:
                d = d[:rng.integers(len(d) + 1)]
            elif how == 2:
                d += rng.bytes(int(rng.integers(1, 8)))
            elif len(d) >= 5:
                at = int(rng.integers(1, len(d) - 3))
                d[at:at + 4] = bad_floats[rng.integers(len(bad_floats))]
            yield bytes(d)


def test_fuzzed_datagrams_never_raise_nor_apply_bad_values():
    rng = np.random.default_rng(20240521)
    valid = _valid_packets()
    addr = ("127.0.0.1", 9)
    table, blocks = crtp.ParamTable(PARAM_TOC, cfw.PARAM_DEFAULTS), crtp.LogBlocks(LOG_TOC)

    def boot():
        f = CrazyflieFirmware(0, QUAD, PROFILE, ("127.0.0.1", 0), Sensors())
        f.transmit = lambda data, to, now: None
        return f

    fw, now, flown, reboots = boot(), 0.0, 0, 0
    for k, d in enumerate(_fuzz(rng, valid, 100_000)):
        if k % 50 == 0:                   # keep it armed and flying, so setpoints matter
            if fw.state == cfw.LOCKED:
                fw.close()
                fw, reboots = boot(), reboots + 1
            for p in (valid[1], valid[3], crtp.packet(crtp.COMMANDER, 0,
                                                      crtp.encode_setpoint(0, 0, 0, 0)),
                      valid[0]):
                fw.handle(p, addr, now, 0.0)
        now += 0.001
        pkt = crtp.split(d)
        if pkt is not None:               # every decoder, on every port's data
            port, ch, data = pkt
            sp, pose = crtp.decode_setpoint(data), crtp.decode_extpose(data)
            assert sp is None or (all(map(math.isfinite, sp[:3])) and 0 <= sp.thrust < 65536)
            assert pose is None or (all(map(math.isfinite, pose)) and abs(
                np.linalg.norm(pose[3:]) - 1) <= 1e-3 and np.linalg.norm(pose[:3]) < 1000)
            crtp.decode_extpos(data), crtp.decode_supervisor_command(data)
            crtp.decode_generic_stop(data), LOG_TOC.answer(data), table.request(ch, data)
            blocks.control(data, now)
            blocks.due(now)
        before, counts = fw.output(now, 0.0), dict(fw.counts)
        fw.handle(d, addr, now, 0.0)
        fw.stream(now, 0.0)
        after = fw.output(now, 0.0)
        assert np.all(np.isfinite(after)) and 0 <= after[3] <= QUAD.max_thrust
        assert np.all(np.abs(after[:2]) <= math.pi)
        flown += after[3] > 0
        valid_sp = pkt is not None and (
            pkt[:2] == (crtp.COMMANDER, 0) and crtp.decode_setpoint(pkt[2]) is not None or
            pkt[:2] == (crtp.GENERIC_COMMANDER, 0) and crtp.decode_generic_stop(pkt[2]))
        if not valid_sp:
            assert fw.counts["setpoints"] == counts["setpoints"]
            if pkt is None or pkt[0] == crtp.COMMANDER:
                assert np.array_equal(after, before)     # a bad setpoint changes nothing
        valid_pose = pkt is not None and pkt[:2] == (crtp.LOCALIZATION, 1) and \
            crtp.decode_extpose(pkt[2]) is not None
        assert fw.counts["extpose"] - counts["extpose"] == valid_pose
        assert all(0 <= v <= 255 for v in fw.params.values())
    fw.close()
    # The fuzz flew: most datagrams met a firmware with its motors running.
    assert flown > 50_000, (flown, reboots)
