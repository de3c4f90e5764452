"""What calibration flights measured, laid over a preset's numbers (``system.calibration``).

``qpdrake identify`` fits these from a lab's own flight logs and writes them as a scenario
patch; the model (and so the gain design, the ground's thrust map and the simulated
vehicles) then uses the measured numbers instead of the preset's estimates. An empty field
keeps the preset's number, so the default section changes nothing.
"""

import copy
from dataclasses import dataclass, field
import typing

import numpy as np

from .params import ParameterError


@dataclass
class SystemCalibration:
    """Measured numbers that replace a preset's (each empty: the preset's)."""

    # The payload's mass, kg (null: the preset's). Its inertia scales with it.
    payload_mass: typing.Optional[float] = None
    # Each cable's length, m (n numbers, quad order; empty: system.cable_length).
    cable_lengths: list[float] = field(default_factory=list)
    # Each quad's thrust_scale: its motors' thrust per newton its thrust map promises
    # (n numbers; empty: 1, the map is right).
    thrust_scales: list[float] = field(default_factory=list)
    # Each quad's onboard PID gains (kp, ki, kd together) as multiples of the preset's, per
    # axis roll, pitch, yaw (n rows of 3; empty: 1).
    pid_gain_scales: list[list[float]] = field(default_factory=list)

    def is_empty(self):
        """True when nothing is measured (the preset flies as it is)."""
        return (self.payload_mass is None and not self.cable_lengths and not self.thrust_scales
                and not self.pid_gain_scales)

    def validate(self, n, where="system.calibration"):
        """Raise ParameterError naming the field for a value out of range or a list that
        does not have one entry per quad."""
        if self.payload_mass is not None and not (np.isfinite(self.payload_mass)
                                                  and self.payload_mass > 0):
            raise ParameterError(f"{where}.payload_mass: must be a positive mass in kg, got "
                                 f"{self.payload_mass!r}")
        for name in ("cable_lengths", "thrust_scales"):
            values = getattr(self, name)
            if values and len(values) != n:
                raise ParameterError(f"{where}.{name}: expected {n} numbers (one per quad), "
                                     f"got {len(values)}")
            for i, v in enumerate(values):
                if not (np.isfinite(v) and v > 0):
                    raise ParameterError(f"{where}.{name}[{i}]: must be positive, got {v!r}")
        rows = self.pid_gain_scales
        if rows and len(rows) != n:
            raise ParameterError(f"{where}.pid_gain_scales: expected {n} rows (one per quad), "
                                 f"got {len(rows)}")
        for i, row in enumerate(rows):
            if len(row) != 3 or not all(np.isfinite(v) and v > 0 for v in row):
                raise ParameterError(f"{where}.pid_gain_scales[{i}]: expected 3 positive "
                                     f"numbers (roll, pitch, yaw), got {row!r}")
        return self

    def apply(self, params):
        """A copy of ``params`` (SystemParams) with the measured numbers in it."""
        self.validate(params.n)
        if self.is_empty():
            return params
        p = copy.deepcopy(params)
        if self.payload_mass is not None:
            ratio = self.payload_mass / p.payload.mass
            p.payload.mass = float(self.payload_mass)
            p.payload.inertia = (np.asarray(p.payload.inertia, float) * ratio).tolist()
        for cable, length in zip(p.cables, self.cable_lengths):
            cable.length = float(length)
        for q, k in zip(p.quads, self.thrust_scales):
            q.thrust_scale = float(k)
        for q, row in zip(p.quads, self.pid_gain_scales):
            pid = q.attitude_pid
            pid.kp = [g * s for g, s in zip(pid.kp, row)]
            pid.ki = [g * s for g, s in zip(pid.ki, row)]
            pid.kd = [g * s for g, s in zip(pid.kd, row)]
        return p
