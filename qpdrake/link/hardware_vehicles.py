"""HardwareVehicles: the real drones and mocap behind the simulated Vehicles' ports.

Same ports as ``sim.vehicles.SimulatedVehicles`` (the Vehicles contract), plus one:

- input  ``commands`` (4n): per quad [roll_d, pitch_d, yaw_d (rad), thrust_d (N)];
- output ``measured_state`` (PayloadQuadsPlant layout): rebuilt from the latest
  mocap poses by ``mocap.estimate_vector``, exactly as the simulated path does (and each
  cable's stretch, output ``cable_stretch``);
- output ``true_state``: on hardware nothing knows more than the mocap, so the same;
- output ``cable_tensions`` (n, N): a quasi-static estimate, T_i = -(f_i R_i e3 - m_i g e3) . q_i
  from the thrust last sent (no sensor measures tension);
- output ``link_health``: frame ages, counts, deadline misses (``health_names()``).

Timing: a periodic update at ``command_rate_hz`` reads every waiting datagram
(never blocks) and rebuilds the estimate; a publish ``compute_delay_s`` later
sends each drone the controllers' answer through the safety layer, as the
simulated command link samples them. The system keeps its own deadline account:
Drake's realtime pacing only sleeps when it is early and promises nothing when late.

The socket and the link bookkeeping live on the system, not in the Context: a
hardware link has one present. ``open`` before simulating and ``close`` after.
"""

import collections
import math
import time

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..model import poses
from ..model.hover import hover_equilibrium
from ..sim.mocap import estimate_vector
from ..sim.realtime import DeadlineAccount
from ..sim.vehicles import VehiclesContract
from ..model.state import StateLayout
from . import messages as msgs
from .mavwire import (RECEIVE_BUFFER_BYTES, REJECTIONS, LinkCounters, MavEndpoint, load_key,
                      parse_address)
from .safety import Mode, SafetySupervisor

_BODY_FIELDS = ("frame_age_s", "frames", "frames_lost", "frames_stale")
_DRONE_FIELDS = ("link_age_s", "mode", "reported_armed", "battery_v")
_GLOBAL_FIELDS = ("deadline_misses", "max_lateness_s", "latency_s", "setpoints_sent",
                  "emergency_stop") + tuple(f"rejected_{r}" for r in REJECTIONS)


def _text(text):
    """STATUSTEXT's text as printable ASCII (it comes off the wire)."""
    if isinstance(text, bytes):
        text = text.decode("ascii", "replace")
    return "".join(c if c.isprintable() else "?" for c in text.rstrip("\0"))


class LinkError(RuntimeError):
    """The link could not be brought up (no heartbeat, no pose, no arming); says which."""


class _Body:
    """The last two accepted mocap frames of one rigid body, and how old its data is.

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

    def take(self, t, p, R, arrival, rate_hz):
        d = self._delays                      # sliding-window minimum (monotonic queue)
        delay = arrival - t
        while d and d[-1][1] >= delay:
            d.pop()
        d.append((arrival, delay))
        while d[0][0] < arrival - self._OFFSET_WINDOW_S:
            d.popleft()
        if self.t is not None and t <= self.t:
            self.stale += 1        # out of order or duplicate: a newer frame is already in
            return
        if self.t is not None:
            self.gaps += max(0, round((t - self.t) * rate_hz) - 1)
            self.t_prev, self.p_prev, self.R_prev = self.t, self.p, self.R
        else:
            self.t_prev, self.p_prev, self.R_prev = t, p, R
        self.t, self.p, self.R, self.arrival = t, p, R, arrival
        self.frames += 1


class HardwareVehicles(LeafSystem):
    """Real drones over signed MAVLink (module docstring). Float only."""

    def __init__(self, params, hardware, rates, clock=time.monotonic):
        """params: SystemParams; hardware: HardwareSettings (addresses, keys, safety);
        rates: LinkRates (command rate and offset, mocap rate)."""
        super().__init__()
        hw = hardware
        self.n = n = params.n
        hw.check(n)
        self.settings, self.params, self.clock = hw, params, clock
        self._p = params.arrays()
        poses.compiled()            # estimate_vector's kernel, compiled or loaded now
        self.layout = StateLayout(n, quad_attitudes=True)
        self.period = 1.0 / rates.command_rate_hz
        self.mocap_rate = rates.mocap_rate_hz
        self.links = hw.drone_links(n)
        self.ground = parse_address(hw.ground_address, "hardware.ground_address")
        self.mocap = parse_address(hw.mocap_address, "hardware.mocap_address")
        hover = hover_equilibrium(params, check_thrust_limits=False)
        a = params.arrays()
        self.supervisor = SafetySupervisor(
            hw, hover.thrusts, [q.max_thrust for q in params.quads],
            [q.max_tilt_deg for q in params.quads], clock, weight=a["m"] * a["g"])
        self.body_names = ["payload"] + [f"quad {i}" for i in range(n)]
        self.endpoint = None
        self.endpoint_receive_buffer = None      # bytes, once open
        self.counters = LinkCounters()
        self._reset_link()
        size = self.layout.size
        self._health_size = len(self.health_names())
        # Discrete state: [measured state, cable stretch (n), link health].
        self._stretch = slice(size, size + n)
        self._state_index = self.DeclareDiscreteState(size + n + self._health_size)
        self.DeclareVectorInputPort("commands", 4 * n)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._tick)
        self.DeclarePeriodicPublishEvent(self.period, rates.compute_delay_s, self._send)
        ticket = {self.xd_ticket()}
        self.DeclareVectorOutputPort("measured_state", size, self._calc_state,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("true_state", size, self._calc_state,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("cable_tensions", n, self._calc_tensions,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("link_health", self._health_size, self._calc_health,
                                     prerequisites_of_calc=ticket)
        # Each cable's |attachment - quad| / length from the poses (1 taut, < 1 slack).
        self.DeclareVectorOutputPort("cable_stretch", n, self._calc_stretch,
                                     prerequisites_of_calc=ticket)
        # It samples its commands on the link's schedule itself; no simulated state to set.
        self.contract = VehiclesContract(holds_commands=True, hardware=True,
                                         extra_outputs=("link_health",))
        self.physics = None

    def _reset_link(self):
        self.bodies = [_Body() for _ in range(self.n + 1)]
        self.heard = np.full(self.n, -math.inf)
        self.reported_armed = np.zeros(self.n, bool)
        self.battery_v = np.full(self.n, math.nan)     # SYS_STATUS from a bridge, V
        self.sent_thrust = np.array([0.0] * self.n)
        self.setpoints_sent = 0
        self.latencies = []          # pose arrival -> setpoint sent, s (one per send)
        self.deadlines = DeadlineAccount(self.period)    # each tick's lateness, whose misses
        self._wall0 = None
        self._last_heartbeat = -math.inf
        self._newest_used = self._newest_sent = -math.inf
        self._estimated = -1            # frame count of the last estimate
        self.dropped_before_flight = 0  # datagrams the ground's socket dropped before it

    def health_names(self):
        """Names of the ``link_health`` entries, in order."""
        names = [f"{b}.{f}" for b in self.body_names for f in _BODY_FIELDS]
        names += [f"drone {i}.{f}" for i in range(self.n) for f in _DRONE_FIELDS]
        return names + list(_GLOBAL_FIELDS)

    # --- the link ----------------------------------------------------------------------

    def open(self, receive_buffer_bytes=RECEIVE_BUFFER_BYTES):
        """Open the ground socket (loopback unless the scenario allows the network), asking
        for a receive buffer of that many bytes (link/mavwire.py says why so large)."""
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
        self.endpoint_receive_buffer = self.endpoint.receive_buffer_bytes
        self._reset_link()

    def close(self):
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
                self.reported_armed[i] = hb[0]
                self.supervisor.drone_reports(i, hb[0])
                if hb[1]:
                    self.supervisor.record(i, "drone reports failsafe", "its heartbeat state "
                                           "is CRITICAL")
            elif msg.get_type() == "STATUSTEXT":
                # A bridge's own actions (PlutoX TCP drops, landing the drone itself).
                self.supervisor.record(i, "drone says", _text(msg.text), once=False)
            elif msg.get_type() == "SYS_STATUS" and msg.voltage_battery != 0xFFFF:
                self.battery_v[i] = msg.voltage_battery / 1000.0

    def _take_pose(self, msg, arrival):
        comp = msg.get_srcComponent()
        body = 0 if comp == msgs.PAYLOAD_COMPONENT else comp - 1
        pose = msgs.decode_pose(msg)
        if pose is None or not 0 <= body <= self.n:
            self.endpoint.reject_invalid()
            return
        self.bodies[body].take(*pose, arrival, self.mocap_rate)

    def heartbeat(self, now):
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

    def send_arm(self, arm, force=False):
        for addr, sid in self.links:
            self.endpoint.send(msgs.arm_command(sid, arm, force), addr)

    # --- estimate ----------------------------------------------------------------------

    def estimate(self):
        """PlantState from the bodies' last two frames (None until every body has one)."""
        x = self._estimate_vector()
        return None if x is None else self.layout.unpack(x)

    def _estimate_vector(self, stretch=None):
        """The estimate as a state vector, stretch (n) filled (None until every body has a
        frame)."""
        if any(b.t is None for b in self.bodies):
            return None
        B = self.bodies
        return estimate_vector(self._p, np.array([b.t_prev for b in B]),
                               np.array([b.p_prev for b in B]), np.array([b.R_prev for b in B]),
                               np.array([b.t for b in B]), np.array([b.p for b in B]),
                               np.array([b.R for b in B]), stretch)

    def InitializeFromLink(self, context):
        """Put the latest estimate into the context (before the first tick)."""
        stretch = np.empty(self.n)
        x = self._estimate_vector(stretch)
        if x is None:
            raise LinkError("no pose yet from: " + ", ".join(self.missing()))
        context.SetDiscreteState(np.concatenate([x, stretch, self._health(self.clock())]))

    def _health(self, now):
        vals = []
        for b in self.bodies:
            vals += [b.age(now), b.frames, b.lost, b.stale]
        for i in range(self.n):
            vals += [now - self.heard[i], int(self.supervisor.modes[i]),
                     float(self.reported_armed[i]), self.battery_v[i]]
        rej = self.counters.rejected
        vals += [self.deadlines.misses, self.deadlines.max_lateness,
                 self.latencies[-1] if self.latencies else math.nan, self.setpoints_sent,
                 float(self.supervisor.estop)] + [rej[r] for r in REJECTIONS]
        return np.array(vals, dtype=float)

    def mark_flight_start(self):
        """Read what is waiting, then count frames, losses and staleness over the flight only
        (the health port and metrics); the pre-flight figures stay on each body, and what
        the ground's own socket dropped before the flight in ``dropped_before_flight``."""
        self.pump()
        for b in self.bodies:
            b.mark_flight_start()
        self.dropped_before_flight = self.counters.dropped_at_socket

    def start_clock(self, flight_time=0.0):
        """Tie flight time to the wall clock now (call right after Simulator.Initialize, which
        is where Drake's realtime pacing takes its own reference)."""
        self._wall0 = self.clock() - flight_time

    def _deadline(self, t, now):
        if self._wall0 is None:
            self.start_clock(t)
        self.deadlines.tick(now - (self._wall0 + t))

    def _tick(self, context, discrete_state):
        now = self.clock()
        self._deadline(context.get_time(), now)
        self.supervisor.flight_time = context.get_time()
        self.pump()
        x = context.get_discrete_state_vector().CopyToVector()
        version = sum(b.frames for b in self.bodies)
        estimate = None
        stretch = np.empty(self.n)
        if version != self._estimated:          # only new frames can change the estimate
            estimate = self._estimate_vector(stretch)
        if estimate is not None:
            x[:self.layout.size] = estimate
            x[self._stretch] = stretch
            self._newest_used = max(b.arrival for b in self.bodies)
            self._estimated = version
        ages = [b.age(now) for b in self.bodies]
        self.supervisor.watchdog(ages, now - self.heard, self.body_names)
        fresh = max(ages) <= self.settings.pose_timeout_s
        height = x[self.layout["x0"].start + 2] if np.isfinite(self._newest_used) else math.inf
        # Heights above the floor: the lab's mocap frame has the floor at z = 0.
        self.supervisor.check_descent(height, fresh, [self._drone_z(i) for i in range(self.n)])
        x[self._stretch.stop:] = self._health(now)
        discrete_state.get_mutable_vector().SetFromVector(x)

    def _send(self, context):
        if self.endpoint is None:
            return
        now = self.clock()
        commands = self.get_input_port(0).Eval(context).reshape(self.n, 4)
        sink_rate = context.get_discrete_state_vector().GetAtIndex(self.layout["v0"].start + 2)
        fresh = max(b.age(now) for b in self.bodies) <= self.settings.pose_timeout_s
        self.send_commands(commands, sink_rate, fresh)
        if self._newest_used > self._newest_sent:     # a new pose went into this setpoint
            self.latencies.append(self.clock() - self._newest_used)
            self._newest_sent = self._newest_used
        self.heartbeat(now)

    def _drone_z(self, i):
        """Quad i's height from its newest mocap frame, m (inf before any)."""
        b = self.bodies[1 + i]
        return math.inf if b.p is None else float(b.p[2])

    def _drone_rate(self, i):
        """Quad i's vertical speed over its last two mocap frames, m/s (nan before two)."""
        b = self.bodies[1 + i]
        if b.p is None or b.p_prev is None or not b.t > b.t_prev:
            return math.nan
        return float((b.p[2] - b.p_prev[2]) / (b.t - b.t_prev))

    def send_commands(self, commands, sink_rate, poses_fresh):
        """Each drone's command through the safety layer: a setpoint, or a disarm."""
        sup = self.supervisor
        for i, (addr, sid) in enumerate(self.links):
            shaped = sup.shape(i, commands[i], sink_rate, poses_fresh, self._drone_rate(i))
            if shaped is None:
                self.sent_thrust[i] = 0.0
                if self.reported_armed[i] or sup.modes[i] == Mode.STOPPED:
                    self.endpoint.send(msgs.arm_command(sid, False, force=sup.estop), addr)
                continue
            roll, pitch, yaw, thrust = shaped
            self.endpoint.send(msgs.setpoint(sid, roll, pitch, yaw, thrust,
                                             int(self.clock() * 1e3)), addr)
            self.sent_thrust[i] = thrust * self.params.quads[i].max_thrust
            self.setpoints_sent += 1

    # --- outputs -------------------------------------------------------------------

    def _calc_state(self, context, output):
        output.SetFromVector(context.get_discrete_state_vector().CopyToVector()[:self.layout.size])

    def _calc_health(self, context, output):
        output.SetFromVector(
            context.get_discrete_state_vector().CopyToVector()[self._stretch.stop:])

    def _calc_stretch(self, context, output):
        output.SetFromVector(context.get_discrete_state_vector().CopyToVector()[self._stretch])

    def _calc_tensions(self, context, output):
        st = self.layout.unpack(
            context.get_discrete_state_vector().CopyToVector()[:self.layout.size])
        a = self._p
        force = self.sent_thrust[:, None] * st.R[:, :, 2] - (a["m"] * a["g"])[:, None] * \
            np.array([0.0, 0.0, 1.0])
        output.SetFromVector(-np.sum(force * st.q, axis=1))

