"""The wind: one air velocity field, steady plus seeded gusts, the same at every body.

The kernel's drag (kernel._drag, params.AirDrag) acts on each body's velocity relative to
the air, so the wind enters the equations of motion only through kernel's env vector
(env[6:9]). A flight is a few metres across and gusts are metres to tens of metres long,
so the field is taken as uniform in space and varying in time.

Gusts are a sum of sinusoids per world axis, frequencies and phases drawn from the seed,
amplitudes shaped like a first-order (Dryden-like) spectrum with corner
``gust_bandwidth_hz``, scaled so each axis has the asked standard deviation. A pure
function of time: every engine (Drake's integrator, the compiled stepper, hwsim) and every
machine sees the same wind at the same instant.
"""

from dataclasses import dataclass, field

import numpy as np

# Sinusoids per axis: enough for a gust record that does not look periodic over minutes.
_TONES = 24
# Length of WindField.vector(): [still (1 or 0), mean (3), freq, phase, amp (3 x _TONES each)].
VECTOR_SIZE = 4 + 9 * _TONES


@dataclass
class WindSettings:
    """The air's velocity over the flight: steady plus gusts (all zero: still air)."""

    # Steady wind velocity, world frame, m/s.
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Gusts' standard deviation along world x, y, z, m/s (0: steady wind only).
    gust_std: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Corner frequency of the gusts' spectrum, Hz: most of their power lies below it.
    gust_bandwidth_hz: float = 0.5
    # Seed of the gusts: the same seed gives the same gusts on every machine.
    seed: int = 0

    def validate(self, where="wind"):
        """Raise ValueError naming the field when a value is out of range; returns self."""
        for name in ("velocity", "gust_std"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{where}.{name}: expected 3 finite numbers (m/s), got "
                                 f"{getattr(self, name)!r}")
        if np.any(np.asarray(self.gust_std, float) < 0):
            raise ValueError(f"{where}.gust_std: must be >= 0 m/s, got {self.gust_std!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"{where}.seed: must be a non-negative integer, got {self.seed!r}")
        if not (np.isfinite(self.gust_bandwidth_hz) and self.gust_bandwidth_hz > 0):
            raise ValueError(f"{where}.gust_bandwidth_hz: must be positive, got "
                             f"{self.gust_bandwidth_hz!r}")
        return self

    def is_still(self):
        """True when there is no wind at all."""
        return not (np.any(self.velocity) or np.any(self.gust_std))

    def field(self):
        """The WindField these settings describe."""
        return WindField(self.validate())


class WindField:
    """velocity(t): the air's velocity (m/s, world, 3) at time t (s)."""

    def __init__(self, settings):
        mean = np.asarray(settings.velocity, float)
        std = np.asarray(settings.gust_std, float)
        rng = np.random.default_rng([int(settings.seed), 7])
        fc = float(settings.gust_bandwidth_hz)
        # Frequencies up to 4 corners, weighted by the spectrum 1 / (1 + (f/fc)^2).
        freq = 2 * np.pi * rng.uniform(0.02 * fc, 4.0 * fc, size=(3, _TONES))
        phase = rng.uniform(0, 2 * np.pi, size=(3, _TONES))
        weight = 1.0 / (1.0 + (freq / (2 * np.pi * fc)) ** 2)
        # A sinusoid of amplitude a has variance a^2 / 2.
        amp = np.sqrt(weight)
        amp *= (std / np.sqrt(0.5 * np.sum(amp**2, axis=1)))[:, None]
        still = not (np.any(mean) or np.any(std))
        self._vector = np.concatenate([[1.0 if still else 0.0], mean, freq.ravel(),
                                       phase.ravel(), amp.ravel()])

    def vector(self):
        """The field as one vector (VECTOR_SIZE): what a system keeps as a numeric
        parameter, so a built flight flies another wind by setting its Context."""
        return self._vector.copy()

    def velocity(self, t):
        """The wind (m/s, world, shape (3,)) at time t (s)."""
        return velocity_at(self._vector, t)


def velocity_at(vector, t):
    """The wind (m/s, world, shape (3,)) at time t (s) of the field whose vector() is
    ``vector``: the one formula, read off views of it (a system's numeric parameter)."""
    if vector[0]:
        return np.zeros(3)
    k = 3 * _TONES
    freq, phase, amp = (vector[4 + j * k:4 + (j + 1) * k].reshape(3, _TONES) for j in range(3))
    return vector[1:4] + np.sum(amp * np.sin(freq * float(t) + phase), axis=1)


def Wind(settings):
    """A Drake source system: output ``wind_velocity`` (3, m/s, world) = the WindField of
    ``settings`` (WindSettings) at the context's time; feeds PayloadQuadsPlant's
    ``wind_velocity`` input (built with wind_input=True)."""
    from pydrake.systems.framework import BasicVector, LeafSystem, NumericParameterIndex

    class _Wind(LeafSystem):
        """The air's velocity over time (model/wind.py)."""

        def __init__(self):
            super().__init__()
            self.settings = settings
            # The field (WindField.vector), a numeric parameter SetWind changes.
            self._field = self.DeclareNumericParameter(BasicVector(settings.field().vector()))
            # The wind, m/s, world, at the context's time.
            self.DeclareVectorOutputPort(
                "wind_velocity", 3, self._calc, prerequisites_of_calc={
                    self.time_ticket(),
                    self.numeric_parameter_ticket(NumericParameterIndex(self._field))})

        def SetWind(self, context, wind_settings):
            """Blow ``wind_settings`` (WindSettings) in ``context``."""
            context.get_mutable_numeric_parameter(self._field).SetFromVector(
                wind_settings.field().vector())

        def _calc(self, context, out):
            out.SetFromVector(velocity_at(context.get_numeric_parameter(self._field).get_value(),
                                          context.get_time()))

    return _Wind()
