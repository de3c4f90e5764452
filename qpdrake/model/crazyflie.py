"""The Crazyflie 2.x as qpdrake flies it: airframe, thrust curve and onboard PID, from one profile.

A ``CrazyflieProfile`` (YAML in ``qpdrake/model/profiles/``, linked from
``hardware/profiles/``) holds every number of one airframe, each with its source in the
file: mass, inertia, arm length, the thrust curve from the firmware's thrust units to
Newtons, and the firmware's default attitude and rate PID gains. Three users read it, so
the numbers live only here:

- the model (``quad_params``): the ``QuadParams`` a scenario flies with
  ``system.quad: crazyflie21_upgrade``, its attitude PID the firmware's cascade reduced to
  qpdrake's one-loop structure (``reduced_attitude_pid`` says how, and what is left out);
- the bridge (``bridges/crazyflie_bridge.py``): Newtons -> thrust units (``thrust_units``);
- hwsim's Crazyflie firmware: thrust units -> Newtons (``thrust_newtons``).

Firmware facts (crazyflie-firmware, ``src/modules/src/crtp_commander_rpyt.c``): a setpoint's
thrust is clamped to ``MAX_THRUST_UNITS`` (60000) and one below ``MIN_THRUST_UNITS`` (1000)
is zero; ``power_distribution_quadrotor.c`` (legacy mixer) sends each motor
thrust +- roll/2 +- pitch/2 +- yaw in units of 1/65535 of the motor's ``THRUST_MAX``.
"""

import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..common.yaml_files import load_typed_file
from .params import AirDrag, AttitudePidGains, QuadParams

# Full scale of the firmware's thrust units (uint16), and the rpyt commander's limits.
FULL_SCALE_UNITS = 65535
MAX_THRUST_UNITS = 60000
MIN_THRUST_UNITS = 1000
# The profiles shipped with qpdrake (hardware/profiles/ links to them).
PROFILE_DIR = os.path.join(os.path.dirname(__file__), "profiles")
BUILT_IN = ("crazyflie21", "crazyflie21_upgrade", "crazyflie21_brushless")


class CrazyflieProfileError(ValueError):
    """A Crazyflie profile field is wrong; the message names the file and field."""


@dataclass
class PidAxes:
    """One PID loop of the firmware, per axis roll, pitch, yaw, in the firmware's units
    (attitude loop: deg/s of rate setpoint per deg of error; rate loop: thrust units of
    motor command per deg/s of rate error)."""

    # Proportional gains (roll, pitch, yaw).
    kp: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Integral gains (roll, pitch, yaw), per s.
    ki: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Derivative gains (roll, pitch, yaw), s.
    kd: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Integral limits (roll, pitch, yaw), in the loop's input unit times s.
    integration_limit: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class CrazyflieProfile:
    """One Crazyflie airframe and its firmware's defaults (every field sourced in its YAML)."""

    # Name shown in logs and errors (text).
    name: str = "crazyflie21"
    # Mass with battery, kg.
    mass_kg: float = 0.029
    # Principal moments of inertia about body x, y, z, kg m^2.
    inertia_kg_m2: list[float] = field(default_factory=lambda: [16.57e-6, 16.66e-6, 29.26e-6])
    # Distance from the centre to each motor axis, m.
    arm_length_m: float = 0.046
    # Propeller radius, m (the crash rules' rotor reach is arm + this).
    propeller_radius_m: float = 0.0235
    # Largest thrust of one motor at full scale (65535 units), N (firmware THRUST_MAX).
    motor_thrust_max_n: float = 0.12
    # Thrust curve: collective thrust (4 motors) in N = c0 + c1 u + c2 u^2 with u the
    # thrust units / 65535; the firmware's battery-compensated model is linear, c1 = 4 x
    # THRUST_MAX. A lab's load-cell fit replaces it (hardware/calibration.md).
    thrust_curve: list[float] = field(default_factory=lambda: [0.0, 0.48, 0.0])
    # Yaw moment per N of motor thrust, m (firmware THRUST2TORQUE).
    thrust_to_torque_m: float = 0.007
    # Firmware default attitude loop (angle -> rate setpoint) and rate loop gains.
    attitude_pid: PidAxes = field(default_factory=PidAxes)
    rate_pid: PidAxes = field(default_factory=PidAxes)
    # Linear air drag of airframe and rotors along body x, y, z, N s/m.
    drag_linear: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Largest tilt a setpoint may ask, deg (the rpyt commander has no limit of its own; the
    # ground clamps to hardware.max_tilt_deg, tighter).
    max_tilt_deg: float = 30.0
    # Setpoints per second the bridge sends each drone, Hz (the firmware's commander
    # watchdog needs one every 500 ms; cfclient sends 100 Hz).
    send_rate_hz: float = 100.0
    # No setpoint from the ground for this long: the bridge descends the drone itself, s.
    ground_link_timeout_s: float = 0.3
    # The bridge's own descent (bridges/crazyflie_descent.py): the sink speed it holds on
    # the drone's stateEstimate.vz, m/s, and its PI gains on the speed error: thrust =
    # base x (1 + kp e + ki integral(e)), base the last hover thrust; kp per m/s, ki per m.
    descent_speed_mps: float = 0.3
    descent_kp: float = 0.5
    descent_ki: float = 0.8
    # The thrust factor's clamps (of the base), no unit: the integral stops at them.
    descent_factor_min: float = 0.5
    descent_factor_max: float = 1.2
    # No vz in the telemetry for descent_telemetry_timeout_s (s): descent_thrust_fraction
    # (no unit) of the last thrust instead, the old fixed law.
    descent_telemetry_timeout_s: float = 0.2
    descent_thrust_fraction: float = 0.9
    # Touchdown stops the motors: the estimate's z under this (m) for touchdown_hold_s (s),
    # or |vz| under touchdown_still_mps (m/s) for touchdown_still_s (s) at the lowest
    # thrust; land_disarm_s (s) after the start of the descent whatever happens.
    touchdown_height_m: float = 0.05
    touchdown_hold_s: float = 0.3
    touchdown_still_mps: float = 0.05
    touchdown_still_s: float = 1.0
    land_disarm_s: float = 12.0
    # 1S LiPo under load: warn below, descend below, V.
    vbat_warn_v: float = 3.4
    vbat_land_v: float = 3.2

    def validate(self, where="profile"):
        """Raise CrazyflieProfileError naming the first bad field; return self."""
        def bad(name, why):
            raise CrazyflieProfileError(f"{where}.{name}: {why}")
        for name in ("mass_kg", "arm_length_m", "propeller_radius_m", "motor_thrust_max_n",
                     "thrust_to_torque_m", "max_tilt_deg", "send_rate_hz",
                     "ground_link_timeout_s", "land_disarm_s", "descent_thrust_fraction",
                     "descent_speed_mps", "descent_ki", "descent_factor_min",
                     "descent_factor_max", "descent_telemetry_timeout_s", "touchdown_height_m",
                     "touchdown_hold_s", "touchdown_still_mps", "touchdown_still_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, f"must be a positive number, got {v!r}")
        for name in ("inertia_kg_m2", "thrust_curve", "drag_linear"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                bad(name, f"expected 3 finite numbers, got {v!r}")
        if min(self.inertia_kg_m2) <= 0:
            bad("inertia_kg_m2", "every moment must be positive")
        if min(self.drag_linear) < 0:
            bad("drag_linear", "coefficients must be >= 0")
        if not self.send_rate_hz >= 20:
            bad("send_rate_hz", f"must be >= 20 Hz (the firmware levels out after 0.5 s "
                "without a setpoint), got {self.send_rate_hz}")
        if not self.ground_link_timeout_s < 0.5:
            bad("ground_link_timeout_s", "must be below the firmware's 0.5 s level-out")
        if not self.descent_thrust_fraction < 1:
            bad("descent_thrust_fraction", "must be below 1 (a descent)")
        if not (isinstance(self.descent_kp, (int, float)) and 0 <= self.descent_kp < 10):
            bad("descent_kp", f"must be a number in [0, 10) per m/s, got {self.descent_kp!r}")
        if not self.descent_speed_mps <= 1.0:
            bad("descent_speed_mps", "must be at most 1 m/s (it is the touchdown speed)")
        if not self.descent_factor_min < 1:
            bad("descent_factor_min", "must be below 1 (the last hover thrust)")
        if not self.descent_factor_max > 1:
            bad("descent_factor_max", "must be above 1 (the last hover thrust)")
        if not self.touchdown_height_m <= 0.2:
            bad("touchdown_height_m", "must be at most 0.2 m (under it the motors stop)")
        c0, c1, c2 = self.thrust_curve
        # Monotonic on [0, 1] (one thrust per setting, so the inverse exists), and zero
        # units give no lift.
        if not (c1 > 0 and c1 + 2 * c2 > 0 and abs(c0) < 0.05 * (c0 + c1 + c2)):
            bad("thrust_curve", f"must rise over the whole range and give about 0 N at 0 "
                f"units, got {self.thrust_curve}")
        for loop in ("attitude_pid", "rate_pid"):
            pid = getattr(self, loop)
            for g in ("kp", "ki", "kd", "integration_limit"):
                v = getattr(pid, g)
                if len(v) != 3 or not all(math.isfinite(x) and x >= 0 for x in v):
                    bad(f"{loop}.{g}", f"expected 3 numbers >= 0, got {v!r}")
        return self

    # --- the thrust curve ------------------------------------------------------------

    def thrust_newtons(self, units):
        """Collective thrust (N) of a setpoint's thrust units, as the firmware flies it: 0
        below MIN_THRUST_UNITS, clamped at MAX_THRUST_UNITS."""
        if not units >= MIN_THRUST_UNITS:
            return 0.0
        u = min(units, MAX_THRUST_UNITS) / FULL_SCALE_UNITS
        c0, c1, c2 = self.thrust_curve
        return max(c0 + c1 * u + c2 * u * u, 0.0)

    def thrust_units(self, newtons):
        """The thrust units (int, 0 or MIN..MAX_THRUST_UNITS) closest to ``newtons``: the
        inverse of thrust_newtons; NaN or <= 0 is 0 (motors idle)."""
        if not newtons > 0:
            return 0
        c0, c1, c2 = self.thrust_curve
        if abs(c2) < 1e-12:
            u = (newtons - c0) / c1
        else:
            u = (-c1 + math.sqrt(max(c1 * c1 - 4 * c2 * (c0 - newtons), 0.0))) / (2 * c2)
        units = round(u * FULL_SCALE_UNITS)
        return int(min(max(units, MIN_THRUST_UNITS), MAX_THRUST_UNITS))

    @property
    def max_thrust_n(self):
        """The most a setpoint can ask (MAX_THRUST_UNITS), N."""
        return self.thrust_newtons(MAX_THRUST_UNITS)

    # --- the model ---------------------------------------------------------------------

    def moment_per_unit(self):
        """Body moment (N m) about x, y, z per thrust unit of the roll, pitch, yaw command
        through the legacy mixer: roll/2 on each of four motors at arm/sqrt(2) from the x
        axis gives sqrt(2) arm k per unit (k = THRUST_MAX / 65535 N); yaw, 4 THRUST2TORQUE k."""
        k = self.motor_thrust_max_n / FULL_SCALE_UNITS
        arm = math.sqrt(2.0) * self.arm_length_m * k
        return np.array([arm, arm, 4.0 * self.thrust_to_torque_m * k])

    def reduced_attitude_pid(self):
        """The firmware's cascade as qpdrake's one-loop PID (model.params.AttitudePidGains).

        Firmware (controller_pid.c at 500 Hz, pid.c): rate setpoint w_d = Pa e + Ia int(e)
        - Da w (e the angle error, D on the measurement), motor command u = Pr (w_d - w) +
        Ir int(w_d - w) - Dr dw/dt. The rate loop's P in series with the attitude PID is
            M = c [Pr Pa e + Pr Ia int(e) - Pr (1 + Da) w]
        with c the moment per unit (moment_per_unit, per rad: x 180/pi). Left out: the rate
        loop's integral, a slow trim of rate errors that a step's response leaves almost
        untouched (tests/test_crazyflie_model.py holds the reduction to the discrete cascade
        within 10 % in rise and settling time), the rate loop's D (it acts through the
        motors' lag and a 2-pole filter, which the model has not), and the 500 Hz sampling.
        max_moment keeps the int16 saturation's level."""
        a, r = self.attitude_pid, self.rate_pid
        c = self.moment_per_unit() * 180.0 / math.pi
        Pa, Ia, Da = (np.asarray(v, float) for v in (a.kp, a.ki, a.kd))
        Pr = np.asarray(r.kp, float)
        # The attitude integral's limit, deg s -> rad s.
        limit = np.radians(np.asarray(a.integration_limit, float))
        return AttitudePidGains(kp=(c * Pr * Pa).tolist(), ki=(c * Pr * Ia).tolist(),
                                kd=(c * Pr * (1.0 + Da)).tolist(), integral_limit=limit.tolist())

    def quad_params(self):
        """The QuadParams qpdrake's model flies for this airframe."""
        J = np.diag(np.asarray(self.inertia_kg_m2, float))
        # The firmware saturates each mixer command to int16 (32767 units).
        max_moment = (32767.0 * self.moment_per_unit()).tolist()
        return QuadParams(name=self.name, mass=float(self.mass_kg), inertia=J.tolist(),
                          max_thrust=float(self.max_thrust_n), max_moment=max_moment,
                          max_tilt_deg=float(self.max_tilt_deg),
                          attitude_pid=self.reduced_attitude_pid(),
                          drag=AirDrag(linear=[float(v) for v in self.drag_linear]),
                          rotor_radius=float(self.arm_length_m + self.propeller_radius_m))


def load_crazyflie_profile(path_or_name):
    """A checked CrazyflieProfile: a built-in name (BUILT_IN) or a YAML path; errors name the
    file and field."""
    path = os.path.join(PROFILE_DIR, f"{path_or_name}.yaml") \
        if path_or_name in BUILT_IN else path_or_name
    profile = load_typed_file(CrazyflieProfile, path, CrazyflieProfileError,
                              "Crazyflie profile")
    return profile.validate(os.path.basename(path))
