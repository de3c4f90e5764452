"""Take-off and landing around the flying loop: which law commands the quads, phase by phase.

    measured_state, cable_stretch, flight_commands (leader + PAC/CAC), request
        -> FlightPhases -> commands (4n) -> Vehicles;   outputs ``phase``, ``pilot_clock``

PAC and CAC assume taut cables and a hanging payload: they cannot lift a payload off the
floor or set it down. docs/flight_phases.md draws the sequence; in short:

  0 ground   motors off; every quad on the floor beside the payload, its cable slack.
  1 climb    each quad flies its own position hold (PD + its own weight) along a straight
             line from where it rests to its hover slot above its attachment point. The line
             stays inside the cable's sphere, so the cable stays slack until the slot.
  2 pull     at the slots, each quad adds a pull along its cable, ramped to ``pull_share``
             of its hover tension; the payload still rests on the floor.
  3 flight   every cable taut at that share: PAC + CAC on the followers, the pilot on the
             leader; the pilot clock starts (the pilot model's waypoints count from here).
  4 lower    the followers keep PAC + CAC; the leader is flown by the pilot model's law
             (control.leader), which lowers the payload at ``descent_speed_mps``.
  5 release  the payload rests: each quad flies its position hold down a straight line to
             a spot on the floor beside it (the cables slacken at once); each is disarmed
             (zero command) at touchdown.
  6 landed   every quad disarmed; a person may take off again.

A person asks for take-off and landing on the ``request`` input (+1 take off, -1 land;
the gamepad's buttons and the keyboard's keys); left unconnected, the timeline decides
(take off at ``takeoff_at_s``, land ``land_after_s`` after the pilot's last waypoint).
A take-off that does not get every cable taut within ``timeout_s`` goes back down.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..model.hover import hover_equilibrium
from ..model.linalg import rotation_from_quaternion
from ..model.plant import PayloadQuadsPlant
from ..model.state import PlantState, StateLayout
from . import ground_kernel
from .leader import LeaderPd
from .thrust_map import ThrustToAttitude

GROUND, CLIMB, PULL, FLIGHT, LOWER, RELEASE, LANDED = range(7)
PHASE_NAMES = ("ground", "climb", "pull", "flight", "lower", "release", "landed")
# How far past its slot a climbing quad aims along its cable, m: the cable then tautens
# under a small pull instead of the quad hovering a hair short of it.
OVERREACH_M = 0.02
# A payload (quad) this close above its resting height counts as down, m.
DOWN_M = 0.01
# A payload slower than this counts as at rest, m/s.
REST_MPS = 0.05
# Where a landing aims below the floor, m: bodies arrive moving, pressed down, not hovering.
BELOW_M = 0.05


@dataclass
class PhaseSettings:
    """Take-off and landing (control.phases): off, a flight starts and ends in the air."""

    # Start on the floor, take off and land (needs simulation.cables: hybrid and
    # simulation.floor_contact.enabled in simulation).
    enabled: bool = False
    # Horizontal distance from each attachment point to where its quad rests on the floor
    # before take-off and after landing, m (less than every cable's length).
    quad_spacing_m: float = 0.3
    # Flight time the timeline starts the take-off at, s (no person's request input).
    takeoff_at_s: float = 1.0
    # Speed of the climbing quads' targets, m/s.
    climb_speed_mps: float = 0.3
    # Share of each cable's hover tension pulled before PAC/CAC engage, in (0, 1].
    pull_share: float = 0.8
    # Time over which the pull ramps to that share, s.
    pull_time_s: float = 1.0
    # cable_stretch at or above which a cable counts as taut.
    taut_stretch: float = 0.99
    # Hover after the pilot's last waypoint (or recorded sample) before the timeline's
    # landing, s; negative: the timeline never lands.
    land_after_s: float = 2.0
    # Speed the payload is lowered at and the quads descend at, m/s.
    descent_speed_mps: float = 0.25
    # Natural frequency of each quad's own position hold (climb, pull, release), rad/s;
    # critically damped.
    hold_frequency: float = 3.0
    # Longest any of climb, pull, lower and release may take before the next step is
    # forced (climb and pull: back to the floor), s.
    timeout_s: float = 20.0

    def validate(self, cable_lengths, where="phases"):
        """Raise ValueError naming the field when a value is out of range."""
        positive = ("quad_spacing_m", "climb_speed_mps", "pull_time_s", "descent_speed_mps",
                    "hold_frequency", "timeout_s")
        for name in positive:
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{where}.{name}: must be a positive number, got {v!r}")
        if not 0 < self.pull_share <= 1:
            raise ValueError(f"{where}.pull_share: must be in (0, 1], got {self.pull_share!r}")
        if not 0.5 < self.taut_stretch <= 1:
            raise ValueError(f"{where}.taut_stretch: must be in (0.5, 1], got "
                             f"{self.taut_stretch!r}")
        if not np.isfinite(self.takeoff_at_s) or self.takeoff_at_s < 0:
            raise ValueError(f"{where}.takeoff_at_s: must be >= 0 s, got {self.takeoff_at_s!r}")
        if not np.isfinite(self.land_after_s):
            raise ValueError(f"{where}.land_after_s: must be a number, got "
                             f"{self.land_after_s!r}")
        for i, length in enumerate(cable_lengths):
            if not self.quad_spacing_m < length:
                raise ValueError(
                    f"{where}.quad_spacing_m: {self.quad_spacing_m} m does not fit cable {i} "
                    f"({length} m long): a quad resting that far from its attachment point "
                    "would drag the payload; give a spacing below every cable's length")
        return self


class _Payload(NamedTuple):
    """The payload as measured: position (3, m, world), rotation (3, 3, body to world),
    velocity (3, m/s, world)."""
    x0: np.ndarray
    R0: np.ndarray
    v0: np.ndarray


def _outward(rho):
    """Horizontal unit vectors (n, 3), payload frame, from the payload's centre out through
    each attachment point (evenly spread where an attachment sits at the centre)."""
    n = len(rho)
    out = np.zeros((n, 3))
    for i, r in enumerate(rho):
        h = np.array([r[0], r[1], 0.0])
        if np.linalg.norm(h) < 1e-6:
            a = 2 * np.pi * i / n
            h = np.array([np.cos(a), np.sin(a), 0.0])
        out[i] = h / np.linalg.norm(h)
    return out


def floor_start_state(params, settings, floor_z, xy=(0.0, 0.0), sink_m=0.0):
    """PlantState of a flight that starts on the floor: the payload level at ``xy`` resting
    on its attachment points, each quad level on the floor ``settings.quad_spacing_m``
    outward of its attachment point, every cable slack (taut all False)."""
    a = params.arrays()
    n, rho, length = params.n, a["rho"], a["l"]
    z = floor_z - sink_m
    x0 = np.array([xy[0], xy[1], z - rho[:, 2].min()])
    attach = x0 + rho
    xq = attach + settings.quad_spacing_m * _outward(rho)
    xq[:, 2] = z
    return PlantState(x0=x0, R0=np.eye(3), v0=np.zeros(3), Omega0=np.zeros(3),
                      q=(attach - xq) / length[:, None], omega=np.zeros((n, 3)),
                      R=np.repeat(np.eye(3)[None], n, axis=0), Omega=np.zeros((n, 3)),
                      taut=np.zeros(n, bool))


class FlightPhases(LeafSystem):
    """Take-off, flight and landing (module docstring). Float only: it is logic.

    params: SystemParams; settings: PhaseSettings; leader: the scenario's LeaderModel (its
    law lowers the payload); thrust_map: the leader law's map; period: the mocap frame
    period, s (phases change and velocities are differenced frame to frame); floor_z: m;
    land_at_s: pilot-clock time (s) the timeline lands at, or None for never.

    Inputs: ``measured_state`` (plant layout), ``cable_stretch`` (n), ``flight_commands``
    (4n, the leader and PAC/CAC), ``request`` (1, optional: +1 take off, -1 land).
    Outputs: ``commands`` (4n) for the vehicles, ``phase`` (1, the code above),
    ``pilot_clock`` (1, s since PAC/CAC engaged; 0 before).
    """

    def __init__(self, params, settings, leader, thrust_map, period, floor_z, land_at_s=None):
        super().__init__()
        self.params, self.s, self.period = params, settings, float(period)
        self.n = n = params.n
        self.floor_z = float(floor_z)
        self.land_at_s = None if land_at_s is None or settings.land_after_s < 0 \
            else float(land_at_s)
        a = params.arrays()
        self._rho, self._l, self._m, self._g = a["rho"], a["l"], a["m"], float(a["g"])
        self._outward = _outward(self._rho)
        hover = hover_equilibrium(params, check_thrust_limits=False)
        self._hover_tension = hover.tensions
        # Each quad's hover slot relative to the payload (payload frame; hover is level).
        plant = PayloadQuadsPlant(params)
        st = plant.HoverState(np.zeros(3))
        self._slot = self._rho - self._l[:, None] * st.q
        self._cable_dir = -st.q                                 # attachment -> quad, unit
        self._rest_z = self.floor_z - self._rho[:, 2].min()     # payload centre at rest, m
        w = float(settings.hold_frequency)
        self._kp, self._kd = self._m * w * w, 2.0 * w * self._m
        self._map = ThrustToAttitude(params.quads, self._m * self._g, mode="exact")
        self._attitude = ground_kernel.functions(True)["attitude_commands"]
        self._leader = LeaderPd(params, leader, thrust_map)
        self.layout = StateLayout(n, quad_attitudes=True)
        self._x0, self._v0 = self.layout["x0"], self.layout["v0"]
        self._quat0, self._q = self.layout["quat0"], self.layout["q"]
        self.events = []                       # (time s, phase name, why)
        # State: [phase, phase start s, engage s, disarmed (n), previous quad positions (3n),
        # path start (3n), path end (3n), cable directions at the slots (3n, attachment ->
        # quad, world: what the pull acts along), lowering start (3)]
        self._slices = {}
        offset = 0
        for name, width in (("phase", 1), ("t0", 1), ("engaged", 1), ("disarmed", n),
                            ("p_prev", 3 * n), ("p_from", 3 * n), ("p_to", 3 * n),
                            ("dirs", 3 * n), ("lower_from", 3)):
            self._slices[name] = slice(offset, offset + width)
            offset += width
        init = np.zeros(offset)
        init[self._slices["disarmed"]] = 1.0
        init[self._slices["p_prev"]] = np.nan
        init[self._slices["engaged"]] = np.nan
        self._state = self.DeclareDiscreteState(BasicVector(init))
        self._x = self.DeclareVectorInputPort("measured_state", self.layout.size)
        self._stretch = self.DeclareVectorInputPort("cable_stretch", n)
        self._flight = self.DeclareVectorInputPort("flight_commands", 4 * n)
        self._request = self.DeclareVectorInputPort("request", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        # A flight starts: its events start afresh (one built Diagram flies many flights).
        self.DeclareInitializationDiscreteUpdateEvent(self._restart)
        self.DeclareVectorOutputPort("commands", 4 * n, self._calc_commands)
        self.DeclareVectorOutputPort("phase", 1, self._calc_phase,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("pilot_clock", 1, self._calc_clock,
                                     prerequisites_of_calc={self.xd_ticket()})

    # --- reading -----------------------------------------------------------------------

    def _get(self, v, name):
        return v[self._slices[name]]

    def _bodies(self, context):
        """(state vector, _Payload, quad positions (n, 3), cable stretch (n)) measured.

        Only what the phases use is read off the state, not a whole PlantState: this runs
        twice a frame outside the flight phase (under the profiler the unpack was a fifth of a
        take-off's time)."""
        x = self._x.Eval(context)
        R0 = rotation_from_quaternion(x[self._quat0])
        payload = _Payload(x[self._x0], R0, x[self._v0])
        s = x[self._q].reshape(self.n, 3)
        q = s / np.sqrt(np.sum(s * s, axis=1))[:, None]
        stretch = self._stretch.Eval(context)
        attach = payload.x0 + self._rho @ R0.T
        return x, payload, attach - (np.clip(stretch, 0.0, 1.0) * self._l)[:, None] * q, stretch

    def _requested(self, context):
        if not self._request.HasValue(context):
            return 0.0
        return float(self._request.Eval(context)[0])

    # --- the laws ----------------------------------------------------------------------

    def _path(self, v, t):
        """Targets (n, 3) and target velocities (n, 3) along the straight paths, every quad
        taking the same time, its speed peaking at the phase's speed and easing to zero at
        both ends (s = (1 - cos pi tau) / 2), so a climbing quad meets its cable gently."""
        start, end = self._get(v, "p_from").reshape(-1, 3), self._get(v, "p_to").reshape(-1, 3)
        phase = int(v[0])
        if phase == PULL:          # held at the slot itself: the pull alone sets the tension
            return end - OVERREACH_M * self._get(v, "dirs").reshape(-1, 3), np.zeros_like(end)
        speed = self.s.climb_speed_mps if phase == CLIMB else self.s.descent_speed_mps
        span = max(np.linalg.norm(end - start, axis=1).max(), 1e-9)
        duration = 0.5 * np.pi * span / speed
        tau = (t - v[1]) / duration
        if tau >= 1.0:
            return end, np.zeros_like(end)
        s = 0.5 * (1.0 - np.cos(np.pi * tau))
        rate = 0.5 * np.pi * np.sin(np.pi * tau) / duration
        return start + s * (end - start), rate * (end - start)

    def _hold(self, v, t, p):
        """Every quad's position-hold command (4n): PD to its path, its own weight, and in
        the pull phase a ramped pull along its cable."""
        target, target_v = self._path(v, t)
        prev = self._get(v, "p_prev").reshape(-1, 3)
        vel = np.zeros_like(p) if np.isnan(prev).any() else (p - prev) / self.period
        u = self._kp[:, None] * (target - p) + self._kd[:, None] * (target_v - vel)
        u[:, 2] += self._m * self._g
        if int(v[0]) == PULL:
            ramp = min(1.0, (t - v[1]) / self.s.pull_time_s)
            u += (ramp * self.s.pull_share * self._hover_tension)[:, None] * \
                self._get(v, "dirs").reshape(-1, 3)
        out = np.empty(4 * self.n)
        self._attitude(np.ascontiguousarray(u.ravel()), self.n, *self._map.map_args, out)
        return out

    def _lower_target(self, v, t):
        """The payload target while lowering (3, m): straight down at the descent speed to
        BELOW_M under its resting height."""
        start = self._get(v, "lower_from")
        z = max(start[2] - self.s.descent_speed_mps * (t - v[1]), self._rest_z - BELOW_M)
        return np.array([start[0], start[1], z])

    def _calc_commands(self, context, output):
        v = context.get_discrete_state_vector().get_value()
        t, phase = context.get_time(), int(v[0])
        if phase in (GROUND, LANDED):
            output.SetFromVector(np.zeros(4 * self.n))
            return
        if phase == FLIGHT:
            output.SetFromVector(self._flight.Eval(context))
            return
        x, st, p, _ = self._bodies(context)
        if phase == LOWER:
            out = np.array(self._flight.Eval(context), float)
            out[:4] = self._leader.commands_at(np.asarray(x, float), self._lower_target(v, t))
        else:
            out = self._hold(v, t, p)
        # A disarmed quad's motors are off: a zero command (no thrust, level).
        off = np.repeat(self._get(v, "disarmed") > 0.5, 4)
        out[off] = 0.0
        output.SetFromVector(out)

    def _calc_phase(self, context, output):
        output.SetFromVector([context.get_discrete_state_vector().GetAtIndex(0)])

    def _calc_clock(self, context, output):
        v = context.get_discrete_state_vector().get_value()
        engaged = v[self._slices["engaged"]][0]
        output.SetFromVector([0.0 if np.isnan(engaged) else context.get_time() - engaged])

    # --- the phase machine -------------------------------------------------------------

    def _restart(self, context, discrete_state):
        self.events = []
        discrete_state.get_mutable_vector().SetFromVector(
            context.get_discrete_state_vector().get_value())

    def _enter(self, v, t, phase, why):
        v[0], v[1] = phase, t
        self.events.append((t, PHASE_NAMES[phase], why))

    def _update(self, context, discrete_state):
        v = context.get_discrete_state_vector().CopyToVector()
        t, phase = context.get_time(), int(v[0])
        request = self._requested(context)
        auto = not self._request.HasValue(context)
        if phase == FLIGHT:
            # The common case, kept cheap: only the clock and the person are looked at.
            clock = t - v[self._slices["engaged"]][0]
            if request < -0.5 or (auto and self.land_at_s is not None and clock >= self.land_at_s):
                v[self._slices["lower_from"]] = self._x.Eval(context)[self._x0]
                self._enter(v, t, LOWER, "landing requested" if not auto else "timeline")
                discrete_state.get_mutable_vector().SetFromVector(v)
            return
        x, st, p, stretch = self._bodies(context)
        taut = bool(np.all(stretch >= self.s.taut_stretch))
        late = t - v[1] > self.s.timeout_s
        if phase in (GROUND, LANDED):
            if (request > 0.5) or (auto and phase == GROUND and t >= self.s.takeoff_at_s):
                self._climb(v, st, p)
                self._enter(v, t, CLIMB, "take-off requested" if not auto else "timeline")
        elif phase == CLIMB:
            if taut:
                self._enter(v, t, PULL, "every cable taut at its slot")
            elif late or request < -0.5:
                self._release(v, st, p)
                self._enter(v, t, RELEASE, "landing requested" if not late else
                            f"take-off aborted: cables {np.flatnonzero(stretch < self.s.taut_stretch).tolist()} "
                            f"not taut after {self.s.timeout_s:g} s")
        elif phase == PULL:
            if t - v[1] >= self.s.pull_time_s and taut:
                v[self._slices["engaged"]] = t
                self._enter(v, t, FLIGHT, f"every cable taut at {self.s.pull_share:g} of its "
                            "hover share: PAC + CAC engaged")
            elif late or request < -0.5:
                self._release(v, st, p)
                self._enter(v, t, RELEASE, "landing requested" if not late else
                            "take-off aborted: the pull did not keep every cable taut")
        elif phase == LOWER:
            down = st.x0[2] <= self._rest_z + DOWN_M and np.linalg.norm(st.v0) <= REST_MPS
            if down or late:
                self._release(v, st, p)
                self._enter(v, t, RELEASE, "payload on the floor" if down else
                            f"lowering took over {self.s.timeout_s:g} s")
        elif phase == RELEASE:
            d = self._get(v, "disarmed")
            d[p[:, 2] <= self.floor_z + DOWN_M] = 1.0
            v[self._slices["disarmed"]] = d
            if d.min() > 0.5 or late:
                v[self._slices["disarmed"]] = 1.0
                self._enter(v, t, LANDED, "every quad down: disarmed" if not late else
                            f"descent took over {self.s.timeout_s:g} s: disarmed")
        v[self._slices["p_prev"]] = p.ravel()
        discrete_state.get_mutable_vector().SetFromVector(v)

    def _climb(self, v, st, p):
        """Paths from where the quads are to just past their hover slots; motors armed."""
        slot = st.x0 + self._slot @ st.R0.T
        dirs = self._cable_dir @ st.R0.T
        v[self._slices["dirs"]] = dirs.ravel()
        v[self._slices["p_from"]] = v[self._slices["p_prev"]] = p.ravel()
        v[self._slices["p_to"]] = (slot + OVERREACH_M * dirs).ravel()
        v[self._slices["disarmed"]] = 0.0

    def _release(self, v, st, p):
        """Paths from where the quads are down to spots on the floor beside the payload."""
        spot = st.x0 + (self._rho + self.s.quad_spacing_m * self._outward) @ st.R0.T
        spot[:, 2] = self.floor_z - BELOW_M
        v[self._slices["p_from"]] = v[self._slices["p_prev"]] = p.ravel()
        v[self._slices["p_to"]] = spot.ravel()
