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

The socket and what arrives on it belong to the link client it owns, ``.ground_link``
(link/link_client.py ``GroundLink``): ``link.open()`` before simulating and
``link.close()`` after. This system is the per-frame step between that link and
the Diagram's ports.
"""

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
from .link_client import GroundLink, LinkError
from .mavwire import REJECTIONS
from .safety import SafetySupervisor

_BODY_FIELDS = ("frame_age_s", "frames", "frames_lost", "frames_stale")
_DRONE_FIELDS = ("link_age_s", "mode", "reported_armed", "battery_v")
_GLOBAL_FIELDS = ("deadline_misses", "max_lateness_s", "latency_s", "setpoints_sent",
                  "emergency_stop") + tuple(f"rejected_{r}" for r in REJECTIONS)


class HardwareVehicles(LeafSystem):
    """Real drones over signed MAVLink behind the Vehicles ports (module docstring). Float only."""

    def __init__(self, params, hardware, rates, clock=time.monotonic):
        """params: SystemParams; hardware: HardwareSettings (addresses, keys, safety);
        rates: LinkRates (command rate and offset, mocap rate); clock: a monotonic wall
        clock, s."""
        super().__init__()
        hw = hardware
        self.n = n = params.n
        hw.validate(n)
        self.settings, self.clock = hw, clock
        self._p = a = params.arrays()
        poses.compiled()            # estimate_vector's kernel, compiled or loaded now
        self.layout = StateLayout(n, quad_attitudes=True)
        self.period = 1.0 / rates.command_rate_hz
        hover = hover_equilibrium(params, check_thrust_limits=False)
        # What a setpoint's thrust fraction is of: the map's maximum, as calibrated.
        max_thrusts = [q.max_thrust * q.thrust_scale for q in params.quads]
        self.supervisor = SafetySupervisor(
            hw, hover.thrusts, max_thrusts, [q.max_tilt_deg for q in params.quads], clock,
            weight=a["m"] * a["g"])
        self.ground_link = GroundLink(hw, n, rates.mocap_rate_hz, max_thrusts, self.supervisor, clock)
        self._start_accounts()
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

    def _start_accounts(self):
        """The flight's own timing figures, from nothing (start_clock)."""
        self.latencies = []          # pose arrival -> setpoint sent, s (one per send)
        self.deadlines = DeadlineAccount(self.period)    # each tick's lateness, whose misses
        self._wall0 = None
        self._newest_used = self._newest_sent = -math.inf
        self._estimated = -1            # frame count of the last estimate

    def health_names(self):
        """Names of the ``link_health`` entries, in order."""
        names = [f"{b}.{f}" for b in self.ground_link.body_names for f in _BODY_FIELDS]
        names += [f"drone {i}.{f}" for i in range(self.n) for f in _DRONE_FIELDS]
        return names + list(_GLOBAL_FIELDS)

    # --- estimate ----------------------------------------------------------------------

    def estimate(self):
        """PlantState from the bodies' last two frames (None until every body has one)."""
        x = self._estimate_vector()
        return None if x is None else self.layout.unpack(x)

    def _estimate_vector(self, stretch=None):
        """The estimate as a state vector, stretch (n) filled (None until every body has a
        frame)."""
        B = self.ground_link.bodies
        if any(b.t is None for b in B):
            return None
        return estimate_vector(self._p, np.array([b.t_prev for b in B]),
                               np.array([b.p_prev for b in B]), np.array([b.R_prev for b in B]),
                               np.array([b.t for b in B]), np.array([b.p for b in B]),
                               np.array([b.R for b in B]), stretch)

    def InitializeFromLink(self, context):
        """Put the latest estimate into the context (before the first tick)."""
        stretch = np.empty(self.n)
        x = self._estimate_vector(stretch)
        if x is None:
            raise LinkError("no pose yet from: " + ", ".join(self.ground_link.missing()))
        context.SetDiscreteState(np.concatenate([x, stretch, self._health(self.clock())]))

    def _health(self, now):
        link, sup = self.ground_link, self.supervisor
        vals = []
        for b in link.bodies:
            vals += [b.age(now), b.frames, b.lost, b.stale]
        for i in range(self.n):
            vals += [now - link.heard[i], int(sup.modes[i]), float(link.reported_armed[i]),
                     link.battery_v[i]]
        rej = link.counters.rejected
        vals += [self.deadlines.misses, self.deadlines.max_lateness,
                 self.latencies[-1] if self.latencies else math.nan, link.setpoints_sent,
                 float(sup.estop)] + [rej[r] for r in REJECTIONS]
        return np.array(vals, dtype=float)

    # --- the per-frame step --------------------------------------------------------

    def start_clock(self, flight_time=0.0):
        """Tie flight time to the wall clock now (call right before Simulator.Initialize,
        which is where Drake's realtime pacing takes its own reference); deadlines and
        latencies are counted from here."""
        self._start_accounts()
        self._wall0 = self.clock() - flight_time

    def _deadline(self, t, now):
        if self._wall0 is None:
            self.start_clock(t)
        self.deadlines.tick(now - (self._wall0 + t))

    def _tick(self, context, discrete_state):
        """Read the link, rebuild the estimate from new frames, run the watchdogs, and
        refresh the health figures."""
        link, sup = self.ground_link, self.supervisor
        now = self.clock()
        self._deadline(context.get_time(), now)
        sup.flight_time = context.get_time()
        link.pump()
        x = context.get_discrete_state_vector().CopyToVector()
        version = sum(b.frames for b in link.bodies)
        estimate = None
        stretch = np.empty(self.n)
        if version != self._estimated:          # only new frames can change the estimate
            estimate = self._estimate_vector(stretch)
        if estimate is not None:
            x[:self.layout.size] = estimate
            x[self._stretch] = stretch
            self._newest_used = max(b.arrival for b in link.bodies)
            self._estimated = version
        ages = link.ages(now)
        sup.watchdog(ages, now - link.heard, link.body_names)
        fresh = max(ages) <= self.settings.pose_timeout_s
        height = x[self.layout["x0"].start + 2] if np.isfinite(self._newest_used) else math.inf
        # Heights above the floor: the lab's mocap frame has the floor at z = 0.
        sup.check_descent(height, fresh, [b.height() for b in link.bodies[1:]])
        x[self._stretch.stop:] = self._health(now)
        discrete_state.get_mutable_vector().SetFromVector(x)

    def _send(self, context):
        """Sample ``commands`` and send them (through the safety layer), with the heartbeat."""
        link = self.ground_link
        if not link.is_open:
            return
        now = self.clock()
        commands = self.get_input_port(0).Eval(context).reshape(self.n, 4)
        sink_rate = context.get_discrete_state_vector().GetAtIndex(self.layout["v0"].start + 2)
        fresh = max(link.ages(now)) <= self.settings.pose_timeout_s
        link.send_commands(commands, sink_rate, fresh)
        if self._newest_used > self._newest_sent:     # a new pose went into this setpoint
            self.latencies.append(self.clock() - self._newest_used)
            self._newest_sent = self._newest_used
        link.heartbeat(now)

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
        force = self.ground_link.sent_thrust[:, None] * st.R[:, :, 2] - (a["m"] * a["g"])[:, None] * \
            np.array([0.0, 0.0, 1.0])
        output.SetFromVector(-np.sum(force * st.q, axis=1))
