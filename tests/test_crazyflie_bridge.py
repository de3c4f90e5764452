"""The Crazyflie bridge against a fake Crazyflie, with a real signed MAVLink ground on loopback.

The fake has cflib Crazyflie's methods and callers and records every call with the bridge
clock's time; the bridge runs on a hand clock (``threaded=False`` sends inline), so each
timing rule is checked exactly. One test runs the real sender thread and main loop on the
wall clock against a send that blocks.
"""

import math
import os
import select
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from cflib.utils.callbacks import Caller
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix

from link_helpers import free_udp_ports, link_text
from qpdrake.bridges import crazyflie_link as cfl
from qpdrake.bridges.crazyflie_bridge import (ESTOP_TEXT, CrazyflieBridge, make_bridges, run,
                                              statustext_chunks)
from qpdrake.link import messages as msgs
from qpdrake.link.mavwire import MavEndpoint, mavlink
from qpdrake.model.crazyflie import MAX_THRUST_UNITS, MIN_THRUST_UNITS, load_crazyflie_profile
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

SCENARIO = "three_crazyflie_triangle"
PROFILE = load_crazyflie_profile("crazyflie21_upgrade")
MAX_THRUST = load_scenario(DEFAULT_SCENARIO_FILE, SCENARIO).system.build().quads[0].max_thrust
URI = "udp://127.0.0.1:19850"
ARMED_INFO = 1 << cfl.BIT_IS_ARMED


class Clock:
    """The bridge clock, moved by hand, s."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


class FakeCrazyflie:
    """cflib's Crazyflie as the bridge uses it; ``calls`` holds (bridge time, name, args)."""

    def __init__(self, clock=time.monotonic):
        self.clock = clock
        for name in ("connected", "fully_connected", "connection_failed", "connection_lost",
                     "disconnected"):
            setattr(self, name, Caller())
        self.calls, self.configs, self.port_callbacks, self.param_callbacks = [], [], [], {}
        self.reachable, self.answers, self.yaw_echo = True, True, "1"
        self.block_once_s = None           # the next send_setpoint blocks this long, s
        self.unblocked = threading.Event()
        self.link = None
        rec = self._record
        self.commander = SimpleNamespace(send_setpoint=self._setpoint)
        self.supervisor = SimpleNamespace(
            send_arming_request=lambda arm: rec("arming_request", arm),
            send_emergency_stop=lambda: rec("emergency_stop"))
        self.extpos = SimpleNamespace(send_extpose=lambda *a: rec("extpose", *a))
        self.param = SimpleNamespace(set_value=self._set_value,
                                     add_update_callback=self._add_param_cb)
        self.log = SimpleNamespace(add_config=self._add_config)

    def _record(self, name, *args):
        self.calls.append((self.clock(), name, args))

    def _setpoint(self, *args):
        self._record("setpoint", *args)       # at the call, with the value it carries
        if self.block_once_s:
            block, self.block_once_s = self.block_once_s, None
            time.sleep(block)               # cflib's radio queue full
            self.unblocked.set()

    def _set_value(self, name, value):
        self._record("set_param", name, value)
        for cb in self.param_callbacks.get(name, []):
            cb(name, self.yaw_echo)

    def _add_param_cb(self, group=None, name=None, cb=None):
        self.param_callbacks.setdefault(f"{group}.{name}", []).append(cb)

    def _add_config(self, conf):
        conf.cf = SimpleNamespace(link=None)     # LogConfig.start() then sends nothing
        self.configs.append(conf)

    def add_port_callback(self, port, cb):
        self.port_callbacks.append((port, cb))

    def open_link(self, uri):
        self._record("open_link", uri)
        if not self.reachable:
            self.connection_failed.call(uri, "Too many packets lost")
        elif self.answers:
            self.link = object()
            self.connected.call(uri)
            self.fully_connected.call(uri)

    def close_link(self):
        self._record("close_link")
        self.link = None
        self.disconnected.call("")

    def lose_link(self):
        """The radio link drops (what cflib's link error callback does)."""
        self.link = None
        self.disconnected.call(URI)
        self.connection_lost.call(URI, "Too many packets lost")

    def feed(self, **data):
        """One log block from the drone."""
        for conf in self.configs[-1:]:
            conf.data_received_cb.call(0, data, conf)

    def named(self, name):
        return [c for c in self.calls if c[1] == name]


def telemetry(roll=0.0, pitch=0.0, yaw=0.0, vbat=3.9, info=0, z=0.5, vz=0.0):
    """One log block's data as cflib hands it over (angles deg, V, bits, z m, vz m/s)."""
    return {"stabilizer.roll": roll, "stabilizer.pitch": pitch, "stabilizer.yaw": yaw,
            "pm.vbat": vbat, "supervisor.info": info, "stateEstimate.z": z,
            "stateEstimate.vz": vz}


class Rig:
    """Ground stand-in <-signed UDP-> CrazyflieBridge <-> FakeCrazyflie, one hand clock."""

    def __init__(self, threaded=False, clock=None):
        self.clock = clock or Clock()
        ground_port, drone_port = free_udp_ports(2)
        self.ground_addr, drone_addr = ("127.0.0.1", ground_port), ("127.0.0.1", drone_port)
        key = os.urandom(32)
        self.cf = FakeCrazyflie(self.clock)
        self.bridge = CrazyflieBridge(0, PROFILE, MAX_THRUST, drone_addr, 1, self.ground_addr,
                                      key, URI, self.cf, clock=self.clock, threaded=threaded)
        self.bridge.link.connect()
        self.ground = MavEndpoint(self.ground_addr, {self.bridge.endpoint.address: {1}},
                                  system_id=255, component_id=190, key=key, link_id=0)
        self.heard, self.stamp = [], 0

    def send(self, msg):
        self.ground.send(msg, self.bridge.endpoint.address)
        select.select([self.bridge.endpoint.sock], [], [], 0.5)     # loopback delivery

    def step(self, dt=0.01, setpoint=None, command=None, pose=None):
        """Advance the clock one tick; the ground sends first what it is given (a setpoint
        as (roll, pitch, yaw, thrust) or as a wire quaternion and thrust, (q, thrust))."""
        self.clock.t += dt
        if command is not None:
            self.send(msgs.arm_command(1, command == "arm", force=command == "force"))
        if setpoint is not None:
            self.stamp += 10
            self.send(msgs.setpoint(1, *setpoint, time_boot_ms=self.stamp)
                      if len(setpoint) == 4 else mavlink.MAVLink_set_attitude_target_message(
                          self.stamp, 1, 1, msgs.ATTITUDE_ONLY, *setpoint[:1], 0, 0, 0,
                          setpoint[1]))
        if pose is not None:
            self.send(msgs.pose(*pose))
        self.bridge.tick(self.clock.t)
        self.heard += [r.msg for r in self.ground.poll()]

    def fly(self, seconds, setpoint, dt=0.01):
        for _ in range(round(seconds / dt)):
            self.step(dt, setpoint)

    def texts(self, chunks=False):
        """The STATUSTEXTs heard, a chunked one joined again (``chunks``: as sent)."""
        out, last_id = [], None
        for m in self.heard:
            if m.get_type() == "STATUSTEXT":
                if m.id and m.id == last_id and not chunks:
                    out[-1] += " " + m.text
                else:
                    out.append(m.text)
                last_id = m.id
        return out

    def heartbeats(self):
        return [msgs.decode_heartbeat(m) for m in self.heard if m.get_type() == "HEARTBEAT"]

    def acks(self):
        return [m.result for m in self.heard if m.get_type() == "COMMAND_ACK"]

    def close(self):
        self.bridge.close()
        self.ground.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


SETPOINT = (0.1, -0.05, 0.3, 0.6)


def test_setpoint_mapping_degrees_and_thrust_units(rig):
    # The scenario's quad is the profile's: 0.72 N per full scale, 60000 units at most.
    assert MAX_THRUST == pytest.approx(0.72 * 60000 / 65535)
    rig.step(command="arm", setpoint=SETPOINT)
    for fraction, units in ((0.5, 30000), (1.0, MAX_THRUST_UNITS), (0.25, 15000),
                            (0.01, MIN_THRUST_UNITS), (0.0, 0)):
        rig.step(setpoint=(0.1, -0.05, 0.3, fraction))
        roll, pitch, yaw, sent = rig.cf.named("setpoint")[-1][2]
        assert sent == units, fraction
        # (the wire's float32 quaternion: 1e-5 deg)
        assert roll == pytest.approx(math.degrees(0.1), abs=1e-5)
        assert pitch == pytest.approx(math.degrees(-0.05), abs=1e-5)
        assert yaw == pytest.approx(math.degrees(0.3), abs=1e-5)
    # A NaN and a thrust above 1 never get past decode_setpoint: the last one stays.
    rig.step(setpoint=(0.1, -0.05, 0.3, 0.5))
    for bad in (([math.nan, 0, 0, 0], 0.5), ([1, 0, 0, 0], math.nan), ([1, 0, 0, 0], 1.5),
                ([1, 0, 0, 0], -0.1), ([2, 0, 0, 0], 0.5), (0.0, 0.0, 0.0, 1.5)):
        rig.step(setpoint=bad)
        assert rig.cf.named("setpoint")[-1][2][3] == 30000
    # The one mapping function: positive Drake pitch (nose down) stays positive.
    assert cfl.setpoint_args(0.1, 0.2, -0.3, 123) == pytest.approx(
        (math.degrees(0.1), math.degrees(0.2), math.degrees(-0.3), 123))


def test_arming_request_then_one_zero_setpoint_then_the_setpoints(rig):
    rig.step(setpoint=SETPOINT)                  # not armed: nothing reaches the motors
    assert not rig.cf.named("setpoint")
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(0.1, SETPOINT)
    names = [c[1] for c in rig.cf.calls]
    # The absolute yaw mode was set (and read back) at connect, before any arming.
    assert rig.cf.named("set_param")[0][2] == ("flightmode.stabModeYaw", 1)
    assert names.index("set_param") < names.index("arming_request")
    first = names.index("arming_request")
    assert rig.cf.calls[first][2] == (True,)
    after = [c[2][3] for c in rig.cf.calls[first + 1:] if c[1] == "setpoint"]
    assert after[0] == 0 and after[1] > 0 and after.count(0) == 1
    assert rig.acks()[-1] == mavlink.MAV_RESULT_ACCEPTED
    # Armed on the heartbeat only once the drone says so: its arming answer first ...
    rig.fly(0.2, SETPOINT)
    assert not any(hb[0] for hb in rig.heartbeats())
    for _, cb in rig.cf.port_callbacks:
        cb(SimpleNamespace(data=bytes([0x81, 1, 1])))
    rig.fly(0.2, SETPOINT)
    assert rig.heartbeats()[-1] == (True, False)
    # ... then its supervisor.info bit, which wins over the answer.
    rig.cf.feed(**telemetry(info=0))
    rig.fly(0.2, SETPOINT)
    assert rig.heartbeats()[-1] == (False, False)
    rig.cf.feed(**telemetry(info=ARMED_INFO))
    rig.fly(0.2, SETPOINT)
    assert rig.heartbeats()[-1] == (True, False)
    # Disarm: zero thrust, then the supervisor's disarm.
    rig.step(command="disarm")
    assert [c[1:] for c in rig.cf.calls[-2:]] == [("setpoint", (0.0, 0.0, 0.0, 0)),
                                                   ("arming_request", (False,))]


def test_ground_link_cut_without_telemetry_descends_level_at_nine_tenths_thrust(rig):
    """No log block ever (no vertical speed): the old fixed fraction, said once, and the
    land_disarm_s backstop."""
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(1.0, SETPOINT)
    last = rig.clock.t
    while rig.bridge.descent is None:
        rig.step()
        assert rig.clock.t - last < 0.35
    began = rig.clock.t
    assert PROFILE.ground_link_timeout_s <= began - last + 1e-9 <= 0.31
    rig.fly(1.0, None)
    sends = rig.cf.named("setpoint")
    # Never a gap the firmware would see (it levels out after 0.5 s): one per tick.
    times = np.array([c[0] for c in sends if c[0] > last - 0.5])
    assert np.diff(times).max() < 0.011
    units = PROFILE.thrust_units(0.9 * SETPOINT[3] * MAX_THRUST)
    roll, pitch, yaw, thrust = sends[-1][2]
    assert (roll, pitch, thrust) == (0.0, 0.0, units) and units < 0.9 * 0.6 * 60000 + 1
    assert yaw == pytest.approx(math.degrees(SETPOINT[2]))
    assert any(t.startswith("descending: no setpoint from the ground for 0.30 s")
               for t in rig.texts()), rig.texts()
    assert sum(t.startswith("descent: no vertical speed for 0.2 s: flying 0.9 of the last")
               for t in rig.texts()) == 1, rig.texts()
    assert rig.heartbeats()[-1][1]              # the ground sees failsafe
    # Latched: the ground's setpoints coming back do not lift it again ...
    rig.fly(0.3, (0.0, 0.0, 0.0, 0.8))
    assert rig.cf.named("setpoint")[-1][2][3] == units
    # ... and without the ground the motors stop after land_disarm_s.
    while rig.bridge.armed and rig.clock.t - began < PROFILE.land_disarm_s + 1:
        rig.step()
    assert rig.clock.t - began == pytest.approx(PROFILE.land_disarm_s, abs=0.011)
    assert rig.cf.calls[-1][1:] == ("arming_request", (False,))
    assert any(t.startswith("landed: motors stopped") for t in rig.texts())


def test_forced_disarm_is_a_latched_emergency_stop(rig):
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(0.5, SETPOINT)
    for _ in range(3):
        rig.step(command="force", setpoint=SETPOINT)
    assert len(rig.cf.named("emergency_stop")) == 1
    sent = len(rig.cf.named("setpoint"))
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(0.5, SETPOINT)
    assert len(rig.cf.named("setpoint")) == sent           # nothing after the stop
    assert len(rig.cf.named("arming_request")) == 1        # the later arm was refused
    assert rig.acks()[-1] == mavlink.MAV_RESULT_DENIED
    assert rig.heartbeats()[-1] == (False, True)
    assert "EMERGENCY STOP LATCHED" in rig.bridge.readout()
    # The whole text reaches the ground, in two STATUSTEXT chunks of <= 50 characters.
    texts = rig.texts(chunks=True)
    i = texts.index("emergency stop: latched until the Crazyflie is")
    assert texts[i + 1] == "rebooted" and ESTOP_TEXT in rig.texts()
    assert "arming refused: " + ESTOP_TEXT in rig.texts()
    assert rig.bridge.summary()["emergency_stop_latched"]


def test_telemetry_to_the_ground_and_low_battery(rig):
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(0.2, SETPOINT)
    rig.cf.feed(**telemetry(roll=12.0, pitch=5.0, yaw=30.0, vbat=3.35, info=ARMED_INFO))
    rig.fly(0.5, SETPOINT)
    att = [m for m in rig.heard if m.get_type() == "ATTITUDE"]
    assert len(att) == 1                        # one per log block, never repeated
    # stabilizer.pitch is positive nose up, as NED's pitch is.
    assert (att[0].roll, att[0].pitch) == pytest.approx((math.radians(12), math.radians(5)))
    assert att[0].yaw == pytest.approx(-math.radians(30))           # NED yaw is clockwise
    assert [m.voltage_battery for m in rig.heard if m.get_type() == "SYS_STATUS"][-1] == 3350
    assert rig.texts().count("battery low: 3.35 V") == 1 and rig.bridge.descent is None
    rig.cf.feed(**telemetry(vbat=3.1, info=ARMED_INFO))
    rig.step(setpoint=SETPOINT)
    assert rig.bridge.descent == "battery 3.10 V below 3.2 V"
    # A bad block is counted, never used.
    rig.cf.feed(**telemetry(vbat=math.nan, info=ARMED_INFO))
    assert rig.bridge.link.telemetry_rejected == 1 and rig.bridge.link.telemetry[0].vbat_v == 3.1


def test_extpose_forwarded_once_per_frame_with_the_right_quaternion(rig):
    R = RotationMatrix(RollPitchYaw(0.1, -0.2, 0.7)).matrix()
    p = np.array([0.5, -0.25, 1.2])
    rig.step(pose=(1_000_000, p, R))
    rig.step(pose=(1_000_000, p, R))           # the same frame again
    rig.step(pose=(990_000, p, R))             # an older one
    (x, y, z, qx, qy, qz, qw), = [c[2] for c in rig.cf.named("extpose")]
    assert (x, y, z) == pytest.approx(p, abs=1e-6)
    # The quaternion (cflib's x, y, z, w order) is R's, in the z-up world.
    back = RotationMatrix(Quaternion(np.array([qw, qx, qy, qz]))).matrix()
    np.testing.assert_allclose(back, R, atol=1e-6)
    q = RotationMatrix(R).ToQuaternion()
    assert np.allclose([qx, qy, qz, qw], [q.x(), q.y(), q.z(), q.w()], atol=1e-6) or \
        np.allclose([qx, qy, qz, qw], [-q.x(), -q.y(), -q.z(), -q.w()], atol=1e-6)
    rig.step(pose=(1_010_000, p + 0.01, R))
    assert len(rig.cf.named("extpose")) == 2 and rig.bridge.summary()["extposes_forwarded"] == 2


def test_telemetry_decoders_survive_1e5_random_inputs():
    rng = np.random.default_rng(20240607)
    names = [n for n, *_ in cfl.LOG_VARIABLES]
    pool = [math.nan, math.inf, -math.inf, 1e300, -1e300, "3.7", None, True, [], {}, b"\x01",
            np.float32(1.5), np.nan, 2**70, -1, 65536, 70000]
    accepted = 0
    for k in range(100_000):
        data = {}
        for n in names:
            if rng.random() < 0.97:
                r = rng.random()
                wide = {"pm.vbat": 6, "stateEstimate.z": 130, "stateEstimate.vz": 26}
                data[n] = (pool[rng.integers(len(pool))] if r < 0.1 else
                           int(rng.integers(-10, 70000)) if n == "supervisor.info" and r < 0.9
                           else float(rng.uniform(-1 if n == "pm.vbat" else -wide.get(n, 200),
                                                  wide.get(n, 200))))
        if rng.random() < 0.05:
            data[str(rng.integers(1000))] = pool[rng.integers(len(pool))]
        if rng.random() < 0.01:
            data = pool[rng.integers(len(pool))]
        t = cfl.decode_telemetry(data)
        if t is not None:
            accepted += 1
            assert all(math.isfinite(a) and abs(a) <= 180 for a in t[:3]), data
            assert 0 <= t.vbat_v <= 5 and isinstance(t.info, int) and 0 <= t.info <= 0xFFFF
            assert abs(t.z_m) <= 100 and abs(t.vz_mps) <= 20 and math.isfinite(t.z_m + t.vz_mps)
        assert cfl.decode_arm_response(data if k % 2 else bytes(rng.integers(0, 256, 3))) \
            in (None, True, False)
    assert 5_000 < accepted < 60_000, accepted      # both sides of every check were met
    assert cfl.decode_telemetry(telemetry(roll=180.0, vbat=5.0, info=0xFFFF)) is not None
    assert cfl.decode_telemetry(telemetry(z=-100.0, vz=20.0))[5:] == (-100.0, 20.0)
    for bad in (dict(roll=180.01), dict(vbat=-0.01), dict(info=True), dict(yaw="1"),
                dict(info=1.0), dict(pitch=math.inf), dict(z=100.01), dict(vz=-20.01),
                dict(z=math.nan), dict(vz=math.inf), dict(vz="0"), dict(z=None)):
        assert cfl.decode_telemetry(telemetry(**bad)) is None, bad


def test_link_drop_descends_reconnects_with_back_off_and_never_blocks(rig):
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(0.5, SETPOINT)
    rig.cf.reachable = False
    rig.cf.lose_link()
    dropped = rig.clock.t
    t0 = time.perf_counter()
    rig.fly(1.0, SETPOINT)
    assert time.perf_counter() - t0 < 1.0              # 100 ticks of failed reconnects
    assert rig.bridge.descent == "link to the Crazyflie lost"
    assert rig.heartbeats()[-1][1]
    opens = [c[0] - dropped for c in rig.cf.named("open_link")[1:]]
    # At once, then after a back-off doubling from 0.1 s: 0.1, 0.3, 0.7 s.
    assert np.allclose(opens, [0.01, 0.11, 0.31, 0.71], atol=0.006), opens
    assert any("link to the Crazyflie lost" in t for t in rig.texts())
    assert sum("reconnect failed" in t for t in rig.texts()) == 1     # once per reason
    rig.cf.reachable = True
    rig.fly(0.6, SETPOINT)
    assert rig.bridge.link.connected and rig.bridge.armed     # back within 2 s: descending on
    assert any(t.startswith("reconnected to the Crazyflie after") for t in rig.texts())
    assert rig.cf.named("setpoint")[-1][2][3] == rig.bridge.descent_law.units
    # Down longer than the firmware's 2 s motor cut: the bridge disarms it.
    rig.cf.reachable = False
    rig.cf.lose_link()
    rig.fly(2.5, SETPOINT)
    rig.cf.reachable = True
    rig.fly(4.5, SETPOINT)
    assert not rig.bridge.armed
    assert any("had stopped the motors" in t for t in rig.texts()), rig.texts()


def test_sender_sends_only_the_newest_when_the_radio_blocks(tmp_path):
    """The real sender thread and main loop (run) on the wall clock: one send blocks 0.2 s;
    the loop keeps its deadlines, and the next value sent is the newest, not a backlog."""
    r = Rig(threaded=True, clock=time.monotonic)
    r.cf.clock = time.monotonic
    stop = threading.Event()

    def ground():
        r.ground.send(msgs.arm_command(1, True), r.bridge.endpoint.address)
        k = 0
        while not stop.is_set():
            k += 1
            if k < 100:
                r.ground.send(msgs.setpoint(1, 0.0, 0.0, 0.0, k / 1000, time_boot_ms=10 * k),
                              r.bridge.endpoint.address)
            else:                  # past the bridge's --duration: it descends, we disarm
                r.ground.send(msgs.arm_command(1, False), r.bridge.endpoint.address)
            if k == 30:
                r.cf.block_once_s = 0.2
            time.sleep(0.01)

    g = threading.Thread(target=ground)
    g.start()
    try:
        summary = run([r.bridge], duration_s=0.8, output_dir=str(tmp_path))
    finally:
        stop.set()
        g.join()
        r.close()
    assert r.cf.unblocked.is_set()
    assert summary["max_lateness_s"] < 0.1 and summary["deadline_misses"] <= 2, summary
    descent = summary["drones"][0]["descents"][0]
    assert descent["why"] == "the bridge's --duration is over"
    flown = [c for c in r.cf.named("setpoint") if c[0] < descent["t"]]
    units, times = [c[2][3] for c in flown], [c[0] for c in flown]
    gap = int(np.argmax(np.diff(times)))
    assert np.diff(times)[gap] >= 0.19
    # Thrust rose every 10 ms: across the 0.2 s block the value jumps ~20 steps at once.
    step = PROFILE.thrust_units(0.030 * MAX_THRUST) - PROFILE.thrust_units(0.029 * MAX_THRUST)
    assert (units[gap + 1] - units[gap]) / step > 12
    assert all(b >= a for a, b in zip(units, units[1:])), units      # never an older value
    assert not r.bridge.armed and r.cf.calls[-2][1:] == ("arming_request", (False,))
    d = summary["drones"][0]
    for key in ("uri", "connects", "setpoints_sent", "send_rate_hz", "send_cost_p50_s",
                "send_cost_p99_s", "command_latency_p50_s", "command_latency_p99_s",
                "extposes_forwarded", "telemetry_rejected", "emergency_stop_latched",
                "descents", "events"):
        assert key in d, key
    assert d["send_cost_p99_s"] >= 0.19 or d["send_cost_p50_s"] < 1e-3
    assert os.path.exists(tmp_path / "crazyflie_bridge.json")
    print(f"send cost p50 {d['send_cost_p50_s'] * 1e6:.1f} us, p99 "
          f"{d['send_cost_p99_s'] * 1e6:.1f} us; latency p50 "
          f"{d['command_latency_p50_s'] * 1e3:.2f} ms; rate {d['send_rate_hz']:.1f} Hz")


def test_configuration_and_connect_errors_name_the_field(tmp_path):
    text = link_text(str(tmp_path), 1.0, n=3, extra="forward_poses: true")
    sc = load_scenario(DEFAULT_SCENARIO_FILE, SCENARIO, text)

    def fakes(**kw):
        def make(i, uri, cache):
            cf = FakeCrazyflie()
            for k, v in kw.items():
                setattr(cf, k, v)
            return cf
        return make
    bridges = make_bridges(sc, [0, 2], crazyflie_factory=fakes(), threaded=False)
    assert [b.link.uri for b in bridges] == ["udp://127.0.0.1:19850", "udp://127.0.0.1:19852"]
    for b in bridges:
        b.close()
    with pytest.raises(cfl.CrazyflieError, match=r"drone 1: the Crazyflie at "
                       r"udp://127.0.0.1:19851: connection failed \(Too many packets lost\)"):
        make_bridges(sc, [1], crazyflie_factory=fakes(reachable=False), threaded=False)
    with pytest.raises(cfl.CrazyflieError, match="no answer within 0.2 s"):
        make_bridges(sc, [0], crazyflie_factory=fakes(answers=False), connect_timeout_s=0.2)
    with pytest.raises(cfl.CrazyflieError, match=r"flightmode.stabModeYaw read back '0'"):
        make_bridges(sc, [0], crazyflie_factory=fakes(yaw_echo="0"), connect_timeout_s=0.2)
    with pytest.raises(ValueError, match="--drone 5"):
        make_bridges(sc, [5], crazyflie_factory=fakes())
    sc.hardware.drones[1].crazyflie_uri = "udp://192.168.1.5:19850"
    with pytest.raises(ValueError, match=r"hardware.drones\[1\].crazyflie_uri: 192.168.1.5 is "
                       "not loopback"):
        make_bridges(sc, crazyflie_factory=fakes())
    sc.hardware.drones[1].crazyflie_uri = "udp://127.0.0.1:19850"
    with pytest.raises(ValueError, match=r"drones\[1\].crazyflie_uri: .* is drone 0's too"):
        make_bridges(sc, crazyflie_factory=fakes())
    sc.hardware.drones[1].crazyflie_uri = ""
    sc.hardware.drones[2].profile = "crazyflie21"
    with pytest.raises(ValueError, match=r"quads\[2\] \(system.quad\): max_thrust 0.6592 N "
                       r"differs .* 'crazyflie21'.* 0.4395 N"):
        make_bridges(sc, crazyflie_factory=fakes())
    sc.hardware.forward_poses = False
    with pytest.raises(ValueError, match="hardware.forward_poses"):
        make_bridges(sc, crazyflie_factory=fakes())
    assert statustext_chunks("x" * 120) == [b"x" * 50, b"x" * 50, b"x" * 20]


def test_commands_wait_for_the_link_and_close_never_hangs_without_one(rig):
    rig.step(command="arm", setpoint=SETPOINT)
    rig.fly(0.2, SETPOINT)
    rig.cf.reachable = False
    rig.cf.lose_link()
    rig.step(command="disarm")
    assert not rig.bridge.armed and rig.cf.named("arming_request") == \
        [rig.cf.named("arming_request")[0]]                # the disarm waits for the link
    rig.cf.reachable = True
    for _ in range(300):                                   # back-off: at most 2 s
        if rig.bridge.link.connected:
            break
        rig.step()
    assert rig.bridge.link.connected
    reopened = rig.cf.named("open_link")[-1][0]
    assert [c[1:] for c in rig.cf.calls if c[0] >= reopened][-2:] == \
        [("setpoint", (0.0, 0.0, 0.0, 0)), ("arming_request", (False,))]
    # The real sender thread, no link and a command queued: close() still joins it at once.
    r = Rig(threaded=True, clock=time.monotonic)
    r.cf.reachable = False
    r.cf.lose_link()
    r.bridge.link.request("disarm")
    thread = r.bridge.link._thread
    t0 = time.perf_counter()
    r.close()
    assert time.perf_counter() - t0 < 1.0 and not thread.is_alive()


# --- the bridge's own descent on the drone's vertical speed (crazyflie_descent.py) -------


def descend(rig, fraction=0.6, vz=0.0, z=1.0):
    """Arm, fly 0.5 s at ``fraction`` of max thrust with a log block (``vz`` m/s, ``z`` m)
    every tick, then fall silent until the bridge descends: the descent's base thrust, N."""
    rig.step(command="arm", setpoint=(0.0, 0.0, 0.3, fraction))
    for _ in range(50):
        rig.cf.feed(**telemetry(info=ARMED_INFO, vz=vz, z=z))
        rig.step(setpoint=(0.0, 0.0, 0.3, fraction))
    while rig.bridge.descent is None:
        rig.cf.feed(**telemetry(info=ARMED_INFO, vz=vz, z=z))
        rig.step()
    base_n = rig.bridge.descent_law.base_n
    assert base_n == pytest.approx(fraction * MAX_THRUST, rel=1e-6)   # its last thrust
    return base_n


def hold(rig, vz, seconds, z=1.0, feed=True):
    """Tick ``seconds`` with a log block of ``vz`` (m/s) and ``z`` (m) each tick (none if not
    ``feed``): the thrust units the fake commander received, one per tick."""
    out = []
    for _ in range(round(seconds / 0.01)):
        if feed:
            rig.cf.feed(**telemetry(info=ARMED_INFO, vz=vz, z=z))
        rig.step()
        out.append(rig.cf.named("setpoint")[-1][2][3])
    return out


def test_descent_thrust_rises_sinking_too_fast_and_falls_sinking_too_slow(rig):
    base_n = descend(rig)
    p, v = PROFILE, PROFILE.descent_speed_mps
    # Sinking at the asked speed: the error is zero, so is the integral: the last thrust.
    assert set(hold(rig, -v, 0.5)) == {p.thrust_units(base_n)}
    # 0.2 m/s too fast: kp lifts it at once, the integral further every tick ...
    fast = hold(rig, -v - 0.2, 0.5)
    integral = 0.01 * 0.2 * np.arange(1, len(fast) + 1)
    want = [p.thrust_units(base_n * (1 + p.descent_kp * 0.2 + p.descent_ki * i))
            for i in integral]
    assert np.abs(np.array(fast) - want).max() <= 1, (fast[:3], want[:3])
    assert fast[0] > 1.09 * p.thrust_units(base_n) and min(np.diff(fast)) > 0
    # ... 0.2 m/s too slow: it drops at once and keeps dropping, below the last thrust.
    slow = hold(rig, -v + 0.2, 1.0)
    assert slow[0] < fast[-1] - 0.19 * p.thrust_units(base_n) and max(np.diff(slow)) < 0
    assert slow[-1] < p.thrust_units(base_n)
    # Far too fast for 3 s: the upper clamp; the integral did not wind up meanwhile, so back
    # at the asked speed the thrust leaves the clamp at once.
    top = p.thrust_units(p.descent_factor_max * base_n)
    assert hold(rig, -v - 0.7, 3.0)[-1] == top and hold(rig, -v, 0.01)[0] < 0.95 * top
    assert not any(t.startswith("descent: no vertical speed") for t in rig.texts())


def test_descent_sheds_the_payload_share_when_the_payload_lands(rig):
    """A 1-D flight under the bridge: m dv/dt = thrust - m g, the thrust from the units the
    fake commander received (the profile's thrust_newtons), a log block every 20 ms with the
    vz of the tick before. It hovers at 40.2 g (its own 32.5 g and its payload share); 2.5 s
    into the descent the payload lands and the mass steps to 32.5 g: its last thrust now
    lifts it. Within 2 s it sinks at 0.3 +- 0.1 m/s again, and it never climbs 0.5 s."""
    g, loaded, own = 9.81, 0.0402, PROFILE.mass_kg
    assert own == 0.0325
    base_n = descend(rig, loaded * g / MAX_THRUST)
    v, z, step_t, dt, vs, seen = 0.0, 3.0, 2.5, 0.01, [], 0.0
    for k in range(800):
        t = k * dt
        if k % 2 == 0:                              # LOG_PERIOD_MS, a tick late
            rig.cf.feed(**telemetry(info=ARMED_INFO, vz=seen, z=z))
        seen = v
        rig.step()
        assert rig.bridge.armed, (t, v, rig.texts()[-1])
        thrust = PROFILE.thrust_newtons(rig.cf.named("setpoint")[-1][2][3])
        m = loaded if t < step_t else own
        for _ in range(10):
            v += dt / 10 * (thrust / m - g)
            z += dt / 10 * v
        vs.append(v)
    vs = np.array(vs)
    t = dt * np.arange(len(vs))
    assert thrust < 0.85 * base_n                   # the integral took the share off
    settled = vs[(t >= step_t + 2.0)]
    assert np.abs(settled + 0.3).max() <= 0.1, settled.min()
    assert np.abs(vs[(t > 1.6) & (t < step_t)] + 0.3).max() <= 0.1     # loaded too
    climbing = vs[t >= step_t] > 0
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, climbing.astype(int), 0])))[::2]
    longest = dt * (runs.max() if len(runs) else 0)
    print(f"payload lands: peak vz {vs[t >= step_t].max():+.3f} m/s, climbing {longest:.2f} s; "
          f"2 s on {settled.min():.3f}..{settled.max():.3f} m/s, thrust {thrust / base_n:.3f}")
    assert longest <= 0.5


def test_touchdown_under_the_touchdown_height_stops_the_motors_within_0_4_s(rig):
    """The ground alive (setpoints and the drone's mocap pose) and the battery low: the
    bridge descends; the estimate's z under touchdown_height_m stops the motors within
    0.4 s, but only while the bridge forwards the pose (else z is no height)."""
    R, frame = np.eye(3), [1_000_000]

    def tick(z, vz, vbat=3.9, pose=True, setpoint=True):
        rig.cf.feed(**telemetry(info=ARMED_INFO, vz=vz, z=z, vbat=vbat))
        frame[0] += 10_000
        rig.step(setpoint=(0.0, 0.0, 0.3, 0.6) if setpoint else None,
                 pose=(frame[0], np.array([0.0, 0.0, z]), R) if pose else None)

    rig.step(command="arm", setpoint=(0.0, 0.0, 0.3, 0.6))
    for _ in range(30):
        tick(0.4, 0.0)
    tick(0.4, 0.0, vbat=3.1)
    assert rig.bridge.descent.startswith("battery 3.10 V")
    z, below = 0.4, None
    while rig.bridge.armed:
        z = max(z - 0.003, 0.0)                      # 0.3 m/s down to the floor
        tick(z, -0.3 if z > 0 else 0.0, vbat=3.1)
        if below is None and z < PROFILE.touchdown_height_m:
            below = rig.clock.t
        assert rig.clock.t < 1002.5
    took = rig.clock.t - below
    assert PROFILE.touchdown_hold_s - 0.011 <= took <= 0.4, took
    assert [c[1:] for c in rig.cf.calls[-2:]] == [("setpoint", (0.0, 0.0, 0.0, 0)),
                                                   ("arming_request", (False,))]
    assert rig.texts()[-1].startswith("landed: height 0.0") and "under 0.05 m" in rig.texts()[-1]
    assert rig.bridge.descents[-1]["end"] == rig.texts()[-1]
    # No pose forwarded for a while: the same z under the height does not stop them ...
    rig.fly(0.5, None)
    rig.step(command="arm", setpoint=(0.0, 0.0, 0.3, 0.6))
    for _ in range(30):
        tick(0.0, -0.3, pose=False)
    while rig.bridge.descent is None:
        tick(0.0, -0.3, pose=False, setpoint=False)
    for _ in range(100):
        tick(0.0, -0.3, pose=False, setpoint=False)
    assert rig.bridge.armed
    # ... the pose back, they do.
    for _ in range(40):
        tick(0.0, -0.3, setpoint=False)
    assert not rig.bridge.armed and rig.texts()[-1].startswith("landed: height")


def test_not_sinking_at_the_least_thrust_stops_the_motors(rig):
    """No pose (the ground dead: the estimate's z is its last extpose): a drone sinking as
    asked flies on; on the floor (vz ~ 0) the factor winds down to its lower clamp and
    touchdown_still_s later the motors stop, long before land_disarm_s."""
    base_n = descend(rig, vz=-0.3)
    hold(rig, -0.3, 3.0)
    hold(rig, 0.04, 0.5)                             # slowing down is not yet the floor
    assert rig.bridge.armed
    began = rig.clock.t - 0.5
    sent = hold(rig, 0.01, 3.0)
    assert not rig.bridge.armed
    took = rig.cf.named("arming_request")[-1][0] - began
    assert PROFILE.touchdown_still_s <= took <= 2.5, took
    flown = [u for u in sent if u > 0]
    assert flown[-1] == PROFILE.thrust_units(PROFILE.descent_factor_min * base_n)
    assert rig.texts()[-1].startswith("landed: not sinking at the least thrust")


def test_descent_falls_back_to_the_fixed_fraction_without_vz_and_back(rig):
    base_n = descend(rig)
    p = PROFILE
    fixed = p.thrust_units(p.descent_thrust_fraction * base_n)
    law = hold(rig, -0.4, 0.5)
    # The last block is still fresh for descent_telemetry_timeout_s: the law on it ...
    stale = hold(rig, None, 0.19, feed=False)
    assert fixed not in stale and min(np.diff(law + stale)) > 0
    # ... then the fixed fraction, said once.
    gone = hold(rig, None, 0.5, feed=False)
    assert gone[1:] == [fixed] * (len(gone) - 1), gone[:3]
    said = [t for t in rig.texts() if t.startswith("descent: no vertical speed for 0.2 s")]
    assert len(said) == 1
    # The speed back: the law again (integral kept: above the fixed fraction), then gone
    # again: the fixed fraction, without a second word.
    back = hold(rig, -0.3, 0.3)
    assert min(back) > fixed and "descent: vertical speed back: sinking at 0.3 m/s" in rig.texts()
    assert hold(rig, None, 0.5, feed=False)[-1] == fixed
    assert len([t for t in rig.texts() if t.startswith("descent: no vertical")]) == 1


def test_descent_fields_are_checked():
    import dataclasses

    from qpdrake.model.crazyflie import CrazyflieProfileError
    for field, value in (("descent_speed_mps", 0.0), ("descent_speed_mps", 1.5),
                         ("descent_ki", 0.0), ("descent_kp", -0.1), ("descent_factor_min", 1.0),
                         ("descent_factor_max", 0.9), ("touchdown_height_m", 0.5),
                         ("touchdown_still_s", math.nan), ("descent_telemetry_timeout_s", 0)):
        with pytest.raises(CrazyflieProfileError, match=field):
            dataclasses.replace(PROFILE, **{field: value}).validate()
    for name in ("crazyflie21", "crazyflie21_upgrade", "crazyflie21_brushless"):
        prof = load_crazyflie_profile(name)
        assert (prof.descent_speed_mps, prof.descent_kp, prof.descent_ki) == (0.3, 0.5, 0.8)
