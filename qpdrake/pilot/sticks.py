"""Stick profiles: how a person's gamepad becomes the leader's attitude command.

Mode 2 by default (the RC convention): left stick throttle (up/down) and yaw
(left/right), right stick roll (left/right) and pitch (up/down). Every axis has
an index, an inversion, a deadband and an expo; the profile also sets the largest
roll/pitch angle, the yaw rate and the thrust range. ``hardware/gamepad_mode2.yaml``
is the profile written out; ``load_stick_profile`` reads one (Drake's typed YAML),
and errors name the field.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from ..common.yaml_files import load_typed_file


class StickProfileError(ValueError):
    """A stick profile field is wrong; the message names it."""


@dataclass
class AxisMap:
    """One stick axis."""

    # SDL axis index on the device.
    index: int = 0
    # Flip the sign (SDL's y axes are positive *down*).
    invert: bool = False
    # Fraction of travel around the centre that reads as zero, in [0, 0.5).
    deadband: float = 0.05
    # 0 linear; towards 1 softer around the centre (out = (1 - e) x + e x^3).
    expo: float = 0.3


@dataclass
class StickProfile:
    """A gamepad profile (mode 2 by default)."""

    # Right stick, left/right: roll (right stick right = roll right).
    roll: AxisMap = field(default_factory=lambda: AxisMap(index=3))
    # Right stick, up/down: pitch (stick forward = nose down, fly forward).
    pitch: AxisMap = field(default_factory=lambda: AxisMap(index=4, invert=True))
    # Left stick, left/right: yaw rate (stick right = turn clockwise seen from above).
    yaw: AxisMap = field(default_factory=lambda: AxisMap(index=0))
    # Left stick, up/down: throttle (stick forward = more thrust); centre = hover thrust.
    throttle: AxisMap = field(default_factory=lambda: AxisMap(index=1, invert=True, expo=0.0))
    # Largest roll and pitch command, deg (the drones' firmware clamps at 20).
    max_angle_deg: float = 10.0
    # Yaw rate at full stick, deg/s.
    max_yaw_rate_deg_s: float = 60.0
    # Thrust at full throttle up / down, as a multiple of the leader's hover thrust.
    max_thrust_ratio: float = 1.3
    min_thrust_ratio: float = 0.7
    # Button that must be held to fly (SDL button index); -1: no deadman (not advised).
    deadman_button: int = 5
    # Sink rate while the deadman is released or the device is lost, m/s.
    release_sink_mps: float = 0.2
    # Button that asks for the take-off (control.phases; SDL button index, -1: none).
    takeoff_button: int = 0
    # Button that asks for the landing (SDL button index, -1: none).
    land_button: int = 1

    def validate(self, where="profile"):
        for name in ("roll", "pitch", "yaw", "throttle"):
            a = getattr(self, name)
            if a.index < 0:
                raise StickProfileError(f"{where}.{name}.index: must be >= 0, got {a.index}")
            if not 0 <= a.deadband < 0.5:
                raise StickProfileError(f"{where}.{name}.deadband: must be in [0, 0.5), got "
                                        f"{a.deadband}")
            if not 0 <= a.expo <= 1:
                raise StickProfileError(f"{where}.{name}.expo: must be in [0, 1], got {a.expo}")
        if not 0 < self.max_angle_deg <= 30:
            raise StickProfileError(f"{where}.max_angle_deg: must be in (0, 30], got "
                                    f"{self.max_angle_deg}")
        if not self.max_yaw_rate_deg_s > 0:
            raise StickProfileError(f"{where}.max_yaw_rate_deg_s: must be positive")
        if not 0 < self.min_thrust_ratio < 1 < self.max_thrust_ratio <= 2:
            raise StickProfileError(f"{where}: need 0 < min_thrust_ratio < 1 < max_thrust_ratio "
                                    f"<= 2, got {self.min_thrust_ratio}, {self.max_thrust_ratio}")
        buttons = {"deadman_button": self.deadman_button, "takeoff_button": self.takeoff_button,
                   "land_button": self.land_button}
        for name, b in buttons.items():
            if b < -1:
                raise StickProfileError(f"{where}.{name}: must be a button index >= 0, or -1 "
                                        f"for none, got {b}")
            if b >= 0 and list(buttons.values()).count(b) > 1:
                raise StickProfileError(f"{where}.{name}: button {b} is given to more than one "
                                        "of deadman_button, takeoff_button, land_button")
        if not 0 < self.release_sink_mps <= 1:
            raise StickProfileError(f"{where}.release_sink_mps: must be in (0, 1] m/s")
        return self


def load_stick_profile(path):
    """A checked StickProfile from a YAML file; errors name the file and field."""
    return load_typed_file(StickProfile, path, StickProfileError, "--profile").validate(path)


def shape_axis(raw, axis):
    """Raw SDL value in [-1, 1] -> shaped stick in [-1, 1] (inversion, deadband, expo)."""
    x = float(np.clip(-raw if axis.invert else raw, -1.0, 1.0))
    if not math.isfinite(x) or abs(x) <= axis.deadband:
        return 0.0
    x = math.copysign((abs(x) - axis.deadband) / (1.0 - axis.deadband), x)
    return (1.0 - axis.expo) * x + axis.expo * x ** 3


@dataclass
class Sticks:
    """One shaped reading: each in [-1, 1]; ``deadman`` held; ``connected`` device present;
    ``takeoff`` and ``land`` buttons held."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.0
    deadman: bool = False
    connected: bool = True
    takeoff: bool = False       # the take-off button held
    land: bool = False          # the landing button held


def sticks_to_command(s, profile, yaw_now, dt, hover_thrust):
    """(roll, pitch, yaw, thrust) for the leader from shaped sticks; yaw integrates the rate.

    Throttle maps piecewise linearly: centre = hover, full up = max_thrust_ratio x hover,
    full down = min_thrust_ratio x hover, so a person's hands-off throttle hovers; and it
    is divided by cos(roll) cos(pitch) (tilt compensation, as angle-mode flight
    controllers do), so leaning to fly somewhere does not also sink."""
    a = math.radians(profile.max_angle_deg)
    ratio = 1.0 + s.throttle * ((profile.max_thrust_ratio - 1.0) if s.throttle > 0
                                else (1.0 - profile.min_thrust_ratio))
    yaw = yaw_now - s.yaw * math.radians(profile.max_yaw_rate_deg_s) * dt
    # Drake's RPY in a z-up world with FLU bodies: roll > 0 banks right (thrust towards -y),
    # pitch > 0 dips the nose (thrust towards +x): stick right / forward is positive.
    roll, pitch = s.roll * a, s.pitch * a
    return roll, pitch, yaw, ratio * hover_thrust / (math.cos(roll) * math.cos(pitch))
