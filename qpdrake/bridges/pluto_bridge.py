"""``qpdrake pluto-bridge``: each PlutoX drone's signed MAVLink (the ground's wire, mavwire.py) <-> MSP v1 over TCP.

To the ground station a bridge is the drone: it listens at the drone's address
(``hardware.drones[i].address``), takes SET_ATTITUDE_TARGET and arm/disarm commands,
and answers with HEARTBEAT, ATTITUDE (read back with MSP_ATTITUDE), SYS_STATUS
(battery, from MSP_ANALOG) and STATUSTEXT for everything it does on its own. To the
PlutoX it is the stock client: MSP_SET_RAW_RC at ``send_rate_hz`` (>= 45 Hz) with
TCP_NODELAY, arming through AUX4, altitude hold off through AUX3, and the stick
mapping of the drone's profile (``pluto_profile.py``, ``hardware/profiles/``).

Safety, on the bridge's side:

- sticks never leave [stick_min_us, stick_max_us]: the profile clamps, and
  ``msp.set_raw_rc`` refuses (the frame is not sent, the refusal is logged);
- arming: AUX4 armed with the throttle held at its lowest for ``arm_hold_s``
  (firmwares refuse to arm with the throttle up); only then does the heartbeat say
  armed and do setpoints reach the sticks;
- no setpoint from the ground for ``ground_link_timeout_s`` (0.3 s, before the
  firmware's own 0.5 s receiver-loss failsafe), or the battery under
  ``vbat_land_v``: the bridge lands the drone itself: MSP_SET_COMMAND land at 5 Hz
  (unless the profile's ``land_command`` is 0) and level sticks at 90 % of hover throttle,
  which sink even if the firmware ignores the command. The landing is latched until
  the ground disarms (a link that comes and goes must not make the drone climb back), or
  until ``land_disarm_s`` has passed: the drone is on the floor by then, and the bridge
  disarms it there;
- a dropped TCP link is reconnected (non-blocking, so one drone's drop never
  delays another's sticks) with back-off from 0.1 s; every drop and reconnect is
  logged and sent to the ground. The firmware holds the last sticks for 0.5 s, so a
  reconnect within that costs nothing;
- the first SIGINT/SIGTERM lands every armed drone and waits for the ground to
  disarm them (at most ``STOP_LAND_S``); a second one disarms at once.
"""

import errno
import json
import math
import os
import select
import signal
import socket
import sys
import time

from ..link import messages as msgs
from . import msp
from ..link.mavwire import MavEndpoint, load_key, mavlink, parse_address
from .pluto_profile import drone_profiles
from ..sim.realtime import DeadlineAccount, RealtimePriority

# Longest a TCP connect may take before it counts as failed, s.
CONNECT_TIMEOUT_S = 1.0
# Reconnect back-off: first delay and the longest, s.
BACKOFF_FIRST_S, BACKOFF_MAX_S = 0.1, 2.0
# More unsent bytes than this means the drone is not reading: drop and reconnect.
MAX_OUTBOX = 4096
# Stop signal: how long to wait for the ground to disarm the landing drones, s.
STOP_LAND_S = 10.0


class PlutoLink:
    """The TCP side of one drone: non-blocking connect, send, receive; reconnect on failure.

    ``events`` holds (unix time, monotonic time, text) of every connect, drop and
    failed attempt (failed attempts only when the reason changes, to keep it short)."""

    def __init__(self, address, clock=time.monotonic, on_event=None):
        self.address, self.clock = address, clock
        self.on_event = on_event or (lambda text: None)
        self.sock = None
        self.connecting_since = None
        self.parser = msp.MspParser()
        self.outbox = bytearray()
        self.connects = 0
        self.drops = 0
        self.down_since = clock()
        self.outages = []               # seconds each drop lasted until the reconnect
        self._retry_at = 0.0
        self._backoff = BACKOFF_FIRST_S
        self._last_failure = None
        self.events = []

    def _event(self, text):
        self.events.append((time.time(), self.clock(), text))
        self.on_event(text)

    def connected(self):
        return self.sock is not None and self.connecting_since is None

    def _fail(self, now, why):
        if self.sock is not None:
            self.sock.close()
        self.sock, self.connecting_since = None, None
        self._retry_at = now + self._backoff
        if why != self._last_failure:
            self._event(f"cannot reach the PlutoX at {self.address[0]}:{self.address[1]} "
                        f"({why}); retrying")
            self._last_failure = why
        self._backoff = min(self._backoff * 2, BACKOFF_MAX_S)

    def ensure(self):
        """Progress the connection without blocking; True once connected."""
        now = self.clock()
        if self.connected():
            return True
        if self.sock is None:
            if now < self._retry_at:
                return False
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
            err = s.connect_ex(self.address)
            self.sock, self.connecting_since = s, now
            if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
                self._fail(now, os.strerror(err))
                return False
        _, writable, _ = select.select([], [self.sock], [], 0)
        if not writable:
            if now - self.connecting_since > CONNECT_TIMEOUT_S:
                self._fail(now, f"no answer within {CONNECT_TIMEOUT_S:g} s")
            return False
        err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            self._fail(now, os.strerror(err))
            return False
        self.connecting_since = None
        self.connects += 1
        self.parser.reset()
        self.outbox.clear()
        self._backoff, self._last_failure = BACKOFF_FIRST_S, None
        if self.drops:
            self.outages.append(now - self.down_since)
            self._event(f"reconnected to the PlutoX after {now - self.down_since:.2f} s")
        else:
            self._event(f"connected to the PlutoX at {self.address[0]}:{self.address[1]}")
        return True

    def _drop(self, why):
        self.drops += 1
        now = self.clock()
        self.down_since = now
        self.sock.close()
        self.sock = None
        self._retry_at = now            # the first reconnect attempt goes at once
        self._event(f"TCP link to the PlutoX dropped ({why}); reconnecting")

    def send(self, data):
        """Queue ``data`` and send what the socket takes; False if not connected."""
        if not self.ensure():
            return False
        self.outbox += data
        try:
            sent = self.sock.send(self.outbox)
            del self.outbox[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as e:
            self._drop(e.strerror or str(e))
            return False
        if len(self.outbox) > MAX_OUTBOX:
            self._drop(f"{len(self.outbox)} bytes unsent: the drone is not reading")
            return False
        return True

    def receive(self):
        """Frames that arrived (never blocks)."""
        if not self.connected():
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

    def __init__(self, index, profile, mav_address, system_id, ground_address, key,
                 pluto_address, signing=True, allow_network=False, replay_window_s=0.2,
                 clock=time.monotonic):
        self.i, self.profile, self.system_id, self.ground = index, profile, system_id, \
            ground_address
        self.clock = clock
        self.endpoint = MavEndpoint(mav_address, {ground_address: {255}}, system_id=system_id,
                                    component_id=1, key=key, signing=signing, link_id=system_id,
                                    allow_network=allow_network, replay_window_s=replay_window_s,
                                    where=f"hardware.drones[{index}].address")
        self.pluto = PlutoLink(pluto_address, clock=clock, on_event=self._tell_ground)
        self.armed = False               # the ground wants it armed
        self.armed_at = None             # when the arm hold began (bridge clock), s
        self.setpoint, self.setpoint_at, self._stamp = None, -math.inf, None
        self.landing = None              # why the bridge is landing the drone, or None
        self._landing_since = None       # when that landing began (bridge clock, s)
        self.attitude = (0.0, 0.0, 0.0)  # roll, pitch, yaw (rad, z-up mocap frame) read back
        self.vbat = math.nan             # battery voltage read back, V
        self.rc_sent = 0
        self.rc_refused = 0
        self.rc_connected_s = 0.0        # time with the PlutoX connected, for the send rate
        self.events = []
        self._k = 0
        self._warned_battery = False

    # --- events ---------------------------------------------------------------------

    def _tell_ground(self, text):
        """Log ``text`` and send it to the ground as STATUSTEXT (50 characters at most)."""
        self.events.append((time.time(), round(self.clock(), 4), text))
        print(f"pluto-bridge: drone {self.i}: {text}", file=sys.stderr, flush=True)
        self.endpoint.send(mavlink.MAVLink_statustext_message(
            mavlink.MAV_SEVERITY_WARNING, text.encode("ascii", "replace")[:50]), self.ground)

    def reported_armed(self, now):
        """Armed as the ground should see it: the arm hold is over."""
        return self.armed and now - self.armed_at >= self.profile.arm_hold_s

    def start_landing(self, why):
        if self.landing is not None or not self.armed:
            return
        self.landing, self._landing_since = why, None
        self._tell_ground(f"landing: {why}")
        self._send_land()

    def _send_land(self):
        """The land command. Repeated at 5 Hz while landing: bytes written just as the TCP
        link drops are lost without an error, and the firmware takes a repeat as a no-op."""
        if self.landing is not None and self.profile.land_command:
            self.pluto.send(msp.set_command(self.profile.land_command))

    # --- the two sides --------------------------------------------------------------

    def handle_ground(self, now):
        for r in self.endpoint.poll():
            sp = msgs.decode_setpoint(r.msg, self.system_id)
            if sp is not None:
                stamp = r.msg.time_boot_ms
                if self._stamp is not None and (stamp - self._stamp) % 2**32 > 2**31:
                    continue           # older than the setpoint in force
                self._stamp, self.setpoint, self.setpoint_at = stamp, sp, now
                continue
            cmd = msgs.decode_command(r.msg, self.system_id)
            if cmd is not None:
                self.endpoint.send(msgs.command_ack(r.msg.command, True), self.ground)
                if cmd[0] == "arm" and not self.armed:
                    self.armed, self.armed_at, self.landing = True, now, None
                    self.setpoint, self._stamp = None, None
                    self._tell_ground("armed by the ground")
                elif cmd[0] == "disarm" and self.armed:
                    self.armed, self.landing = False, None
                    self._tell_ground("disarmed by the ground" + (" (forced)" if cmd[1] else ""))
            elif r.msg.get_type() not in ("HEARTBEAT", "COMMAND_LONG", "SET_ATTITUDE_TARGET"):
                self.endpoint.reject_invalid()

    def handle_pluto(self):
        for f in self.pluto.receive():
            if f.direction != msp.FROM_DRONE:
                continue
            if f.cmd == msp.MSP_ATTITUDE:
                att = msp.decode_attitude(f.payload)
                if att is not None:
                    roll, pitch, heading = att
                    self.attitude = (math.radians(roll), math.radians(pitch),
                                     self.profile.yaw_from_heading(heading))
            elif f.cmd == msp.MSP_ANALOG:
                an = msp.decode_analog(f.payload)
                if an is not None:
                    self.vbat = an[0]
                    if self.armed and self.vbat < self.profile.vbat_land_v:
                        self.start_landing(f"battery {self.vbat:.1f} V below "
                                           f"{self.profile.vbat_land_v:g} V")
                    elif self.vbat < self.profile.vbat_warn_v and not self._warned_battery:
                        self._warned_battery = True
                        self._tell_ground(f"battery low: {self.vbat:.1f} V")

    def sticks(self, now):
        """The eight channels to send now (us)."""
        p = self.profile
        if not self.armed:
            return p.to_sticks(0, 0, 0, 0, 0, armed=False)
        yaw = self.attitude[2]
        if now - self.armed_at < p.arm_hold_s:
            hold = p.to_sticks(0.0, 0.0, yaw, 0.0, yaw, armed=True)
            hold[2] = p.stick_min_us
            return hold
        if self.landing is None and now - self.setpoint_at > p.ground_link_timeout_s:
            self.start_landing(f"no setpoint from the ground for "
                               f"{now - self.setpoint_at:.2f} s" if self.setpoint else
                               "no setpoint from the ground after arming")
        if self.landing is not None:
            self._landing_since = now if self._landing_since is None else self._landing_since
            if now - self._landing_since > p.land_disarm_s:
                self.armed, self.landing = False, None
                self._tell_ground(f"landed: disarmed after {p.land_disarm_s:g} s of landing")
                return p.to_sticks(0, 0, 0, 0, 0, armed=False)
            return p.to_sticks(0.0, 0.0, yaw, 0.9 * p.hover_thrust_fraction, yaw, armed=True)
        roll, pitch, yaw_sp, thrust = self.setpoint
        return p.to_sticks(roll, pitch, yaw_sp, thrust, yaw, armed=True)

    def tick(self, now):
        """One cycle at send_rate_hz: ground in, sticks out, telemetry back."""
        self._k += 1
        k = self._k
        self.handle_ground(now)
        self.handle_pluto()
        was_connected = self.pluto.connected()
        try:
            frame = msp.set_raw_rc(self.sticks(now), self.profile.stick_min_us,
                                   self.profile.stick_max_us)
        except ValueError as e:          # a bug upstream: refuse rather than fly it
            self.rc_refused += 1
            if self.rc_refused == 1:
                self._tell_ground(f"stick frame refused: {e}")
            frame = b""
        # Telemetry requests ride with the sticks: attitude at half the send rate, the
        # battery every 25th cycle.
        if k % 2 == 0:
            frame += msp.request(msp.MSP_ATTITUDE)
        if k % 25 == 0:
            frame += msp.request(msp.MSP_ANALOG)
        if k % 10 == 0:
            self._send_land()
        if self.pluto.send(frame) and frame:
            self.rc_sent += 1
        if was_connected:
            self.rc_connected_s += 1.0 / self.profile.send_rate_hz
        if k % 2 == 0:
            self.endpoint.send(msgs.attitude(now * 1e3, *self.attitude), self.ground)
        if k % 10 == 0:
            failsafe = self.landing is not None or not self.pluto.connected()
            self.endpoint.send(msgs.drone_heartbeat(self.reported_armed(now), failsafe),
                               self.ground)
        if k % 25 == 0 and math.isfinite(self.vbat):
            self.endpoint.send(mavlink.MAVLink_sys_status_message(
                0, 0, 0, 0, int(self.vbat * 1000), -1, -1, 0, 0, 0, 0, 0, 0), self.ground)

    def summary(self):
        return dict(
            drone=self.i, system_id=self.system_id,
            pluto_address=f"{self.pluto.address[0]}:{self.pluto.address[1]}",
            armed=self.armed, landing=self.landing, battery_v=self.vbat,
            rc_frames_sent=self.rc_sent, rc_frames_refused=self.rc_refused,
            rc_rate_hz=self.rc_sent / self.rc_connected_s if self.rc_connected_s else None,
            tcp_connects=self.pluto.connects, tcp_drops=self.pluto.drops,
            tcp_outages_s=self.pluto.outages,
            rejected=self.endpoint.counters.rejected,
            events=self.events)

    def close(self):
        self.pluto.close()
        self.endpoint.close()


def make_bridges(scenario, drones=None):
    """A PlutoBridge for each drone index in ``drones`` (all if None) of the scenario."""
    hw = scenario.hardware
    n = scenario.system.build().n
    hw.validate(n)
    links = hw.drone_links(n)
    profiles = drone_profiles(hw, n, drones)
    ground = parse_address(hw.ground_address, "hardware.ground_address")
    key = load_key(hw.key_file, "hardware.key_file") if hw.signing else None
    chosen = range(n) if drones is None else drones
    bridges = []
    try:
        for i in chosen:
            if not 0 <= i < n:
                raise ValueError(f"--drone {i}: the scenario has quads 0..{n - 1}")
            (addr, sid), (profile, pluto) = links[i], profiles[i]
            bridges.append(PlutoBridge(i, profile, addr, sid, ground, key, pluto,
                                       signing=hw.signing, allow_network=hw.allow_network,
                                       replay_window_s=hw.replay_window_s))
    except Exception:
        for b in bridges:
            b.close()
        raise
    return bridges


def run(bridges, duration_s=math.inf, output_dir=None, clock=time.monotonic, priority=0):
    """Tick every bridge on absolute deadlines until the duration or a stop signal, under
    SCHED_FIFO ``priority`` where the OS grants it (sim/realtime.py; 0: ordinary).

    All bridges tick at the fastest profile's send rate (each profile asks at least
    its own). Returns the summaries (also written to ``output_dir/pluto_bridge.json``)."""
    with RealtimePriority(priority, "qpdrake pluto-bridge") as rt:
        summaries = _run(bridges, duration_s, clock)
    summaries["realtime_scheduling"] = rt.granted
    if output_dir:
        os.makedirs(output_dir, exist_ok=True)
        with open(os.path.join(output_dir, "pluto_bridge.json"), "w") as f:
            json.dump(summaries, f, indent=2)
    return summaries


def _run(bridges, duration_s, clock):
    rate = max(b.profile.send_rate_hz for b in bridges)
    dt = 1.0 / rate
    stops = []

    def on_signal(signum, _frame):
        stops.append(clock())
        if len(stops) == 1:
            for b in bridges:
                b.start_landing(f"bridge stopped by {signal.Signals(signum).name}")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    start, k = clock(), 0
    deadlines = DeadlineAccount(dt)
    try:
        print("pluto-bridge: ready; " + "; ".join(
            f"drone {b.i}: MAVLink at {b.endpoint.address[0]}:{b.endpoint.address[1]}, "
            f"PlutoX at {b.pluto.address[0]}:{b.pluto.address[1]}" for b in bridges),
            flush=True)
        while True:
            k += 1
            deadline = start + k * dt
            now = clock()
            if deadline > now:
                time.sleep(deadline - now)
            now = clock()
            deadlines.tick(now - deadline)
            for b in bridges:
                b.tick(now)
            if now - start > duration_s or len(stops) > 1:
                break
            if stops and (not any(b.armed for b in bridges) or now - stops[0] > STOP_LAND_S):
                break
    finally:
        for b in bridges:           # whatever ended the loop, the drones get disarm sticks
            if b.armed:
                b.armed = False
                b._tell_ground("disarmed: the bridge is stopping")
            b.pluto.send(msp.set_raw_rc(b.sticks(clock()), b.profile.stick_min_us,
                                        b.profile.stick_max_us))
        for s, h in old.items():
            signal.signal(s, h)
    # ticks, deadline_misses (overruns: the bridge's own work took longer than a tick),
    # max_lateness_s, lateness_p99_s, worst_ticks (sim/realtime.py DeadlineAccount)
    return dict(rate_hz=rate, **deadlines.summary(), drones=[b.summary() for b in bridges])

