"""Envelope protection: limits on what the person (or the pilot model) may ask of the leader.

The leader's command [roll_d, pitch_d, yaw_d (rad), thrust_d (N)] passes through
``Envelope`` on its way to the drones, whoever made it (gamepad, keyboard, pilot model,
a recorded flight). Inside the envelope it passes untouched, bit for bit; outside, it is
limited continuously, so a person pushing against a limit feels it fade rather than hit a
wall (docs/envelope.md gives the limits and the analysis behind them):

- lean: the thrust axis's tilt asked, at most ``max_lean_deg`` and at most the lean of
  ``max_accel_mps2`` (atan(a / g)); the lean vector is scaled, its direction kept;
- lean rate: at most ``max_lean_rate_deg_s`` between two commands (a stick slammed from
  one side to the other is spread over a few frames);
- speed: above ``fade_from`` of ``max_speed_mps`` (the horizontal speed of the whole
  mechanism's centre of mass, from the measured state: the payload's own speed swings with
  its cables, and feeding that swing back to the leader would excite it) the part of the
  lean that would speed it up fades, to nothing at the limit; beyond it the envelope leans
  back, asking ``brake_rate`` times the excess as a deceleration;
- climb and sink: the same on the vertical thrust, against ``max_climb_mps`` and
  ``max_sink_mps``.

The output is fed through (the command of this frame, limited against the last one sent,
kept in discrete state), so protection adds no delay.
"""

import functools
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from ..model import jit
from ..model.hover import hover_equilibrium
from ..model.state import StateLayout
from .phases import FLIGHT

# Which limit acted on a command (the ``active`` output's entries).
LIMITS = ("lean", "lean_rate", "speed", "climb")
# The gravity the limits are stated in (a lean of atan(a / G) gives an acceleration a), m/s^2.
G = 9.81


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
    # Largest horizontal acceleration asked, m/s^2 (caps the lean at atan(a / g)).
    max_accel_mps2: float = 1.5
    # Largest horizontal speed of the payload, m/s.
    max_speed_mps: float = 1.2
    # Largest climb and sink rates of the payload, m/s.
    max_climb_mps: float = 0.6
    max_sink_mps: float = 0.6
    # Where the fading starts, as a fraction of each speed limit, in (0, 1).
    fade_from: float = 0.8
    # Beyond a speed limit, the deceleration asked per m/s of excess, 1/s.
    brake_rate: float = 2.0

    def check(self, where="envelope"):
        """Raise ValueError naming the field when a value is out of range; returns self."""
        for name in ("max_lean_deg", "max_lean_rate_deg_s", "max_accel_mps2", "max_speed_mps",
                     "max_climb_mps", "max_sink_mps", "brake_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{where}.{name}: must be a positive number, got {v!r}")
        if not 0 < self.max_lean_deg < 45:
            raise ValueError(f"{where}.max_lean_deg: must be in (0, 45) deg, got "
                             f"{self.max_lean_deg!r}")
        if not 0 < self.fade_from < 1:
            raise ValueError(f"{where}.fade_from: must be in (0, 1), got {self.fade_from!r}")
        return self

    def lean_limit(self, g=G):
        """The lean actually allowed, rad: the smaller of max_lean_deg and atan(a_max / g)."""
        return min(math.radians(self.max_lean_deg), math.atan(self.max_accel_mps2 / g))


def _fade(speed, limit, fade_from):
    """1 below fade_from x limit, falling linearly to 0 at the limit, 0 beyond."""
    start = fade_from * limit
    if speed <= start:
        return 1.0
    return max(0.0, (limit - speed) / (limit - start))


# limit_kernel's limits vector: envelope_limits(settings, dt) packs it.
_SPEED, _FADE, _BRAKE, _LEAN, _LEAN_STEP, _CLIMB, _SINK = range(7)


def envelope_limits(settings, dt, g=G):
    """The settings as limit_kernel reads them: [max speed (m/s), fade_from, brake_rate
    (1/s), lean allowed (rad), lean step allowed per command (rad), max climb, max sink
    (m/s)]; dt (s) the command period."""
    return np.array([settings.max_speed_mps, settings.fade_from, settings.brake_rate,
                     settings.lean_limit(g), math.radians(settings.max_lean_rate_deg_s) * dt,
                     settings.max_climb_mps, settings.max_sink_mps])


def limit_command(cmd, previous, v, settings, hover_thrust, dt, g=G):
    """(limited [roll, pitch, yaw, thrust], which LIMITS acted (4 floats, 0 or 1)) for the
    leader's command ``cmd`` given the last command sent ``previous`` (None: none yet) and
    the mechanism's centre-of-mass velocity v (m/s, world); hover_thrust (N) the leader's,
    dt (s) the command period. A command inside every limit comes back as the same floats.
    limit_kernel in plain Python: the Envelope runs the same source compiled."""
    out = np.empty(8)
    limit_kernel(np.asarray(cmd, float), np.zeros(4) if previous is None else
                 np.asarray(previous, float), previous is not None, np.asarray(v, float),
                 envelope_limits(settings, dt, g), float(hover_thrust), g, out)
    return tuple(float(c) for c in out[:4]), [float(a) for a in out[4:]]


def limit_kernel(cmd, previous, has_previous, v, lim, hover_thrust, g, out):
    """out[0:4] = the command ``cmd`` limited (limit_command), out[4:8] = which LIMITS acted;
    lim from envelope_limits. A scalar loop, compiled for the Envelope (it runs every frame)."""
    roll, pitch, yaw, thrust = cmd[0], cmd[1], cmd[2], cmd[3]
    a_lean, a_rate, a_speed, a_climb = 0.0, 0.0, 0.0, 0.0
    new_roll, new_pitch, new_thrust = roll, pitch, thrust
    # Speed: the horizontal acceleration asked, in the command's yaw frame, is about
    # g (pitch, -roll); its part along the payload's motion fades near the limit.
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = c * v[0] + s * v[1], -s * v[0] + c * v[1]
    speed = math.hypot(vx, vy)
    limit, fade_from = lim[_SPEED], lim[_FADE]
    if speed > fade_from * limit:
        ux, uy = vx / speed, vy / speed
        ax, ay = g * pitch, -g * roll
        along = ax * ux + ay * uy
        target = along * _fade(speed, limit, fade_from) if along > 0 else along
        if speed > limit:
            target -= lim[_BRAKE] * (speed - limit)
        if target != along:
            ax, ay = ax + (target - along) * ux, ay + (target - along) * uy
            new_roll, new_pitch = -ay / g, ax / g
            a_speed = 1.0
    # Lean: scaled, direction kept.
    lean = math.hypot(new_roll, new_pitch)
    most = lim[_LEAN]
    if lean > most:
        new_roll, new_pitch = new_roll * most / lean, new_pitch * most / lean
        a_lean = 1.0
    # Lean rate against the last command sent.
    if has_previous:
        dr, dp = new_roll - previous[0], new_pitch - previous[1]
        step = math.hypot(dr, dp)
        most = lim[_LEAN_STEP]
        if step > most:
            new_roll, new_pitch = previous[0] + dr * most / step, previous[1] + dp * most / step
            a_rate = 1.0
    # Climb and sink: the vertical thrust above (below) hover fades near the limits.
    tilt = math.cos(roll) * math.cos(pitch)
    excess = thrust * tilt - hover_thrust
    vz = v[2]
    climb, sink = lim[_CLIMB], lim[_SINK]
    target = excess
    if vz > fade_from * climb:
        if excess > 0:
            target = excess * _fade(vz, climb, fade_from)
        if vz > climb:
            target -= hover_thrust / g * lim[_BRAKE] * (vz - climb)
    elif -vz > fade_from * sink:
        if excess < 0:
            target = excess * _fade(-vz, sink, fade_from)
        if -vz > sink:
            target += hover_thrust / g * lim[_BRAKE] * (-vz - sink)
    if target != excess:
        new_thrust = thrust + (target - excess) / tilt
        a_climb = 1.0
    out[4], out[5], out[6], out[7] = a_lean, a_rate, a_speed, a_climb
    if a_lean + a_rate + a_speed + a_climb == 0.0:
        out[0], out[1], out[2], out[3] = roll, pitch, yaw, thrust
    else:
        out[0], out[1], out[2], out[3] = new_roll, new_pitch, yaw, new_thrust


def com_velocity(x, n, m0, quad_mass, m_l, m_rho, out):
    """out (3) = the centre of mass's velocity (m/s, world) of the mechanism in state x
    (StateLayout with quad attitudes): its momentum over its mass, with sum m_i x_i' =
    M_q v0 + R0 (Omega0 x sum m_i rho_i) - sum m_i l_i omega_i x q_i (as
    dynamics.quad_velocities, summed). m_l (n): m_i l_i; m_rho (3): sum m_i rho_i. A scalar
    loop, compiled (it runs every frame)."""
    iq0, iv0 = 3 + 3 * n, 7 + 7 * n
    w, a, b, c = x[iq0], x[iq0 + 1], x[iq0 + 2], x[iq0 + 3]
    inv = 1.0 / math.sqrt(w * w + a * a + b * b + c * c)
    w, a, b, c = w * inv, a * inv, b * inv, c * inv
    Wx, Wy, Wz = x[iv0 + 3], x[iv0 + 4], x[iv0 + 5]
    tx = Wy * m_rho[2] - Wz * m_rho[1]
    ty = Wz * m_rho[0] - Wx * m_rho[2]
    tz = Wx * m_rho[1] - Wy * m_rho[0]
    px = (1 - 2 * (b * b + c * c)) * tx + 2 * (a * b - w * c) * ty + 2 * (a * c + w * b) * tz
    py = 2 * (a * b + w * c) * tx + (1 - 2 * (a * a + c * c)) * ty + 2 * (b * c - w * a) * tz
    pz = 2 * (a * c - w * b) * tx + 2 * (b * c + w * a) * ty + (1 - 2 * (a * a + b * b)) * tz
    total = m0 + quad_mass
    px, py, pz = px + total * x[iv0], py + total * x[iv0 + 1], pz + total * x[iv0 + 2]
    for i in range(n):
        qx, qy, qz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
        k = m_l[i] / math.sqrt(qx * qx + qy * qy + qz * qz)
        j = iv0 + 6 + 3 * i
        ox, oy, oz = x[j], x[j + 1], x[j + 2]
        px -= k * (oy * qz - oz * qy)
        py -= k * (oz * qx - ox * qz)
        pz -= k * (ox * qy - oy * qx)
    out[0], out[1], out[2] = px / total, py / total, pz / total


def envelope_step(x, n, m0, quad_mass, m_l, m_rho, cmd, previous, has_previous, lim,
                  hover_thrust, g, out):
    """limit_kernel on the centre of mass's velocity in state x (com_velocity): the
    Envelope's whole frame in one compiled call; out (8) as limit_kernel's."""
    v = np.empty(3)
    com_velocity(x, n, m0, quad_mass, m_l, m_rho, v)
    limit_kernel(cmd, previous, has_previous, v, lim, hover_thrust, g, out)


@functools.cache
def _compiled():
    """(com_velocity, envelope_step) compiled by numba (first call: compile, or load the
    disk cache)."""
    return (jit.compiled(com_velocity, signature=jit.signature("void", "ro i8 f8 f8 ro ro rw")),
            jit.compiled(envelope_step, helpers=(com_velocity, limit_kernel, _fade),
                         signature=jit.signature("void", "ro i8 f8 f8 ro ro ro ro b1 ro f8 f8 rw")))


class Envelope(LeafSystem):
    """The leader's command limited to the envelope (module docstring).

    Input ``commands`` (4): [roll_d, pitch_d, yaw_d (rad), thrust_d (N)] from the pilot;
    input ``measured_state`` (plant layout, quad attitudes): the centre of mass's velocity
    is read from it.
    Optional input ``phase`` (1, control.phases): outside the flight phase FlightPhases flies
    the leader itself and the pilot's command goes nowhere, so it passes unlimited and
    nothing is reported acting. Output ``commands`` (4): the same, limited; output
    ``active`` (4, LIMITS order): 1 where that limit acted on the last command sent, for the
    live readout and the metrics.
    ``period`` (s) and ``offset`` (s): when the drones' link samples the commands, so the
    last command sent is remembered at exactly those instants.
    """

    def __init__(self, params, settings, period, offset=0.0):
        super().__init__()
        self.settings = settings.check()
        self.period = float(period)
        self.hover = float(hover_equilibrium(params, check_thrust_limits=False).thrusts[0])
        self.layout = StateLayout(params.n, quad_attitudes=True)
        layout = self.layout
        p = params.arrays()
        self.n = params.n
        self._com_args = (float(p["m0"]), float(p["m"].sum()),
                          np.ascontiguousarray(p["m"] * p["l"]),
                          np.ascontiguousarray(p["m"] @ p["rho"]))
        self._com, self._step = _compiled()     # compiled or loaded now, never in a frame
        self._lim = envelope_limits(self.settings, self.period, G)
        self._out = np.empty(8)
        self._cmd = self.DeclareVectorInputPort("commands", 4)
        self._state = self.DeclareVectorInputPort("measured_state", layout.size)
        self._phase = self.DeclareVectorInputPort("phase", 1).get_index()
        # What the update remembers, one group (one copy per frame): the last command sent
        # (4), whether one was (1: 0 none yet, 1 since), which limits acted on it (4).
        self._memory = self.DeclareDiscreteState(BasicVector(np.zeros(9)))
        # The link reads the output and the update remembers it at the same instant, from the
        # same context: Drake's cache computes it once for both (it depends on everything).
        self._result = self.DeclareCacheEntry(
            "the memory after this command: [limited command, 1, limits acting]",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(9)),
                          calc=lambda context, value: value.set_value(self._limit(context))))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, float(offset), self._update)
        self.DeclareVectorOutputPort("commands", 4, self._calc_commands)
        self.DeclareVectorOutputPort(
            "active", len(LIMITS), self._calc_active,
            prerequisites_of_calc={self.discrete_state_ticket(self._memory)})

    def velocity(self, x):
        """The centre of mass's velocity (m/s, world, 3) of the mechanism in state x."""
        out = np.empty(3)
        self._com(np.ascontiguousarray(x, float), self.n, *self._com_args, out)
        return out

    def _limit(self, context):
        """The memory after the command in ``context`` is sent (see _memory), a new array."""
        phase = self.EvalVectorInput(context, self._phase)
        cmd = self._cmd.Eval(context)
        out = np.zeros(9)
        out[4] = 1.0
        if phase is not None and round(phase.GetAtIndex(0)) != FLIGHT:
            out[:4] = cmd
            return out
        memory = context.get_discrete_state(self._memory).get_value()
        limited = self._out
        self._step(np.ascontiguousarray(self._state.Eval(context), float), self.n,
                   *self._com_args, np.ascontiguousarray(cmd, float), memory[:4],
                   memory[4] > 0.5, self._lim, self.hover, G, limited)
        out[:4], out[5:] = limited[:4], limited[4:]
        return out

    def _calc_commands(self, context, output):
        output.SetFromVector(self._result.Eval(context)[:4])

    def _calc_active(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._memory).get_value()[5:])

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._memory).SetFromVector(self._result.Eval(context))
