"""Calibration excitation: small, scripted inputs added to one drone's commands.

``qpdrake calibrate --step S --drone i`` flies a scenario in hover and adds, to drone i's
command after every controller (and after take-off and landing), what identification needs
(docs/identification.md):

- ``attitude``: roll, then pitch doublets of three widths (0.15, 0.3, 0.6 s a side), so
  the fit sees the onboard loop's rise, overshoot and delay; and the lean's sideways push,
  which measures the thrust map (the cable cannot pull across itself);
- ``yaw``: steps of the yaw set-point, left, right and back;
- ``thrust``: steps of the thrust, up and down by a share of the drone's hover thrust;
- ``hover``: nothing added; the leader holds several heights (the calibrate command's
  waypoints), and the hover thrusts weigh the payload.

The inputs start ``start_s`` after PAC/CAC engage (the pilot clock) and stay within the
envelope's lean (``validate``); with no phases the clock is the flight's time.
"""

from dataclasses import dataclass

import numpy as np

from pydrake.systems.framework import LeafSystem

# The steps calibrate can fly.
STEPS = ("none", "hover", "thrust", "attitude", "yaw")
# Doublet half-widths, s: three, so the fit sees both the fast and the slow part of the loop.
_WIDTHS_S = (0.15, 0.3, 0.6)
# Rest after each doublet or step, s: the loop settles before the next.
_REST_S = 2.0
# Yaw and thrust: +A, 0, -A, 0 held this long each, twice.
_HOLD_S = 1.5


@dataclass
class ExcitationSettings:
    """What the calibration flight adds to one drone's commands (module docstring)."""

    # "none" (off), "hover", "thrust", "attitude" or "yaw".
    step: str = "none"
    # The drone it is added to (0: the leader).
    drone: int = 0
    # Pilot-clock time the first input starts at, s (after the climb to the target).
    start_s: float = 6.0
    # Doublet amplitude on roll and pitch, deg (at most half the envelope's lean).
    lean_deg: float = 2.5
    # Yaw step amplitude, deg.
    yaw_deg: float = 10.0
    # Thrust step amplitude, as a share of the drone's hover thrust.
    thrust_share: float = 0.05

    def validate(self, n, max_lean_deg, where="excitation"):
        """Raise ValueError naming the field when a value is out of range; n: quads;
        max_lean_deg: the envelope's lean limit."""
        if self.step not in STEPS:
            raise ValueError(f"{where}.step: expected one of {', '.join(STEPS)}, got "
                             f"{self.step!r}")
        if not (isinstance(self.drone, int) and 0 <= self.drone < n):
            raise ValueError(f"{where}.drone: expected a drone index in [0, {n - 1}], got "
                             f"{self.drone!r}")
        if not (np.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"{where}.start_s: must be >= 0 s, got {self.start_s!r}")
        if not 0 < self.lean_deg <= 0.5 * max_lean_deg:
            raise ValueError(f"{where}.lean_deg: must be in (0, {0.5 * max_lean_deg:g}] deg (half "
                             f"the envelope's max_lean_deg), got {self.lean_deg!r}")
        if not 0 < self.yaw_deg <= 30:
            raise ValueError(f"{where}.yaw_deg: must be in (0, 30] deg, got {self.yaw_deg!r}")
        if not 0 < self.thrust_share <= 0.15:
            raise ValueError(f"{where}.thrust_share: must be in (0, 0.15], got "
                             f"{self.thrust_share!r}")
        return self

    def duration_s(self):
        """How long the inputs last from ``start_s``, s."""
        if self.step == "attitude":
            return 2 * sum(2 * w + _REST_S for w in _WIDTHS_S)
        if self.step in ("yaw", "thrust"):
            return 8 * _HOLD_S
        return 0.0

    def offset(self, tau, hover_thrust):
        """The added [roll, pitch, yaw (rad), thrust (N)] at ``tau`` s after the start."""
        out = np.zeros(4)
        if tau < 0 or tau >= self.duration_s():
            return out
        if self.step == "attitude":
            per_axis = sum(2 * w + _REST_S for w in _WIDTHS_S)
            axis, tau = divmod(tau, per_axis)
            for w in _WIDTHS_S:
                if tau < 2 * w:
                    out[int(axis)] = np.radians(self.lean_deg) * (1.0 if tau < w else -1.0)
                    break
                tau -= 2 * w + _REST_S
                if tau < 0:
                    break
        elif self.step in ("yaw", "thrust"):
            sign = (1.0, 0.0, -1.0, 0.0)[int(tau // _HOLD_S) % 4]
            if self.step == "yaw":
                out[2] = sign * np.radians(self.yaw_deg)
            else:
                out[3] = sign * self.thrust_share * hover_thrust
        return out


class Excitation(LeafSystem):
    """Adds the calibration inputs to drone ``settings.drone``'s command.

    Input ``commands`` (4n: per quad roll, pitch, yaw (rad), thrust (N)), input
    ``pilot_clock`` (1, s since PAC/CAC engaged; the flight's time when there are no
    phases: leave it unconnected); output ``commands`` (4n), the same plus the inputs."""

    def __init__(self, settings, n, hover_thrusts, clocked):
        """settings: ExcitationSettings; n: quads; hover_thrusts (n, N); clocked: whether
        the ``pilot_clock`` input is connected (phases on)."""
        super().__init__()
        self.s, self.n, self._clocked = settings, n, clocked
        self._hover = float(hover_thrusts[settings.drone])
        self._in = self.DeclareVectorInputPort("commands", 4 * n)
        self._clock = self.DeclareVectorInputPort("pilot_clock", 1)
        self.DeclareVectorOutputPort("commands", 4 * n, self._calc)

    def _calc(self, context, output):
        u = np.array(self._in.Eval(context), float)
        clock = float(self._clock.Eval(context)[0]) if self._clocked else context.get_time()
        i = self.s.drone
        u[4 * i:4 * i + 4] += self.s.offset(clock - self.s.start_s, self._hover)
        output.SetFromVector(u)
