"""The floor the payload and the quads stand on (kernel.eom_hybrid's contact model).

A compliant floor: each contact point (every quad at its centre of mass, the payload at
each of its attachment points, i.e. its corners or ends) meets a spring-damper sized by
the weight it carries, so every body sinks the same small ``sink_m`` at rest whatever its
mass, critically damped at ``damping_ratio`` 1, with Coulomb friction smoothed below
``slip_speed``. Penetration is ``sink_m`` at rest and about v / sqrt(g / sink_m) while a
body lands at v (3 mm at 1 m/s with the default 0.1 mm).

A body that sinks deeper than ``crash_depth(max_speed)`` has hit the floor faster than
max_speed: the crash rules judge touchdowns by depth, from positions alone.
"""

from dataclasses import dataclass

import numpy as np

from . import kernel


@dataclass
class FloorContact:
    """How the floor holds what rests on it (its height is the simulation's floor_z)."""

    # True: the floor holds bodies up; False: no contact (bodies pass through it).
    enabled: bool = True
    # How far a body sinks into the floor at rest under its own weight, m.
    sink_m: float = 1e-4
    # Damping of the contact relative to critical (1: no bounce), no unit.
    damping_ratio: float = 1.0
    # Coulomb friction coefficient, no unit.
    friction: float = 0.5
    # Below this sliding speed friction fades linearly to zero (no stick-slip chatter), m/s.
    slip_speed: float = 1e-3

    def validate(self, prefix="floor"):
        """Check the fields; errors name them (``prefix.field``). Returns self."""
        for name in ("sink_m", "damping_ratio", "slip_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{prefix}.{name}: must be positive, got "
                                 f"{getattr(self, name)!r}")
        if not self.friction >= 0:
            raise ValueError(f"{prefix}.friction: must be >= 0, got {self.friction!r}")
        return self

    def env(self, z):
        """The kernel's env vector (kernel.ENV_SIZE layout) for a floor at height z (m)."""
        self.validate()
        if not np.isfinite(z):
            raise ValueError(f"floor_z: must be finite, got {z!r}")
        out = np.zeros(kernel.ENV_SIZE)     # still air: the wind's slots stay zero
        out[:6] = [1.0 if self.enabled else 0.0, float(z), self.sink_m, self.damping_ratio,
                   self.friction, self.slip_speed]
        assert len(out) == kernel.ENV_SIZE
        return out

    def crash_depth(self, max_speed, g=9.81):
        """How deep (m) a body sinks when it lands at max_speed (m/s): v / sqrt(g / sink)."""
        return float(max_speed) * np.sqrt(self.sink_m / g) + self.sink_m
