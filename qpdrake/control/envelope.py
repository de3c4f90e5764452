"""Envelope protection: the limits on what the person (or the pilot model) may ask of the
leader hold for every pilot input, by construction.

The leader's command [roll_d, pitch_d, yaw_d (rad), thrust_d (N)] passes through
``Envelope`` on its way to the drones, whoever made it (gamepad, keyboard, pilot model, a
recorded flight). It is a predictive safety filter (a reference governor with a braking
backup, docs/envelope.md): every frame it asks the closed loop's linear model
(design/envelope_model.py) "if this command were sent for one frame and the leader then
braked, would every limit hold over the horizon?", and sends

    v = brake + kappa (pilot - brake),    kappa in [0, 1] the largest for which they do.

kappa = 1 (the command inside the safe set) sends the pilot's own floats, bit for bit.
kappa = 0, the braking command itself, always passes on the model: last frame's check
covered sending the command then and braking from now. The limits:

- lean: the tilt asked, at most ``max_lean_deg`` and the lean of ``max_accel_mps2``
  (atan(a / g)); the lean vector is scaled, its direction kept;
- lean rate: at most ``max_lean_rate_deg_s`` between two commands;
- yaw rate: the leader's heading asked turns at most ``max_yaw_rate_deg_s`` (the model
  takes the leader's heading as given: a leader turning at the gamepad's 60 deg/s leans
  its push round with it and spun the triangle to 48 deg/s where the model said 31);
- speed: the horizontal speed of the whole mechanism's centre of mass at most
  ``max_speed_mps`` (a 16-gon inside the circle);
- climb and sink: its vertical speed within ``max_climb_mps`` and ``max_sink_mps``;
- floor: the payload's centre and its attachment points at least ``floor_clearance_m``
  above the floor (or, below that, never lower than they are);
- geofence: the payload and every quad inside ``geofence_x_m``, ``geofence_y_m`` and
  under ``ceiling_m`` (the lab's volume);
- spacing: every two quads at least ``spacing_margin_m`` more apart than their rotor
  discs reach, measured along the line between them now (never more than their
  distance): braking hard, a follower swings on towards the leader;
- payload rate: the payload's angular velocity at most ``max_payload_rate_deg_s`` about
  each of its axes it can turn (or, beyond that, never faster than braking from now would
  turn it). This one keeps the
  flight where the linear model the others are predicted on holds
  (design/envelope_model.py says what broke without it).

The speeds are those of the centre of mass: the payload's own velocity swings with its
cables, and feeding that swing back to the leader excites it.
"""


import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from ..model.state import StateLayout
from .envelope_filter import (_LEAN, G, LIMITS, NO_FLOOR, _compiled_protect, _model_args,
                              out_size, pack_limits)
from .phases import FLIGHT

__all__ = ["LIMITS", "EnvelopeSettings", "EnvelopeModel", "Envelope"]



@dataclass
class EnvelopeSettings:
    """Limits on the leader's commands (docs/envelope.md); inside them commands pass as they
    are."""

    # False: no protection, the pilot's commands reach the leader as they are.
    enabled: bool = True
    # Largest lean (tilt of the thrust axis) the leader is asked for, deg.
    max_lean_deg: float = 8.0
    # Fastest change of the lean asked between commands, deg/s.
    max_lean_rate_deg_s: float = 300.0
    # Fastest turn of the leader's heading asked, deg/s.
    max_yaw_rate_deg_s: float = 20.0
    # Largest horizontal acceleration asked, m/s^2 (caps the lean at atan(a / g)).
    max_accel_mps2: float = 1.5
    # Largest horizontal speed of the mechanism's centre of mass, m/s.
    max_speed_mps: float = 1.2
    # Largest climb and sink rates of the mechanism's centre of mass, m/s.
    max_climb_mps: float = 0.6
    max_sink_mps: float = 0.6
    # How high above the floor (simulation.floor_z) the payload's centre and attachment
    # points stay, m.
    floor_clearance_m: float = 0.2
    # The lab's volume the payload and every quad stay in: x and y ranges (m, world) and
    # the ceiling (m).
    geofence_x_m: list[float] = field(default_factory=lambda: [-4.0, 4.0])
    geofence_y_m: list[float] = field(default_factory=lambda: [-4.0, 4.0])
    ceiling_m: float = 3.0
    # How much farther apart than their rotor discs reach every two quads stay, m.
    spacing_margin_m: float = 0.05
    # Fastest the payload may turn about each of its own axes, deg/s (where the linear
    # prediction holds; docs/envelope.md).
    max_payload_rate_deg_s: float = 45.0
    # The braking backup leans the leader back by brake_rate x its own speed / g, 1/s (at the
    # speed limit that is 8.4 deg, inside the lean limit; design/envelope_model.py).
    brake_rate: float = 1.2
    # How far ahead the check looks, s (braking from the speed limit takes 3 to 3.5 s to
    # take out 95 % of it).
    horizon_s: float = 4.0
    # The speeds the prediction plans for are this fraction below the limits above: the
    # linear model errs at the envelope's edge (the rod at full stick overshot the plan by
    # 11 % with none, docs/envelope.md).
    model_margin: float = 0.15
    # The positions the prediction plans for (floor, geofence, ceiling) stay this much
    # inside the limits above, m: the linear model's error in where the payload and the
    # quads go, measured over the any_pilot sweep (docs/envelope.md).
    model_margin_m: float = 0.15

    def validate(self, where="envelope"):
        """Raise ValueError naming the field when a value is out of range; returns self."""
        for name in ("max_lean_deg", "max_lean_rate_deg_s", "max_yaw_rate_deg_s",
                     "max_accel_mps2", "max_speed_mps",
                     "max_climb_mps", "max_sink_mps", "brake_rate", "horizon_s",
                     "floor_clearance_m", "ceiling_m", "spacing_margin_m",
                     "max_payload_rate_deg_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{where}.{name}: must be a positive number, got {v!r}")
        if not 0 < self.max_lean_deg < 45:
            raise ValueError(f"{where}.max_lean_deg: must be in (0, 45) deg, got "
                             f"{self.max_lean_deg!r}")
        if not (isinstance(self.model_margin_m, (int, float))
                and 0 <= self.model_margin_m < 1.0):
            raise ValueError(f"{where}.model_margin_m: must be in [0, 1) m, got "
                             f"{self.model_margin_m!r}")
        if not 0 <= self.model_margin < 0.5:
            raise ValueError(f"{where}.model_margin: must be in [0, 0.5), got "
                             f"{self.model_margin!r}")
        for name in ("geofence_x_m", "geofence_y_m"):
            v = getattr(self, name)
            if not (len(v) == 2 and all(math.isfinite(float(a)) for a in v) and v[0] < v[1]):
                raise ValueError(f"{where}.{name}: expected [lowest, highest] in m, got {v!r}")
        return self

    def lean_limit(self, g=G):
        """The lean actually allowed, rad: the smaller of max_lean_deg and atan(a_max / g)."""
        return min(math.radians(self.max_lean_deg), math.atan(self.max_accel_mps2 / g))


@dataclass
class EnvelopeModel:
    """The closed loop's answer to the leader's command, as the envelope reads it
    (design.envelope_model makes it; every array there is documented)."""

    period: float            # the command period it was sampled at, s
    frames: np.ndarray       # (K,) the predicted frame numbers
    x_hover: np.ndarray      # the plant state it was linearized at (plant layout)
    S: np.ndarray            # (nz, plant size): plant state deviation -> reduced state
    C: np.ndarray            # (m, nz): reduced state -> outputs (deviation)
    P: np.ndarray            # (K, m, nz): outputs after each predicted frame, per state
    Q: np.ndarray            # (K, m, 3): ... per first command's deviation from braking
    y_hover: np.ndarray      # (m,) the outputs at hover
    brake: np.ndarray        # (3, nz): the braking command's deviation, per state
    pairs: np.ndarray        # (p, 2): every two quads (i, j)
    apart: np.ndarray        # (p, 3): the unit vector from quad j to quad i at hover
    reach: np.ndarray        # (p,): how far their rotor discs reach together, m
    hover_thrust: float      # the leader's hover thrust, N
    n: int                   # quads
    braking_radius: float    # spectral radius of the loop braking, per frame (< 1)
    rate_axes: np.ndarray    # (3,) 1 for each payload body axis the leader's command turns




class Envelope(LeafSystem):
    """The leader's command limited to the envelope (module docstring).

    Input ``commands`` (4): [roll_d, pitch_d, yaw_d (rad), thrust_d (N)] from the pilot;
    input ``measured_state`` (plant layout, quad attitudes): the state the prediction
    starts from. Optional input ``phase`` (1, control.phases): outside the flight phase
    FlightPhases flies the leader itself and the pilot's command goes nowhere, so it passes
    unlimited and nothing is reported acting. Output ``commands`` (4): the same, limited;
    output ``active`` (len(LIMITS), LIMITS order): 1 where that limit acted on the last
    command sent, for the live readout and the metrics.
    ``model``: the EnvelopeModel of the designed loop (design.envelope_model); ``period``
    (s) and ``offset`` (s): when the drones' link samples the commands, so the last
    command sent is remembered at exactly those instants; ``floor_z`` (m): the floor.
    """

    def __init__(self, params, settings, period, model, offset=0.0, floor_z=0.0):
        super().__init__()
        self.settings = settings.validate()
        self.period = float(period)
        self.model = model
        self.floor_z = float(floor_z)
        self.layout = StateLayout(params.n, quad_attitudes=True)
        layout = self.layout
        self.n = params.n
        self._protect = _compiled_protect()     # compiled or loaded now, never in a frame
        self._model_args = _model_args(model)
        self._lim = pack_limits(self.settings, model, self.floor_z, self.period)
        self._seen, self._sent = np.empty(layout.size), np.empty(out_size(params.n))
        self._cmd = self.DeclareVectorInputPort("commands", 4)
        self._state = self.DeclareVectorInputPort("measured_state", layout.size)
        self._phase = self.DeclareVectorInputPort("phase", 1).get_index()
        size = 4 + 1 + len(LIMITS) + params.n + 1
        # What the update remembers, one group (one copy per frame): the last command sent
        # (4), whether one was (1: 0 none yet, 1 since), which limits acted on it (one per
        # LIMITS), the payload's and each attachment's floor reference (n + 1, m; NO_FLOOR
        # outside the flight phase).
        self._flags = slice(5, 5 + len(LIMITS))
        self._refs = slice(5 + len(LIMITS), size)
        initial = np.zeros(size)
        initial[self._refs] = NO_FLOOR
        self._memory = self.DeclareDiscreteState(BasicVector(initial))
        # The link reads the output and the update remembers it at the same instant, from the
        # same context: Drake's cache computes it once for both (it depends on everything).
        self._result = self.DeclareCacheEntry(
            "the memory after this command: [limited command, 1, limits acting]",
            ValueProducer(allocate=lambda: AbstractValue.Make(initial.copy()),
                          calc=lambda context, value: value.set_value(self._limit(context))))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, float(offset), self._update)
        self.DeclareVectorOutputPort("commands", 4, self._calc_commands)
        self.DeclareVectorOutputPort(
            "active", len(LIMITS), self._calc_active,
            prerequisites_of_calc={self.discrete_state_ticket(self._memory)})

    def _limit(self, context):
        """The memory after the command in ``context`` is sent (see _memory), a new array."""
        phase = self.EvalVectorInput(context, self._phase)
        cmd = self._cmd.Eval(context)
        out = np.zeros(self._refs.stop)
        out[4] = 1.0
        if phase is not None and round(phase.GetAtIndex(0)) != FLIGHT:
            # FlightPhases flies the leader itself and the pilot's command goes nowhere, but
            # it is the one the flight phase's first frame may send (the phase and this
            # update change at the same instant): its lean is held to the limit here too.
            out[:4] = cmd
            lean, most = math.hypot(cmd[0], cmd[1]), self._lim[_LEAN]
            if lean > most:
                out[0], out[1] = cmd[0] * most / lean, cmd[1] * most / lean
            out[self._refs] = NO_FLOOR
            return out
        memory = context.get_discrete_state(self._memory).get_value()
        sent = self._sent
        self._protect(np.ascontiguousarray(cmd, float),
                      np.ascontiguousarray(self._state.Eval(context), float), memory[:4],
                      memory[4] > 0.5, np.ascontiguousarray(memory[self._refs]), self.n,
                      *self._model_args, self._lim, self._seen, sent)
        out[:4], out[5:] = sent[:4], sent[4:]
        return out

    def _calc_commands(self, context, output):
        output.SetFromVector(self._result.Eval(context)[:4])

    def _calc_active(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._memory).get_value()[self._flags])

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._memory).SetFromVector(self._result.Eval(context))
