"""PlutoX bridge: one drone's signed MAVLink (issue 5's wire) <-> MSP v1 over TCP.

To the ground station it is the drone: it listens at the drone's address, takes
SET_ATTITUDE_TARGET and arm/disarm commands, and answers with HEARTBEAT (armed),
ATTITUDE (read back with MSP_ATTITUDE) and BATTERY_STATUS (MSP_ANALOG). To the
PlutoX it is the stock client: MSP_SET_RAW_RC at ``send_rate_hz`` (>= 45 Hz) with
TCP_NODELAY, arming through AUX4, altitude hold off through AUX3.

Safety, on the bridge's side:
- sticks never leave [stick_min_us, stick_max_us] (pluto_profile clamps; msp refuses);
- no setpoint from the ground for ``ground_link_timeout_s`` (0.3 s, before the
  firmware's 0.5 s RC-loss failsafe): the bridge itself sends MSP_SET_COMMAND land
  and holds level sticks at hover throttle less 10 % until the ground is back;
- a dropped TCP link is reconnected with back-off, and every drop and reconnect is
  logged and sent to the ground as STATUSTEXT.

Status: issue 6 work in progress (the Pluto-speaking simulator and the end-to-end
test are not written yet).
"""

import logging
import math
import socket
import time

from . import messages as msgs
from . import msp
from .mavwire import MavEndpoint, mavlink

log = logging.getLogger("qpdrake.pluto_bridge")


class PlutoLink:
    """The TCP side: connect (with timeout), send, read what arrived; reconnect on failure."""

    def __init__(self, address, timeout_s=2.0, clock=time.monotonic):
        self.address, self.timeout_s, self.clock = address, timeout_s, clock
        self.sock = None
        self.parser = msp.MspParser()
        self.drops = 0
        self._retry_at = 0.0
        self._backoff = 0.2
        self.events = []

    def _event(self, what):
        self.events.append((time.time(), what))
        log.warning(what)

    def connected(self):
        return self.sock is not None

    def ensure(self):
        """Connect if not connected and the back-off allows; True if connected."""
        if self.sock is not None:
            return True
        now = self.clock()
        if now < self._retry_at:
            return False
        try:
            s = socket.create_connection(self.address, timeout=self.timeout_s)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
        except OSError as e:
            self._retry_at = now + self._backoff
            self._backoff = min(self._backoff * 2, 2.0)
            self._event(f"cannot reach the PlutoX at {self.address[0]}:{self.address[1]} "
                        f"({e.strerror or e}); retrying in {self._backoff:.1f} s")
            return False
        self.sock, self._backoff = s, 0.2
        self.parser = msp.MspParser()
        self._event(f"connected to the PlutoX at {self.address[0]}:{self.address[1]}")
        return True

    def _drop(self, why):
        self.drops += 1
        try:
            self.sock.close()
        except OSError:
            pass
        self.sock = None
        self._retry_at = self.clock() + self._backoff
        self._event(f"TCP link to the PlutoX dropped ({why}); reconnecting")

    def send(self, data):
        if not self.ensure():
            return False
        try:
            self.sock.sendall(data)
            return True
        except OSError as e:
            self._drop(e.strerror or str(e))
            return False

    def receive(self):
        """Frames that arrived (never blocks)."""
        if self.sock is None:
            return []
        frames = []
        while True:
            try:
                data = self.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self._drop(e.strerror or str(e))
                break
            if not data:
                self._drop("closed by the drone")
                break
            frames += self.parser.feed(data)
        return frames

    def close(self):
        if self.sock is not None:
            self.sock.close()
            self.sock = None


class PlutoBridge:
    """One drone: its MAVLink endpoint and its PlutoX (module docstring)."""

    def __init__(self, profile, mav_address, system_id, ground_address, key, signing=True,
                 pluto_address=None, allow_network=False, clock=time.monotonic):
        self.profile, self.system_id, self.ground = profile, system_id, ground_address
        self.clock = clock
        self.endpoint = MavEndpoint(mav_address, {ground_address: {255}}, system_id=system_id,
                                    component_id=1, key=key, signing=signing, link_id=system_id,
                                    allow_network=allow_network,
                                    where=f"bridge for system {system_id}")
        self.pluto = PlutoLink(pluto_address, clock=clock)
        self.armed = False
        self.setpoint, self.setpoint_at, self._stamp = None, -math.inf, None
        self.landing = False
        self.attitude = (0.0, 0.0, 0.0)        # roll, pitch, yaw (rad, z-up) read back
        self.vbat = math.nan
        self.events = []

    def _event(self, what):
        self.events.append((time.time(), what))
        log.warning(f"system {self.system_id}: {what}")
        text = f"sys {self.system_id}: {what}"[:50]
        self.endpoint.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING,
                                                              text.encode()), self.ground)

    def handle_ground(self, now):
        for r in self.endpoint.poll():
            sp = msgs.decode_setpoint(r.msg, self.system_id)
            if sp is not None:
                stamp = r.msg.time_boot_ms
                if self._stamp is not None and (stamp - self._stamp) % 2**32 > 2**31:
                    continue           # older than the setpoint in force
                self._stamp, self.setpoint, self.setpoint_at = stamp, sp, now
                if self.landing:
                    self.landing = False
                    self._event("ground link back: setpoints followed again")
                continue
            cmd = msgs.decode_command(r.msg, self.system_id)
            if cmd is not None:
                self.armed = cmd[0] == "arm"
                self._event("armed by the ground" if self.armed else "disarmed by the ground")
                self.endpoint.send(msgs.command_ack(r.msg.command, True), self.ground)

    def handle_pluto(self):
        for f in self.pluto.receive():
            if f.direction != ">":
                continue
            if f.cmd == msp.MSP_ATTITUDE:
                att = msp.decode_attitude(f.payload)
                if att is not None:
                    roll, pitch, heading = att
                    # MultiWii heading: degrees clockwise from north (NED yaw); z-up yaw = -it.
                    self.attitude = (math.radians(roll), math.radians(pitch),
                                     -math.radians(heading))
            elif f.cmd == msp.MSP_ANALOG:
                an = msp.decode_analog(f.payload)
                if an is not None:
                    self.vbat = an[0]

    def sticks(self, now):
        p = self.profile
        if not self.armed:
            return p.to_sticks(0, 0, 0, 0, 0, armed=False)
        if self.setpoint is None or now - self.setpoint_at > p.ground_link_timeout_s:
            if not self.landing:
                self.landing = True
                self.pluto.send(msp.set_command(p.land_command))
                self._event(f"no setpoint for {p.ground_link_timeout_s:g} s: landing")
            return p.to_sticks(0.0, 0.0, self.attitude[2], 0.9 * p.hover_thrust_fraction,
                               self.attitude[2], armed=True)
        roll, pitch, yaw, thrust = self.setpoint
        return p.to_sticks(roll, pitch, yaw, thrust, self.attitude[2], armed=True)

    def tick(self, now, k):
        """One cycle at send_rate_hz: ground in, sticks out, telemetry back."""
        self.handle_ground(now)
        self.handle_pluto()
        self.pluto.send(msp.set_raw_rc(self.sticks(now), self.profile.stick_min_us,
                                       self.profile.stick_max_us))
        if k % 5 == 0:
            self.pluto.send(msp.request(msp.MSP_ATTITUDE) + msp.request(msp.MSP_ANALOG))
            self.endpoint.send(msgs.drone_heartbeat(self.armed, self.landing), self.ground)
            self.endpoint.send(msgs.attitude(now * 1e3, *self.attitude), self.ground)

    def run(self, stop):
        """Until ``stop()`` is true, on absolute deadlines."""
        dt = 1.0 / self.profile.send_rate_hz
        start, k = self.clock(), 0
        while not stop():
            k += 1
            deadline = start + k * dt
            now = self.clock()
            if deadline > now:
                time.sleep(deadline - now)
            self.tick(self.clock(), k)

    def close(self):
        self.pluto.close()
        self.endpoint.close()
