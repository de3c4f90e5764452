"""A simulated Crazyflie 2.x behind CRTP over UDP: hwsim's Crazyflie mode.

``qpdrake hwsim`` with ``hwsim.firmware: crazyflie`` opens one of these per drone at the
port of its ``udp://`` URI (``hardware.drones[i].crazyflie_uri``), and the stock cflib
client connects to it as to a Crazyflie (codec: ``bridges/crtp.py``). As far as a client
can see it behaves like the firmware (crazyflie-firmware ``src/modules/src``):

- services: link echo (cflib's pings) and source packet, CRTP protocol version 12, no
  memories, the null packet of cflib's UDP scan answered; log (``log.c``) and param
  (``param_logic.c``) TOCs v2 (``LOG_TOC``, ``PARAM_TOC``) with CRCs, so cflib's TOC cache
  (``rw_cache``) skips the download on the next connect; log blocks and LOG_DATA at each
  block's period on hwsim's clock, param reads and writes (``crtp.LogBlocks``,
  ``crtp.ParamTable``);
- commander rpyt (``crtp_commander_rpyt.c``): thrust locked until one setpoint with thrust
  0; below 1000 units is 0, above 60000 clamped; roll and pitch angles (rates with
  ``flightmode.stabModeRoll/Pitch`` 0), yaw a rate (``stabModeYaw`` 0, the legacy
  inverted sign) or an absolute angle (1);
- supervisor (``supervisor.c``, ``supervisor_state_machine.c``, ``crtp_supervisor.c``):
  arming ``[1, arm]`` answered ``[0x81, success, isArmed]``; motors only when armed (as
  with CONFIG_MOTORS_REQUIRE_ARMING, so the bridge's arming is always exercised); while
  flying, no setpoint for 0.5 s levels out (roll = pitch = 0, yaw held, thrust kept), for
  2 s stops the motors, locked until reboot; an emergency stop (supervisor ``[3]``,
  localization type 3, ``stabilizer.stop``, a lapsed e-stop watchdog) locks at once;
  armed 30 s without flying, or landed 3 s: disarmed; ``supervisor.info`` its bitfield;
- localization (``crtp_localization_service.c``): external poses (ch 1 type 8) and
  positions (ch 0) counted, the newest the estimate's position. hwsim adds a check the
  firmware lacks: arming is refused ("can be armed" false) without an external pose in
  the last ``EXTPOSE_FRESH_S``: the estimator needs the mocap, and a bridge that arms
  without feeding it is wrong.

Anything malformed or unknown is counted and ignored; no datagram raises or half-applies.

Sign conventions (what the bridge must send): qpdrake's angles are Drake RollPitchYaw in
the z-up world with an FLU body, positive pitch dipping the nose. cflib's
``send_setpoint(roll_deg, pitch_deg, yaw, thrust)`` takes those angles in degrees,
``roll_deg = degrees(roll)``, ``pitch_deg = degrees(pitch)``: cflib puts ``-pitch_deg`` on the
wire, the firmware's legacy frame in which pitch is inverted (stabilizer_types.h), and
this model negates it back. With ``stabModeYaw`` 1 the yaw field is the absolute yaw in
degrees, counter-clockwise from the mocap's x axis (the estimator is fed the mocap pose);
with 0 it is a rate in deg/s, clockwise positive. Logged ``stabilizer.roll/pitch/yaw``
are the estimator's (kalman_core.c): degrees, pitch inverted (nose up positive).
"""

import math
import socket
import time

import numpy as np

from ..bridges import crtp
from ..bridges.crtp import TocEntry as E
from ..link.mavwire import bind_socket
from ..model.crazyflie import MAX_THRUST_UNITS, MIN_THRUST_UNITS

# What a client can log, by id: stabilizer roll, pitch (nose up positive), yaw (deg) and
# thrust (units), the estimate's x, y, z (m) and vz (m/s), pm.vbat (V), supervisor.info.
_F = crtp.LOG_FLOAT
LOG_TOC = crtp.Toc([E("stabilizer", "roll", _F), E("stabilizer", "pitch", _F),
                    E("stabilizer", "yaw", _F), E("stabilizer", "thrust", _F),
                    E("stateEstimate", "x", _F), E("stateEstimate", "y", _F),
                    E("stateEstimate", "z", _F), E("stateEstimate", "vz", _F),
                    E("pm", "vbat", _F), E("supervisor", "info", crtp.LOG_UINT16)], "log")
# What a client can read and write, by id, with the firmware's defaults: stabilization of
# roll, pitch, yaw (0 rate, 1 angle), the high-level commander (0 off), the controller and
# estimator (0 automatic; recorded, the onboard PID is qpdrake's), stop (nonzero: e-stop).
_RW = crtp.PARAM_UINT8 | crtp.PARAM_CORE
PARAM_TOC = crtp.Toc([E("flightmode", "stabModeRoll", _RW), E("flightmode", "stabModePitch", _RW),
                      E("flightmode", "stabModeYaw", _RW), E("commander", "enHighLevel", _RW),
                      E("stabilizer", "controller", _RW), E("stabilizer", "estimator", _RW),
                      E("stabilizer", "stop", _RW)], "param")
PARAM_DEFAULTS = {"flightmode.stabModeRoll": 1, "flightmode.stabModePitch": 1,
                  "flightmode.stabModeYaw": 0, "commander.enHighLevel": 0,
                  "stabilizer.controller": 0, "stabilizer.estimator": 0, "stabilizer.stop": 0}
_MODES = ("flightmode.stabModeRoll", "flightmode.stabModePitch", "flightmode.stabModeYaw")

# Supervisor timings (supervisor.c, platform_defaults.h), s: commander watchdog level-out
# and shutdown, thrust over idle this recently counts as flying, armed this long without
# flying disarms, landed this long disarms, the emergency-stop watchdog's period.
WDT_LEVEL_OUT_S = 0.5
WDT_SHUTDOWN_S = 2.0
FLYING_HYSTERESIS_S = 2.0
PREFLIGHT_TIMEOUT_S = 30.0
LANDING_TIMEOUT_S = 3.0
ESTOP_WATCHDOG_S = 1.0
# hwsim's arming check: an external pose at most this old, s (module docstring).
EXTPOSE_FRESH_S = 1.0
# Supervisor states (supervisor_state_machine.c) this model has; the motors may run in
# the last four.
PREFLIGHT, LOCKED = "pre-flight", "locked"
READY, FLYING, LEVEL_OUT, LANDED = "ready to fly", "flying", "warning, level out", "landed"
MOTORS = (READY, FLYING, LEVEL_OUT, LANDED)
# The link port's source packet (crtpservice.c): cflib checks the name to use versions.
_SOURCE = b"Bitcraze Crazyflie".ljust(crtp.MAX_DATA, b"\0")


class CrazyflieFirmware:
    """One simulated Crazyflie (module docstring); hwsim polls it and asks for its output."""

    def __init__(self, index, quad, profile, address, sense, battery_v=4.1, drain_v_per_s=0.0,
                 allow_network=False):
        """``quad``: its QuadParams (max_thrust caps the output); ``profile``: its
        CrazyflieProfile (the thrust curve); ``address``: (host, port) to listen on (port 0:
        any); ``sense()``: (roll, pitch, yaw rad in qpdrake's convention, vertical speed m/s)
        as its IMU and estimator see them; battery at release (V) and its drain (V/s)."""
        self.i, self.quad, self.profile, self.sense = index, quad, profile, sense
        self.sock = bind_socket(socket.SOCK_DGRAM, address, allow_network,
                                f"hardware.drones[{index}].crazyflie_uri")
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        # Where answers go: send_now; hwsim replaces it to pass them through its faults.
        self.transmit = lambda data, addr, now: self.send_now(data, addr)
        self.battery_v, self.drain = battery_v, drain_v_per_s
        self.log = crtp.LogBlocks(LOG_TOC)
        self.param_table = crtp.ParamTable(PARAM_TOC, PARAM_DEFAULTS)
        self.params = self.param_table.values     # "group.name" -> value
        self.boot = None                  # hwsim clock at the first datagram or poll, s
        self.peer = None                  # the client's (host, port): log data goes there
        self.state, self.arm_request, self.lock_reason = PREFLIGHT, False, None
        self.armed_at = self.landed_at = None
        self.estop_requested, self.estop_watchdog_at, self.thrust_locked = False, None, True
        self.sp, self.units = None, 0     # last setpoint (crtp.Setpoint), its thrust (units)
        self.setpoint_at = self.thrust_at = -math.inf
        self.att = [0.0, 0.0, 0.0]        # attitude setpoint of rate-mode axes, rad
        self._last_output = None
        self.extpose_at, self.extpose_max_gap = -math.inf, 0.0
        self.position = (0.0, 0.0, 0.0)   # the newest external position, m
        self._refused, self.events = None, []       # the last refusal's reason; the log
        self.counts = dict(setpoints=0, setpoints_invalid=0, extpose=0, extpos=0,
                           extpose_invalid=0, arming_refused=0, log_info=0, log_items=0,
                           param_info=0, param_items=0, param_reads=0, param_writes=0,
                           log_packets=0, echoes=0, clients=0, unknown=0, malformed=0,
                           send_errors=0)
        self._ports = {crtp.LINK: self._link, crtp.PLATFORM: self._platform,
                       crtp.MEMORY: self._memory, crtp.LOG: self._log, crtp.PARAM: self._param,
                       crtp.COMMANDER: self._commander, crtp.LOCALIZATION: self._localization,
                       crtp.GENERIC_COMMANDER: self._generic, crtp.SUPERVISOR: self._supervisor}

    # --- bookkeeping ------------------------------------------------------------------

    def event(self, t, what):
        """Log (flight time s, unix time s, what)."""
        self.events.append((round(t, 4), time.time(), what))

    @property
    def armed(self):
        """True while the supervisor lets the motors run."""
        return self.state in MOTORS

    def ready(self):
        """Armed and given thrust: the hand launch may let go."""
        return self.armed and self.units > 0

    def battery(self, flight_t):
        """Battery voltage, V."""
        return self.battery_v - self.drain * max(flight_t, 0.0)

    def can_arm(self, now):
        """The supervisor would arm now (and hwsim's external-pose check passes)."""
        return self.state == PREFLIGHT and now - self.extpose_at <= EXTPOSE_FRESH_S

    def info_bitfield(self, now):
        """supervisor.info (supervisor.c updateLogData): bit 0 can be armed, 1 is armed, 2
        auto armed (never), 3 can fly, 4 is flying, 5 tumbled, 6 locked, 7 crashed (never)."""
        return (self.can_arm(now) | self.arm_request << 1 | (self.state in MOTORS) << 3 |
                (self.state in (FLYING, LEVEL_OUT)) << 4 | (self.state == LOCKED) << 6)

    def summary(self):
        """What hwsim.json says of this drone: state, events, parameters, counters."""
        return dict(armed=self.armed, state=self.state, lock_reason=self.lock_reason,
                    thrust_locked=self.thrust_locked, events=self.events,
                    params=dict(self.params), extpose_max_gap_s=self.extpose_max_gap,
                    log_blocks=len(self.log.blocks),
                    crtp_address=f"{self.address[0]}:{self.address[1]}", **self.counts)

    def close(self):
        """Stop listening (free the port)."""
        self.sock.close()

    # --- UDP --------------------------------------------------------------------------

    def receive(self):
        """The datagrams that arrived, [(bytes, (host, port))], without acting on them."""
        out = []
        while True:
            try:
                out.append(self.sock.recvfrom(2048))
            except (ConnectionRefusedError, ConnectionResetError):
                continue            # an ICMP error for an earlier answer: not a datagram
            except OSError:         # nothing more (BlockingIOError), or closed
                return out

    def send_now(self, data, addr):
        """Send one datagram to ``addr`` at once."""
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.counts["send_errors"] += 1

    def poll(self, now, flight_t):
        """Take what arrived, answer it and send the log data due; True if the setpoints,
        arming or parameters changed. (hwsim instead routes ``receive`` through its faults
        to ``handle``, then calls ``stream``.)"""
        took = False
        for data, addr in self.receive():
            took |= self.handle(data, addr, now, flight_t)
        self.stream(now, flight_t)
        return took

    def handle(self, datagram, addr, now, flight_t):
        """Act on one datagram from ``addr``; True if it changed what the firmware does."""
        if self.boot is None:
            self.boot = now
        pkt = crtp.split(datagram)
        if pkt is None:
            return self._bad()
        port, ch, data = pkt
        if addr != self.peer:
            self.peer = addr
            self.counts["clients"] += 1
            self.event(flight_t, f"client {addr[0]}:{addr[1]}")
        handler = self._ports.get(port)
        if handler is None:
            return self._bad("unknown")
        return bool(handler(ch, data, addr, now, flight_t))

    def _reply(self, port, ch, data, addr, now):
        """Answer ``addr`` with one packet (through hwsim's faults when it routes them)."""
        self.transmit(crtp.packet(port, ch, data), addr, now)

    def _bad(self, kind="malformed"):
        """Count a datagram not acted on, under ``kind``; False (nothing changed)."""
        self.counts[kind] += 1
        return False

    # --- services: link, platform, memory, log, param ----------------------------------
    # Port handlers: (channel, data, sender, now, flight_t) -> True if behaviour changed.

    def _link(self, ch, data, addr, now, flight_t):
        if ch == crtp.LINK_ECHO:
            self.counts["echoes"] += 1
            self._reply(crtp.LINK, ch, data, addr, now)
        elif ch == crtp.LINK_SOURCE:
            self._reply(crtp.LINK, ch, _SOURCE, addr, now)
        elif ch == 3 and not data:              # the null packet: cflib's UDP scan probe
            self.transmit(crtp.NULL_PACKET, addr, now)
        elif ch != 2:                           # 2 is the sink: dropped by design
            return self._bad("unknown")
        return False

    def _platform(self, ch, data, addr, now, flight_t):
        if ch == crtp.PLATFORM_VERSION_CH and data[:1] == b"\0":
            version = crtp.PROTOCOL_VERSION.to_bytes(4, "little")
            self._reply(crtp.PLATFORM, ch, b"\0" + version, addr, now)
            return False
        if ch == crtp.PLATFORM_COMMAND_CH and data[:1] == bytes((crtp.PLATFORM_ARM,)):
            # Deprecated arming (platformservice.c): the same answer, on this port.
            ok = len(data) == 2 and data[1] in (0, 1) and self._arm(bool(data[1]), now, flight_t)
            self._reply(crtp.PLATFORM, ch, bytes((crtp.PLATFORM_ARM, ok, self.arm_request)),
                        addr, now)
            return True
        return self._bad("unknown")

    def _memory(self, ch, data, addr, now, flight_t):
        if ch == crtp.MEM_INFO_CH and data == bytes((crtp.MEM_INFO_COUNT,)):
            self._reply(crtp.MEMORY, ch, bytes((crtp.MEM_INFO_COUNT, 0)), addr, now)
            return False
        return self._bad("unknown")

    def _toc(self, toc, port, kind, data, addr, now, extra=b""):
        """A TOC request on ``port``: the info (v2) or one item (v2)."""
        got = toc.answer(data, extra)
        if got is None:
            return self._bad("unknown")
        self.counts[f"{kind}_{got[0]}"] += 1
        self._reply(port, crtp.TOC_CH, got[1], addr, now)
        return False

    def _log(self, ch, data, addr, now, flight_t):
        if ch == crtp.TOC_CH:
            return self._toc(LOG_TOC, crtp.LOG, "log", data, addr, now,
                             bytes((crtp.LOG_MAX_BLOCKS, crtp.LOG_MAX_OPS)))
        answer = self.log.control(data, now) if ch == crtp.LOG_CONTROL_CH else None
        if answer is None:
            return self._bad("malformed" if ch == crtp.LOG_CONTROL_CH else "unknown")
        if answer[2] == crtp.ENOEXEC:
            self.counts["unknown"] += 1
        self._reply(crtp.LOG, ch, answer, addr, now)
        self.stream(now, flight_t)              # a one-shot block goes at once
        return False

    def _log_values(self, now, flight_t):
        """Every LOG_TOC variable's value now, by id, in its units (LOG_TOC's comment)."""
        roll, pitch, yaw, vz = self.sense()
        return (math.degrees(roll), -math.degrees(pitch), math.degrees(yaw), float(self.units),
                *self.position, vz, self.battery(flight_t), self.info_bitfield(now))

    def stream(self, now, flight_t):
        """Send the log blocks due at ``now`` (hwsim clock, s) to the client."""
        if self.boot is None:
            self.boot = now
        due = self.log.due(now)
        if not due:
            return
        values = self._log_values(now, flight_t)
        stamp = round((now - self.boot) * 1000.0)
        for bid, ops in due:
            self.counts["log_packets"] += 1
            if self.peer is not None:
                self._reply(crtp.LOG, crtp.LOG_DATA_CH, self.log.data(bid, ops, values, stamp),
                            self.peer, now)

    def _param(self, ch, data, addr, now, flight_t):
        if ch == crtp.TOC_CH:
            return self._toc(PARAM_TOC, crtp.PARAM, "param", data, addr, now)
        kind, answer, written = self.param_table.request(ch, data)
        if kind in ("malformed", "unknown"):
            self.counts[kind] += 1
        elif kind != "misc":
            self.counts[f"param_{kind}"] += 1
        if written is not None:
            self._set_param(*written, now, flight_t)
        if answer is not None:
            self._reply(crtp.PARAM, ch, answer, addr, now)
        return written is not None

    def _set_param(self, name, value, now, flight_t):
        old = self.params[name]
        self.params[name] = value
        if value != old:
            self.event(flight_t, f"param {name} = {value}")
        if name in _MODES and (value != 0) != (old != 0):
            # The controller restarts from the measured attitude on a mode change.
            k = _MODES.index(name)
            self.att[k] = self.sense()[k]
        self._supervise(now, flight_t)

    # --- the firmware: commander, localization, supervisor -----------------------------

    def _commander(self, ch, data, addr, now, flight_t):
        sp = crtp.decode_setpoint(data) if ch == 0 else None
        if sp is None:
            return self._bad("setpoints_invalid" if ch == 0 else "unknown")
        if sp.thrust == 0 and self.thrust_locked:
            self.thrust_locked = False
            self.event(flight_t, "thrust unlocked (a setpoint with thrust 0)")
        return self._take_setpoint(sp, now, flight_t)

    def _take_setpoint(self, sp, now, flight_t):
        if self.state in MOTORS and self.units > 0:
            self.thrust_at = now
        self.counts["setpoints"] += 1
        self.sp, self.setpoint_at = sp, now
        self.units = 0 if self.thrust_locked or sp.thrust < MIN_THRUST_UNITS else \
            min(sp.thrust, MAX_THRUST_UNITS)
        self._supervise(now, flight_t)
        return True

    def _generic(self, ch, data, addr, now, flight_t):
        if ch == 0 and crtp.decode_generic_stop(data):      # a null setpoint: motors off
            return self._take_setpoint(crtp.Setpoint(0.0, 0.0, 0.0, 0), now, flight_t)
        return self._bad("unknown")

    def _localization(self, ch, data, addr, now, flight_t):
        if ch == crtp.LOC_POSITION_CH:
            p, kind = crtp.decode_extpos(data), "extpos"
        elif ch == crtp.LOC_GENERIC_CH and data[:1] == bytes((crtp.LOC_EXT_POSE,)):
            pose = crtp.decode_extpose(data)
            p, kind = (pose[:3] if pose else None), "extpose"
        elif ch == crtp.LOC_GENERIC_CH and data in (bytes((crtp.LOC_ESTOP,)),
                                                    bytes((crtp.LOC_ESTOP_WATCHDOG,))):
            return self._supervisor(crtp.SUPERVISOR_COMMAND_CH, data, addr, now, flight_t)
        else:
            return self._bad("unknown")
        if p is None:
            return self._bad("extpose_invalid")
        if self.extpose_at > -math.inf:
            self.extpose_max_gap = max(self.extpose_max_gap, now - self.extpose_at)
        self.counts[kind] += 1
        self.extpose_at, self.position = now, tuple(float(v) for v in p)
        return False

    def _supervisor(self, ch, data, addr, now, flight_t):
        if ch == crtp.SUPERVISOR_INFO_CH and len(data) == 1 and 1 <= data[0] <= 0x0C:
            bits = self.info_bitfield(now)
            answer = bits.to_bytes(2, "little") if data[0] == crtp.STATE_BITFIELD else \
                bytes((bits >> (data[0] - 1) & 1,))
            self._reply(crtp.SUPERVISOR, ch, bytes((crtp.RESPONSE | data[0],)) + answer, addr, now)
            return False
        cmd = crtp.decode_supervisor_command(data) if ch == crtp.SUPERVISOR_COMMAND_CH else None
        if cmd is None:
            return self._bad("unknown")
        kind, arg = cmd
        if kind == crtp.ARM:
            ok = self._arm(arg, now, flight_t)
            self._reply(crtp.SUPERVISOR, ch, bytes((crtp.RESPONSE | kind, ok, self.arm_request)),
                        addr, now)
        elif kind == crtp.RECOVER:                  # never crashed: nothing to recover
            self._reply(crtp.SUPERVISOR, ch, bytes((crtp.RESPONSE | kind, 1, 1)), addr, now)
        elif kind == crtp.ESTOP:
            self.estop_requested = True
        else:
            self.estop_watchdog_at = now
        self._supervise(now, flight_t)
        return True

    def _arm(self, do_arm, now, flight_t):
        """supervisorRequestArming: True if the request holds (already so, or done)."""
        self._supervise(now, flight_t)
        if do_arm == self.arm_request:
            return True
        if do_arm and not self.can_arm(now):
            why = ("locked until reboot (" + self.lock_reason + ")" if self.state == LOCKED
                   else f"no external pose in the last {EXTPOSE_FRESH_S:g} s"
                   if self.state == PREFLIGHT else f"state {self.state}")
            self.counts["arming_refused"] += 1
            if why != self._refused:
                self.event(flight_t, f"arming refused: {why}")
            self._refused = why
            return False
        self._refused = None
        self.arm_request = do_arm
        if do_arm:
            self.state, self.armed_at = READY, now
            self.att = list(self.sense()[:3])
            self.event(flight_t, "armed")
        self._supervise(now, flight_t)
        return True

    def _enter(self, state, flight_t, why):
        self.state = state
        if state in (PREFLIGHT, LOCKED):
            self.arm_request = False            # postTransitionActions: disarm
        self.event(flight_t, f"{state}: {why}")

    def _supervise(self, now, flight_t):
        """The supervisor's state machine (supervisor_state_machine.c) at ``now``."""
        if self.state == LOCKED:
            return
        if self.estop_requested or self.params["stabilizer.stop"] or (
                self.estop_watchdog_at is not None and
                now > self.estop_watchdog_at + ESTOP_WATCHDOG_S):
            self.lock_reason = "emergency stop"
            self._enter(LOCKED, flight_t, "emergency stop: motors stopped until reboot")
            return
        if self.state in MOTORS and self.units > 0:
            self.thrust_at = now
        age, flying = now - self.setpoint_at, now - self.thrust_at < FLYING_HYSTERESIS_S
        s = self.state
        if s == READY:
            if not self.arm_request:
                self._enter(PREFLIGHT, flight_t, "disarmed")
            elif now - self.armed_at > PREFLIGHT_TIMEOUT_S:
                self._enter(PREFLIGHT, flight_t, "armed too long without flying: disarmed")
            elif flying:
                self._enter(FLYING, flight_t, "thrust over idle")
        elif s in (FLYING, LEVEL_OUT):
            if age > WDT_SHUTDOWN_S:
                self.lock_reason = "commander watchdog"
                self._enter(LOCKED, flight_t, "no setpoint for 2 s: motors stopped until reboot")
            elif s == FLYING and not self.arm_request:
                self._enter(PREFLIGHT, flight_t, "disarmed")
            elif s == FLYING and age > WDT_LEVEL_OUT_S:
                self._enter(LEVEL_OUT, flight_t, "no setpoint for 0.5 s")
            elif s == LEVEL_OUT and age <= WDT_LEVEL_OUT_S:
                self._enter(FLYING, flight_t, "setpoints back")
            elif s == FLYING and not flying:
                self.landed_at = now
                self._enter(LANDED, flight_t, "no thrust for 2 s")
        elif s == LANDED:
            if not self.arm_request or now - self.landed_at > LANDING_TIMEOUT_S:
                self._enter(PREFLIGHT, flight_t, "disarmed after landing")
            elif flying:
                self._enter(FLYING, flight_t, "thrust over idle")

    def output(self, now, flight_t):
        """[roll, pitch, yaw (rad, qpdrake's convention), thrust (N)] for the onboard PID."""
        dt = 0.0 if self._last_output is None else max(now - self._last_output, 0.0)
        self._last_output = now
        self._supervise(now, flight_t)
        if self.state not in MOTORS or self.sp is None or self.thrust_locked:
            return np.zeros(4)
        sp, level = self.sp, self.state == LEVEL_OUT
        # Wire -> qpdrake: roll as is, pitch negated (the legacy frame), yaw rate negated
        # (the legacy rate input, crtp_commander_rpyt.c). A yaw rate integrates as
        # controller_pid.c's attitudeDesired does; roll and pitch rates the same way here.
        angle = (math.radians(sp.roll), -math.radians(sp.pitch), math.radians(sp.yaw))
        rate = (math.radians(sp.roll), -math.radians(sp.pitch), -math.radians(sp.yaw))
        for k, mode in enumerate(_MODES):
            if level and k < 2:
                self.att[k] = 0.0                # level out: roll = pitch = 0
            elif self.params[mode]:
                self.att[k] = angle[k]
            elif not level:                      # level out holds the yaw (rate 0)
                self.att[k] += rate[k] * dt
        # The firmware wraps yaw (capAngle); a tilt past 180 deg is no attitude (hwsim's).
        self.att[2] = math.remainder(self.att[2], 2 * math.pi)
        tilt = [min(max(a, -math.pi), math.pi) for a in self.att[:2]]
        thrust = min(self.profile.thrust_newtons(self.units), self.quad.max_thrust)
        return np.array([tilt[0], tilt[1], self.att[2], thrust])
