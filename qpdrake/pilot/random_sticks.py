"""A pilot who slams the sticks: the adversary the envelope is judged against.

Holds of random length, each axis (roll, pitch, yaw, throttle) at full deflection one way
or the other, or centred, drawn from a seed (the same on every machine), mapped through the
default stick profile as a gamepad's sticks are (pilot/sticks.py): ``pilot.kind:
random_sticks`` flies them, and the ``any_pilot`` sweep (diagrams/sweeps.yaml) flies
hundreds of seeds.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from .sticks import StickProfile, Sticks, sticks_to_command

# The stick sample period, s (a gamepad is read every frame).
SAMPLE_S = 0.01


@dataclass
class RandomSticks:
    """The random pilot's sequence (pilot.kind: random_sticks)."""

    # Which sequence, drawn with numpy's default_rng(seed).
    seed: int = 0
    # How long the pilot flies, s (on the pilot's clock: from PAC/CAC's engagement when the
    # flight takes off from the floor).
    duration_s: float = 20.0
    # Each hold lasts a time drawn uniformly in [shortest, longest], s.
    hold_s: list[float] = field(default_factory=lambda: [0.2, 2.0])
    # The chance that an axis is held at full deflection in a hold (half each way); it is
    # centred otherwise.
    full_share: float = 0.7

    def validate(self, where="pilot.random_sticks"):
        """Raise ValueError naming the field when a value is out of range; returns self."""
        if not (isinstance(self.duration_s, (int, float)) and self.duration_s > 0):
            raise ValueError(f"{where}.duration_s: must be positive, got {self.duration_s!r}")
        if not (len(self.hold_s) == 2 and 0 < self.hold_s[0] <= self.hold_s[1]):
            raise ValueError(f"{where}.hold_s: expected [shortest, longest] with "
                             f"0 < shortest <= longest, got {self.hold_s!r}")
        if not 0 <= self.full_share <= 1:
            raise ValueError(f"{where}.full_share: must be in [0, 1], got {self.full_share!r}")
        return self

    def sticks(self):
        """(times (k,), sticks (k, 4): roll, pitch, yaw, throttle in [-1, 1]) at SAMPLE_S."""
        rng = np.random.default_rng(self.seed)
        times = np.arange(0.0, self.duration_s, SAMPLE_S)
        values = np.zeros((len(times), 4))
        t, k = 0.0, 0
        while k < len(times):
            hold = rng.uniform(*self.hold_s)
            full = rng.uniform(size=4) < self.full_share
            side = np.where(rng.uniform(size=4) < 0.5, -1.0, 1.0)
            end = np.searchsorted(times, t + hold)
            values[k:end] = np.where(full, side, 0.0)
            t, k = t + hold, max(end, k + 1)
        return times, values

    def commands(self, hover_thrust, profile=None):
        """(times, commands (k, 4): roll, pitch, yaw (rad), thrust (N)) of the leader, the
        sticks mapped by ``profile`` (default StickProfile) with ``hover_thrust`` (N)."""
        profile = profile or StickProfile()
        times, sticks = self.sticks()
        out, yaw = np.empty((len(times), 4)), 0.0
        for k, (roll, pitch, yaw_stick, throttle) in enumerate(sticks):
            out[k] = sticks_to_command(Sticks(roll=roll, pitch=pitch, yaw=yaw_stick,
                                              throttle=throttle, deadman=True), profile, yaw,
                                       SAMPLE_S, hover_thrust)
            yaw = out[k, 2]
        return times, out

    def trajectory(self, hover_thrust):
        """The commands as a zero-order-hold trajectory (4,), held level at hover after the
        last hold (the pilot lets go)."""
        times, commands = self.commands(hover_thrust)
        level = np.array([[0.0, 0.0, commands[-1, 2], hover_thrust]])
        times = np.concatenate([times, [self.duration_s, self.duration_s + 1e6]])
        commands = np.vstack([commands, level, level])
        return PiecewisePolynomial.ZeroOrderHold(times, commands.T)
