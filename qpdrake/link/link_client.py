"""GroundLink: the ground station's end of the signed MAVLink link, without Drake.

It owns the socket and everything that comes in or goes out on it:

- ``open`` / ``close`` the ground socket (loopback unless the scenario allows the network);
- ``pump``: read every waiting datagram (never blocks) and act on it: mocap poses into
  each body's last two frames (``_Body``), drone heartbeats (armed, failsafe) and a
  bridge's STATUSTEXT and battery into the safety supervisor and the health figures;
- ``heartbeat``: the GCS heartbeat to every drone at ``hardware.heartbeat_hz``;
- ``send_arm``, ``send_commands``: arm or disarm every drone; each drone's command
  through the safety layer (a setpoint, or a disarm);
- ``missing``, ``mark_flight_start``: what has not been heard yet; count the flight only;
- ``records``: every mocap frame and telemetry item as received (flight.mcap's
  ``/mocap/frames`` and ``/telemetry``), the last RECORD_S of them.

``HardwareVehicles`` (the Drake system, link/hardware_vehicles.py) owns one as ``.ground_link``
and calls it from its per-frame step; the ground run (link/ground.py) uses it directly to
wait for the drones, arm them, and disarm them on the way out. Its state lives here, not
in a Drake Context: a hardware link has one present.
"""

import collections
import math
import time

import numpy as np

from . import messages as msgs
from .mavwire import RECEIVE_BUFFER_BYTES, LinkCounters, MavEndpoint, load_key, parse_address
from .safety import Mode

# How much of what came in the ground keeps for the flight log, s: bounded, so a long wait
# on the ground cannot grow it without end (about 0.5 kB a frame: 270 MB for 30 min of
# three bodies at 100 Hz at the most; a flight of minutes keeps a tenth of that).
RECORD_S = 1800.0
# Telemetry items kept a second per drone at most, for that bound (battery, texts and
# heartbeat changes come at a few Hz).
_TELEMETRY_HZ = 10.0


def _text(text):
    """STATUSTEXT's text as printable ASCII (it comes off the wire)."""
    if isinstance(text, bytes):
        text = text.decode("ascii", "replace")
    return "".join(c if c.isprintable() else "?" for c in text.rstrip("\0"))


class LinkError(RuntimeError):
    """The link could not be brought up (no heartbeat, no pose, no arming); says which."""


class _Body:
    """The last two accepted mocap frames of one rigid body, and how old its data is.

    Times in s, positions in m (world frame, z up), attitudes as rotation matrices.
    Age is measured on the capture time stamps, so a late frame does not make old data
    look fresh. The mocap's clock need not match ours: the offset between them is
    taken as the smallest (arrival - capture) seen over the last ``_OFFSET_WINDOW_S``
    (the fastest path through the network), so an age counts the delay beyond that.
    """

    _OFFSET_WINDOW_S = 10.0

    def __init__(self):
        self.t = self.t_prev = None
        self.p = self.p_prev = None
        self.R = self.R_prev = None
        self.arrival = -math.inf
        self.forwarded_t = None      # capture time of the last pose sent on to the drone, s
        self.frames = self.gaps = self.stale = 0
        # What came before the flight (mark_flight_start): frames the ground did not read
        # while it waited for a person to arm are not lost in flight.
        self.frames_before_flight = self.lost_before_flight = 0
        self._delays = collections.deque()      # (arrival, arrival - capture), increasing

    def mark_flight_start(self):
        """From now on frames, lost and stale count the flight only."""
        self.frames_before_flight, self.lost_before_flight = self.frames, self.lost
        self.frames = self.gaps = self.stale = 0

    @property
    def lost(self):
        """Frames never seen since the flight started (or since the first frame, before it):
        gaps in the capture times not filled by a late arrival."""
        return max(0, self.gaps - self.stale)

    def offset(self):
        return self._delays[0][1] if self._delays else 0.0

    def age(self, now):
        """Seconds since the newest frame's capture, on our clock (inf before any frame)."""
        return math.inf if self.t is None else now - (self.t + self.offset())

    def height(self):
        """Height of the newest frame, m (inf before any)."""
        return math.inf if self.p is None else float(self.p[2])

    def vertical_speed(self):
        """Vertical speed over the last two frames, m/s (nan before two)."""
        if self.p is None or self.p_prev is None or not self.t > self.t_prev:
            return math.nan
        return float((self.p[2] - self.p_prev[2]) / (self.t - self.t_prev))

    def take(self, t, p, R, arrival, rate_hz):
        """Take a frame captured at ``t`` (s, the mocap's clock) that arrived at ``arrival``
        (s, ours); returns (frames missing before it, stale: older than the newest one)."""
        d = self._delays                      # sliding-window minimum (monotonic queue)
        delay = arrival - t
        while d and d[-1][1] >= delay:
            d.pop()
        d.append((arrival, delay))
        while d[0][0] < arrival - self._OFFSET_WINDOW_S:
            d.popleft()
        if self.t is not None and t <= self.t:
            self.stale += 1        # out of order or duplicate: a newer frame is already in
            return 0, True
        gap = 0
        if self.t is not None:
            gap = max(0, round((t - self.t) * rate_hz) - 1)
            self.gaps += gap
            self.t_prev, self.p_prev, self.R_prev = self.t, self.p, self.R
        else:
            self.t_prev, self.p_prev, self.R_prev = t, p, R
        self.t, self.p, self.R, self.arrival = t, p, R, arrival
        self.frames += 1
        return gap, False


class GroundLink:
    """The ground's socket to n drones and the mocap, and what it heard (module docstring)."""

    def __init__(self, hardware, n, mocap_rate_hz, max_thrusts, supervisor, clock=time.monotonic):
        """hardware: HardwareSettings, checked for n quads (addresses, key, heartbeat rate);
        mocap_rate_hz: the mocap's frame rate, Hz (a gap in capture times is frames lost);
        max_thrusts (n, N): what a setpoint's thrust fraction is of; supervisor: the
        SafetySupervisor each command goes through and each drone's report goes to; clock:
        a monotonic wall clock, s."""
        self.settings, self.n, self.supervisor, self.clock = hardware, n, supervisor, clock
        self.mocap_rate = mocap_rate_hz
        self.max_thrusts = np.asarray(max_thrusts, dtype=float)
        self.links = hardware.drone_links(n)               # (address, system id) per drone
        self.ground = parse_address(hardware.ground_address, "hardware.ground_address")
        self.mocap = parse_address(hardware.mocap_address, "hardware.mocap_address")
        self.body_names = ["payload"] + [f"quad {i}" for i in range(n)]
        self.endpoint = None
        self.receive_buffer_bytes = None      # the socket's, as the OS granted it, once open
        self.counters = LinkCounters()
        self._record_sizes = (int(RECORD_S * mocap_rate_hz * (n + 1)),
                              int(RECORD_S * _TELEMETRY_HZ * n))
        self._reset()

    def _reset(self):
        self.bodies = [_Body() for _ in range(self.n + 1)]     # payload, then quad i
        self.heard = np.full(self.n, -math.inf)     # when each drone was last heard, s
        self.reported_armed = np.zeros(self.n, bool)
        self.battery_v = np.full(self.n, math.nan)     # SYS_STATUS from a bridge, V
        self.sent_thrust = np.zeros(self.n)      # the last command's thrust per drone, N
        self.setpoints_sent = 0
        self.poses_forwarded = 0        # ATT_POS_MOCAP sent on to the drones (forward_poses)
        self.dropped_before_flight = 0  # datagrams the ground's socket dropped before it
        self._last_heartbeat = -math.inf
        # What came in, as received (records): per mocap frame (body, capture s, p, R,
        # arrival s, frames missing before it, stale); per telemetry item (arrival s,
        # drone, kind, value, text), heartbeats only when armed or failsafe change.
        self._frames = collections.deque(maxlen=self._record_sizes[0])
        self._telemetry = collections.deque(maxlen=self._record_sizes[1])
        self._heard_state = [None] * self.n       # each drone's last (armed, failsafe)

    @property
    def is_open(self):
        """Whether the socket is open."""
        return self.endpoint is not None

    def open(self, receive_buffer_bytes=RECEIVE_BUFFER_BYTES):
        """Open the ground socket (loopback unless the scenario allows the network), asking
        for a receive buffer of that many bytes (link/mavwire.py says why so large), and
        start from nothing heard."""
        hw = self.settings
        key = load_key(hw.key_file, "hardware.key_file") if hw.signing else None
        peers = {addr: {sid} for addr, sid in self.links}
        peers.setdefault(self.mocap, set()).add(hw.mocap_system_id)
        self.endpoint = MavEndpoint(self.ground, peers, system_id=255, component_id=190,
                                    key=key, signing=hw.signing, link_id=0,
                                    allow_network=hw.allow_network, where="hardware.ground_address",
                                    replay_window_s=hw.replay_window_s,
                                    receive_buffer_bytes=receive_buffer_bytes)
        self.counters = self.endpoint.counters
        self.receive_buffer_bytes = self.endpoint.receive_buffer_bytes
        self._reset()

    def close(self):
        """Close the socket; the counters stay readable."""
        if self.endpoint:
            self.counters = self.endpoint.counters
            self.endpoint.close()
            self.endpoint = None

    def pump(self):
        """Read and act on every datagram waiting now."""
        if self.endpoint is not None:
            self.handle(self.endpoint.poll())

    def handle(self, received):
        """Act on frames the endpoint accepted (poses, heartbeats); ignore the rest."""
        drone_of = {addr: i for i, (addr, _) in enumerate(self.links)}
        for r in received:
            msg = r.msg
            if r.address == self.mocap and msg.get_srcSystem() == self.settings.mocap_system_id:
                self._take_pose(msg, r.arrival)
                continue
            i = drone_of.get(r.address)
            if i is None:
                continue
            self.heard[i] = r.arrival
            hb = msgs.decode_heartbeat(msg) if msg.get_type() == "HEARTBEAT" else None
            if hb is not None:
                if hb != self._heard_state[i]:
                    self._heard_state[i] = hb
                    self._telemetry.append((r.arrival, i, "heartbeat", hb, ""))
                self.reported_armed[i] = hb[0]
                self.supervisor.drone_reports(i, hb[0])
                if hb[1]:
                    self.supervisor.record(i, "drone reports failsafe", "its heartbeat state "
                                           "is CRITICAL")
            elif msg.get_type() == "STATUSTEXT":
                # A bridge's own actions (PlutoX TCP drops, landing the drone itself).
                text = _text(msg.text)
                self.supervisor.record(i, "drone says", text, once=False)
                self._telemetry.append((r.arrival, i, "statustext", None, text))
            elif msg.get_type() == "SYS_STATUS" and msg.voltage_battery != 0xFFFF:
                self.battery_v[i] = msg.voltage_battery / 1000.0
                self._telemetry.append((r.arrival, i, "battery", self.battery_v[i], ""))

    def _take_pose(self, msg, arrival):
        comp = msg.get_srcComponent()
        body = 0 if comp == msgs.PAYLOAD_COMPONENT else comp - 1
        pose = msgs.decode_pose(msg)
        if pose is None or not 0 <= body <= self.n:
            self.endpoint.reject_invalid()
            return
        gap, stale = self.bodies[body].take(*pose, arrival, self.mocap_rate)
        self._frames.append((body, pose[0], pose[1], pose[2], arrival, gap, stale))

    def records(self):
        """(frames, telemetry): what came in since ``open``, oldest first (the last RECORD_S
        of it): each mocap frame as (body: 0 payload, 1 + i quad i; capture time s on the
        mocap's clock; p (3,) m; R (3, 3); arrival s on our clock; frames missing before
        it; stale), each telemetry item as (arrival s, drone, kind: "heartbeat" (value
        (armed, failsafe), when they change), "battery" (value V) or "statustext" (text),
        value, text)."""
        return list(self._frames), list(self._telemetry)

    def heartbeat(self, now):
        """Send every drone our GCS heartbeat if one is due at ``now`` (s, on our clock)."""
        if now - self._last_heartbeat >= 1.0 / self.settings.heartbeat_hz:
            self._last_heartbeat = now
            for addr, _ in self.links:
                self.endpoint.send(msgs.gcs_heartbeat(), addr)

    def missing(self):
        """What has not been heard yet: drone and body names."""
        out = [f"drone {i} (heartbeat from {a[0]}:{a[1]}, system id {s})"
               for i, (a, s) in enumerate(self.links) if not np.isfinite(self.heard[i])]
        return out + [f"{name} pose (ATT_POS_MOCAP from {self.mocap[0]}:{self.mocap[1]})"
                      for name, b in zip(self.body_names, self.bodies) if b.t is None]

    def ages(self, now):
        """Each body's frame age at ``now``, s (_Body.age)."""
        return [b.age(now) for b in self.bodies]

    def mark_flight_start(self):
        """Read what is waiting, then count frames, losses and staleness over the flight only
        (the health port and metrics); the pre-flight figures stay on each body, and what
        the ground's own socket dropped before the flight in ``dropped_before_flight``."""
        self.pump()
        for b in self.bodies:
            b.mark_flight_start()
        self.dropped_before_flight = self.counters.dropped_at_socket

    def send_arm(self, arm, force=False):
        """Ask every drone to arm (or disarm; ``force``: at once, the e-stop's)."""
        for addr, sid in self.links:
            self.endpoint.send(msgs.arm_command(sid, arm, force), addr)

    def send_commands(self, commands, sink_rate, poses_fresh):
        """Each drone's command (n, 4: roll, pitch, yaw in rad, thrust in N) through the
        safety layer: a setpoint, or a disarm. ``sink_rate``: the payload's vertical speed,
        m/s; ``poses_fresh``: every body's pose within ``hardware.pose_timeout_s``."""
        sup = self.supervisor
        payload = self.bodies[0]
        for i, (addr, sid) in enumerate(self.links):
            drone = self.bodies[1 + i]
            shaped = sup.shape(i, commands[i], sink_rate, poses_fresh, drone.vertical_speed(),
                               drone.height() - payload.height(),
                               drone.vertical_speed() - payload.vertical_speed())
            if shaped is None:
                self.sent_thrust[i] = 0.0
                if self.reported_armed[i] or sup.modes[i] == Mode.STOPPED:
                    self.endpoint.send(msgs.arm_command(sid, False, force=sup.estop), addr)
                continue
            roll, pitch, yaw, thrust = shaped
            self.endpoint.send(msgs.setpoint(sid, roll, pitch, yaw, thrust,
                                             int(self.clock() * 1e3)), addr)
            self.sent_thrust[i] = thrust * self.max_thrusts[i]
            self.setpoints_sent += 1
        if self.settings.forward_poses:
            self.forward_poses()

    def forward_poses(self):
        """Send each drone its own newest pose (ATT_POS_MOCAP, its capture time) on its
        link, once per frame: a Crazyflie's onboard estimator needs it (its bridge passes it
        on as extpose), as PX4's vision input does."""
        for i, (addr, _) in enumerate(self.links):
            drone = self.bodies[1 + i]
            if drone.t is not None and drone.t != drone.forwarded_t:
                drone.forwarded_t = drone.t
                self.endpoint.send(msgs.pose(round(drone.t * 1e6), drone.p, drone.R), addr)
                self.poses_forwarded += 1

    def report(self):
        """The link's numbers for metrics.json ``link`` (docs/hardware.md): setpoints sent,
        frames per body in the flight and before it, datagrams, drops and rejections."""
        B, c = self.bodies, self.counters
        return dict(
            setpoints_sent=self.setpoints_sent, poses_forwarded=self.poses_forwarded,
            frames=[b.frames for b in B], frames_lost=[b.lost for b in B],
            frames_stale=[b.stale for b in B],
            frames_before_flight=[b.frames_before_flight for b in B],
            frames_lost_before_flight=[b.lost_before_flight for b in B],
            datagrams_received=c.received, frames_accepted=c.accepted,
            # Dropped by the ground's own socket (its receive buffer full), in the flight and
            # before it, and the buffer's size: lost at the ground, not on the link.
            dropped_at_socket=c.dropped_at_socket - self.dropped_before_flight,
            dropped_at_socket_before_flight=self.dropped_before_flight,
            receive_buffer_bytes=self.receive_buffer_bytes,
            rejected=dict(c.rejected))
