"""hwsim's drone firmware: what each simulated flight controller does with the commands it gets.

``Firmware`` is a MAVLink drone as far as the ground station can see it: arming state,
tilt and thrust limits, setpoint timeout -> failsafe (level, fixed thrust), disarm after
``failsafe_disarm_s``. In Pluto mode (``hwsim.firmware: pluto``) each drone is a
``pluto_firmware.PlutoFirmware`` instead, in Crazyflie mode (``crazyflie``) a
``crazyflie_firmware.CrazyflieFirmware``; ``make_firmware`` picks one.
"""

import math
import time
from functools import partial
from urllib.parse import urlparse

import numpy as np

from ..bridges.pluto_profile import drone_profiles
from ..link.settings import LinkConfigError, parse_address
from .crazyflie_firmware import CrazyflieFirmware
from .pluto_firmware import PlutoFirmware


class Firmware:
    """One drone's flight-controller behaviour, as far as the ground station can see it."""

    def __init__(self, index, quad, settings):
        self.i, self.quad, self.s = index, quad, settings
        self.armed = False
        self.setpoint = None            # (roll, pitch, yaw, thrust fraction)
        self.setpoint_time = -math.inf
        self.failsafe_since = None
        self.events = []
        self._stamp = None
        self.reordered = 0              # setpoints ignored because a newer one was applied

    def event(self, t, what):
        """Log (flight time s, unix time s, what)."""
        self.events.append((round(t, 4), time.time(), what))

    def command(self, cmd, now, flight_t):
        kind, _forced = cmd
        if kind == "arm" and not self.armed:
            self.armed, self.failsafe_since = True, None
            self.event(flight_t, "armed")
        elif kind == "disarm" and self.armed:
            self.armed = False
            self.event(flight_t, "disarmed by command")

    def ready(self):
        """Armed and given a setpoint: the hand launch may let go."""
        return self.armed and self.setpoint is not None

    def summary(self):
        return dict(armed=self.armed, events=self.events, setpoints_reordered=self.reordered)

    def take_setpoint(self, sp, stamp_ms, now):
        """Apply a setpoint unless it is older (time_boot_ms) than the one applied last: a
        late datagram must not take the drone back to an old command."""
        if self._stamp is not None and (stamp_ms - self._stamp) % 2**32 > 2**31:
            self.reordered += 1
            return False
        self._stamp = stamp_ms
        self.setpoint, self.setpoint_time = sp, now
        if self.failsafe_since is not None and self.armed:
            self.failsafe_since = None
        return True

    def output(self, now, flight_t):
        """[roll, pitch, yaw (rad), thrust (N)] for the onboard PID."""
        if not self.armed or self.setpoint is None:
            return np.zeros(4)
        limit = math.radians(self.quad.max_tilt_deg)
        if now - self.setpoint_time > self.s.setpoint_timeout_s:
            if self.failsafe_since is None:
                self.failsafe_since = now
                self.event(flight_t, "setpoint timeout: failsafe")
            if now - self.failsafe_since > self.s.failsafe_disarm_s:
                self.armed = False
                self.event(flight_t, "failsafe: disarmed")
                return np.zeros(4)
            return np.array([0.0, 0.0, self.setpoint[2],
                             self.s.failsafe_thrust_fraction * self.quad.max_thrust])
        roll, pitch, yaw, frac = self.setpoint
        return np.array([min(max(roll, -limit), limit), min(max(pitch, -limit), limit), yaw,
                         min(max(frac, 0.0), 1.0) * self.quad.max_thrust])


def make_firmware(hardware, settings, params, sense, quad_name=None):
    """One firmware per drone: ``Firmware``, a listening ``PlutoFirmware`` in Pluto mode, or a
    listening ``CrazyflieFirmware`` in Crazyflie mode. ``sense(i)`` gives drone i's (roll,
    pitch, yaw, vertical speed) to a PlutoX's or Crazyflie's sensors; ``quad_name`` is the
    scenario's ``system.quad``, a Crazyflie's profile unless its drone entry names one."""
    if settings.firmware == "crazyflie":
        return _crazyflies(hardware, settings, params, sense, quad_name)
    if settings.firmware != "pluto":
        return [Firmware(i, q, settings) for i, q in enumerate(params.quads)]
    return [PlutoFirmware(i, q, prof, addr, partial(sense, i), settings.pluto_battery_v,
                          settings.pluto_battery_drain_v_per_s, hardware.allow_network)
            for i, (q, (prof, addr)) in
            enumerate(zip(params.quads, drone_profiles(hardware, params.n)))]


def crazyflie_address(uri, where):
    """(host, port) hwsim listens on for a drone's cflib ``uri``: udp://IPv4:port only (a
    radio:// URI is a real Crazyflie's); LinkConfigError naming ``where`` otherwise."""
    try:
        u = urlparse(uri)
        scheme, host, port = u.scheme, u.hostname, u.port
    except ValueError:
        scheme = host = port = None
    if scheme != "udp" or not host or not port:
        raise LinkConfigError(f"{where}: expected 'udp://IPv4:port' like 'udp://127.0.0.1:"
                              f"19850' (hwsim's Crazyflie; radio:// is a real one), got {uri!r}")
    return parse_address(f"{host}:{port}", where)


def _crazyflies(hardware, settings, params, sense, quad_name):
    if hardware.drones and len(hardware.drones) != params.n:
        raise LinkConfigError(f"hardware.drones: {len(hardware.drones)} entries for "
                              f"{params.n} quads")
    out = []
    try:
        for i, q in enumerate(params.quads):
            address = crazyflie_address(hardware.drone(i).uri(i),
                                        f"hardware.drones[{i}].crazyflie_uri")
            out.append(CrazyflieFirmware(
                i, q, hardware.crazyflie_profile(i, quad_name), address, partial(sense, i),
                settings.pluto_battery_v, settings.pluto_battery_drain_v_per_s,
                hardware.allow_network))
    except Exception:
        for fw in out:          # the sockets already open: free their ports for a retry
            fw.close()
        raise
    return out
