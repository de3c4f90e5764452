"""Identification from flight logs (`qpdrake identify`): the onboard attitude loops' gain
scale and delay, the motors' thrust scale and the payload's mass, the cables' lengths
and the mocap's noise, each an Estimate with an honest 95 % confidence interval and the
residual series behind it. The estimators (attitude, thrust, mocap, estimate) are pure
functions on numpy arrays; ``flights`` cuts calibration flights' logs into their inputs
and pools the results, ``patch`` writes the scenario patch and report, ``compare`` judges a
redesign (docs/identification.md)."""

from .attitude import AttitudeFit, fit_attitude_axis, fit_link_delay
from .estimate import Estimate, Identification, ResidualSeries, residual_report
from .mocap import CableFit, NoiseFit, fit_cable_lengths, fit_mocap_noise
from .thrust import ThrustFit, fit_thrust_and_payload

__all__ = ["AttitudeFit", "CableFit", "Estimate", "Identification", "NoiseFit",
           "ResidualSeries", "ThrustFit", "fit_attitude_axis", "fit_cable_lengths",
           "fit_link_delay", "fit_mocap_noise", "fit_thrust_and_payload", "residual_report"]
