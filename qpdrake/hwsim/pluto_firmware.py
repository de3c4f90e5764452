"""A simulated PlutoX flight controller behind MSP v1 over TCP: hwsim's Pluto mode.

``qpdrake hwsim`` with ``hwsim.firmware: pluto`` opens one of these per drone at
``hardware.drones[i].pluto_address`` (loopback), so the PlutoX bridge talks to it
exactly as to a drone, and its sticks fly hwsim's plant. It behaves as far as the
bridge can see like the firmware (docs/hardware.md, "the bridges"):

- one TCP client at a time (a new connection replaces the old one, as the drone's
  WiFi bridge does); frames are parsed with ``msp.MspParser``, so a bad checksum or
  size is never acted on (counted in ``bad_checksum``);
- MSP_SET_RAW_RC: a frame with roll, pitch, throttle or yaw outside 885-2115 counts
  as receiver loss and is not applied; AUX4 in 1300-2100 arms, outside disarms;
  arming is refused with throttle above ``ARM_THROTTLE_MAX_US`` (Cleanflight-family
  firmwares refuse to arm with the throttle up, so the bridge must arm with it low);
- sticks in angle mode: roll and pitch ask an angle, yaw a rate, throttle a thrust,
  all through the drone profile's own mapping (``PlutoProfile.angle`` /
  ``yaw_rate`` / ``thrust_fraction``), clamped to the firmware's tilt limit;
- no valid MSP_SET_RAW_RC for ``RC_LOSS_S`` (0.5 s): receiver-loss failsafe, level at
  throttle ``FAILSAFE_THROTTLE_US`` (1300) for up to 20 s, then disarm; valid sticks
  give control back;
- MSP_SET_COMMAND 2 (land): level, sinking at ``LAND_SINK_MPS`` on its own vertical
  speed (the firmware's barometer and accelerometer), latched until disarmed;
- MSP_ATTITUDE and MSP_ANALOG requests are answered (roll and pitch in tenths of a
  degree, heading in degrees clockwise from north, battery in tenths of a volt);
  every set command is acknowledged with an empty reply, an unknown one with an
  error frame ``$M!``.
"""

import math
import socket
import struct
import time

import numpy as np

from ..bridges import msp
from ..link.mavwire import bind_socket

RC_LOSS_S = 0.5
FAILSAFE_THROTTLE_US = 1300
FAILSAFE_HOLD_S = 20.0
# Highest throttle at which AUX4 may arm, us (Cleanflight's default min_check is 1100).
ARM_THROTTLE_MAX_US = 1100
# Land command: target sink speed, m/s, and the gains of the vertical-speed loop on the
# thrust fraction, per (m/s) and per (m/s * s).
LAND_SINK_MPS = 0.3
LAND_KP, LAND_KI = 0.3, 0.3


class PlutoFirmware:
    """One simulated PlutoX (module docstring); hwsim polls it and asks for its output."""

    def __init__(self, index, quad, profile, address, sense, battery_v=4.1, drain_v_per_s=0.0,
                 allow_network=False):
        """``sense()`` gives the drone's (roll, pitch, yaw rad in the z-up world, vertical
        speed m/s) as its IMU and barometer would."""
        self.i, self.quad, self.profile, self.sense = index, quad, profile, sense
        self.address = address
        self.server = bind_socket(socket.SOCK_STREAM, address, allow_network,
                                  f"hardware.drones[{index}].pluto_address")
        self.server.listen(2)
        self.server.setblocking(False)
        self.conn = None
        self.parser = msp.MspParser()
        self.battery_v, self.drain = battery_v, drain_v_per_s
        self.armed = False
        self.rc = None                    # last valid 8 channels, us
        self.rc_at = -math.inf            # when they arrived (hwsim clock), s
        self.mode = "normal"              # normal | failsafe | landing
        self.failsafe_since = None
        self.land_integral = 0.0
        self.land_start_fraction = None
        self.yaw_setpoint = None
        self._last_output = None
        self.events = []
        self.counts = dict(connections=0, drops=0, rc_frames=0, rc_invalid=0,
                           unknown_commands=0, land_commands=0, arming_refused=0)

    # --- bookkeeping ------------------------------------------------------------------

    def event(self, t, what):
        """Log (flight time s, unix time s, what)."""
        self.events.append((round(t, 4), time.time(), what))

    def ready(self):
        """Armed and given throttle above idle: the hand launch may let go."""
        return self.armed and self.rc is not None and \
            self.rc[2] > self.profile.idle_throttle_us

    # --- TCP ------------------------------------------------------------------------

    def _accept(self, flight_t):
        while True:
            try:
                conn, peer = self.server.accept()
            except (BlockingIOError, InterruptedError):
                return
            if self.conn is not None:
                self.conn.close()
                self.event(flight_t, "new client replaces the old one")
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.conn = conn
            self.parser.reset()
            self.counts["connections"] += 1
            self.event(flight_t, f"client connected from {peer[0]}:{peer[1]}")

    def drop_connection(self, flight_t, why="link cut"):
        """Close the client's connection (a WiFi drop); the server keeps listening."""
        if self.conn is not None:
            self.conn.close()
            self.conn = None
            self.counts["drops"] += 1
            self.event(flight_t, f"TCP connection closed ({why})")

    def poll(self, now, flight_t):
        """Take what arrived and answer it; True if the sticks or arming changed."""
        self._accept(flight_t)
        if self.conn is None:
            return False
        changed = False
        while True:
            try:
                data = self.conn.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.drop_connection(flight_t, "reset by the client")
                break
            if not data:
                self.drop_connection(flight_t, "closed by the client")
                break
            for frame in self.parser.feed(data):
                if frame.direction == msp.TO_DRONE:
                    changed |= self._handle(frame, now, flight_t)
        return changed

    def _reply(self, cmd, payload=b"", direction=msp.FROM_DRONE):
        if self.conn is None:
            return
        try:
            self.conn.sendall(msp.encode(cmd, payload, direction))
        except OSError:
            self.conn.close()
            self.conn = None

    # --- the firmware ------------------------------------------------------------------

    def _handle(self, frame, now, flight_t):
        if frame.cmd == msp.MSP_SET_RAW_RC:
            self._reply(frame.cmd)
            return self._take_rc(frame.payload, now, flight_t)
        if frame.cmd == msp.MSP_SET_COMMAND:
            self._reply(frame.cmd)
            if len(frame.payload) == 2:
                code, = struct.unpack("<H", frame.payload)
                if code == msp.CMD_LAND and self.armed and self.mode != "landing":
                    self.counts["land_commands"] += 1
                    self.mode, self.land_integral = "landing", 0.0
                    self.land_start_fraction = self._stick_fraction()
                    self.event(flight_t, "land command: landing")
                    return True
            return False
        if frame.cmd == msp.MSP_ATTITUDE:
            roll, pitch, yaw, _ = self.sense()
            heading = round(-math.degrees(yaw)) % 360
            self._reply(frame.cmd, struct.pack("<hhh", round(math.degrees(roll) * 10),
                                               round(math.degrees(pitch) * 10), heading))
            return False
        if frame.cmd == msp.MSP_ANALOG:
            self._reply(frame.cmd, struct.pack("<BHHH", max(0, min(255, round(
                self.battery(flight_t) * 10))), 0, 0, 0))
            return False
        self.counts["unknown_commands"] += 1
        self._reply(frame.cmd, direction=msp.ERROR)
        return False

    def battery(self, flight_t):
        """Battery voltage, V."""
        return self.battery_v - self.drain * max(flight_t, 0.0)

    def _take_rc(self, payload, now, flight_t):
        if len(payload) != 16:
            self.counts["rc_invalid"] += 1
            return False
        ch = struct.unpack("<8H", payload)
        if any(not msp.RC_FAILSAFE_LO <= v <= msp.RC_FAILSAFE_HI for v in ch[:4]):
            self.counts["rc_invalid"] += 1      # receiver loss: not applied
            return False
        self.counts["rc_frames"] += 1
        self.rc, self.rc_at = ch, now
        if self.mode == "failsafe":
            self.mode, self.failsafe_since = "normal", None
            self.event(flight_t, "sticks back: failsafe ended")
        arm_switch = msp.AUX_ON_LO <= ch[7] <= msp.AUX_ON_HI
        if arm_switch and not self.armed:
            if ch[2] > ARM_THROTTLE_MAX_US:
                if self.counts["arming_refused"] == 0:
                    self.event(flight_t, f"arming refused: throttle {ch[2]} us above "
                               f"{ARM_THROTTLE_MAX_US}")
                self.counts["arming_refused"] += 1
                return False
            self.armed, self.mode = True, "normal"
            self.yaw_setpoint = self.sense()[2]
            self._last_output = None
            self.event(flight_t, "armed (AUX4)")
        elif not arm_switch and self.armed:
            self.armed, self.mode, self.failsafe_since = False, "normal", None
            self.event(flight_t, "disarmed (AUX4)")
        return True

    def _stick_fraction(self):
        return self.profile.thrust_fraction(self.rc[2]) if self.rc else 0.0

    def output(self, now, flight_t):
        """[roll, pitch, yaw (rad), thrust (N)] for the onboard attitude PID."""
        dt = 0.0 if self._last_output is None else now - self._last_output
        self._last_output = now
        if not self.armed or self.rc is None:
            return np.zeros(4)
        p, limit = self.profile, math.radians(self.quad.max_tilt_deg)
        if self.mode != "landing" and now - self.rc_at > RC_LOSS_S:
            if self.mode != "failsafe":
                self.mode, self.failsafe_since = "failsafe", now
                self.event(flight_t, f"no valid sticks for {RC_LOSS_S:g} s: receiver-loss "
                           f"failsafe (throttle {FAILSAFE_THROTTLE_US})")
            if now - self.failsafe_since > FAILSAFE_HOLD_S:
                self.armed = False
                self.event(flight_t, "failsafe: disarmed")
                return np.zeros(4)
            return np.array([0.0, 0.0, self.yaw_setpoint,
                             p.thrust_fraction(FAILSAFE_THROTTLE_US) * self.quad.max_thrust])
        if self.mode == "landing":
            err = -LAND_SINK_MPS - self.sense()[3]
            self.land_integral += err * dt
            frac = self.land_start_fraction + LAND_KP * err + LAND_KI * self.land_integral
            return np.array([0.0, 0.0, self.yaw_setpoint,
                             min(max(frac, 0.0), 1.0) * self.quad.max_thrust])
        roll, pitch, throttle, yaw = self.rc[:4]
        self.yaw_setpoint += p.yaw_rate(yaw) * dt
        clip = lambda a: min(max(a, -limit), limit)    # noqa: E731
        return np.array([clip(p.angle(roll)), clip(p.angle(pitch)), self.yaw_setpoint,
                         p.thrust_fraction(throttle) * self.quad.max_thrust])

    def summary(self):
        return dict(armed=self.armed, mode=self.mode, events=self.events,
                    bad_checksum=self.parser.bad_checksum, **self.counts)

    def close(self):
        if self.conn is not None:
            self.conn.close()
        self.server.close()
