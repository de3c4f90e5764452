"""Truth versus design: the simulated world perturbed, the controller left as designed.

A scenario's ``truth:`` section changes what the vehicles are made of (payload, cables, quads,
their onboard PIDs) and what the command link does, never what the gains were designed on:
``flight.make_vehicles`` builds the simulated vehicles from ``TruthSettings.apply(params)``,
while the controllers and the gain design keep the nominal ``params``. Every field's
neutral value leaves the world exactly nominal.
"""

import copy
from dataclasses import dataclass, field

import numpy as np

from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from .params import DRAG_FIELDS, ParameterError
from .wind import WindSettings


@dataclass
class TruthSettings:
    """How the simulated world differs from the model the controller was designed on."""

    # Payload mass, as a multiple of the designed one.
    payload_mass_scale: float = 1.0
    # Payload inertia about its centre of mass, as a multiple of the designed one.
    payload_inertia_scale: float = 1.0
    # Where the payload's centre of mass truly is, from the designed one, payload frame, m
    # (the attachment points move by the opposite, as seen from the true centre).
    payload_com_offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Each attachment point's error, payload frame, m (n rows of 3; empty: none).
    attachment_offsets_m: list[list[float]] = field(default_factory=list)
    # Every cable's length, as a multiple of the designed one ...
    cable_length_scale: float = 1.0
    # ... and each cable's own further multiple (n numbers; empty: none).
    cable_length_scales: list[float] = field(default_factory=list)
    # Every quad's mass and inertia, as multiples of the designed ones.
    quad_mass_scale: float = 1.0
    quad_inertia_scale: float = 1.0
    # Every quad's onboard attitude PID gains (kp, ki, kd), as a multiple of the designed.
    pid_gain_scale: float = 1.0
    # The motors' true thrust per newton the firmware commands (a motor-map error; 1 as
    # modelled). Compiled engine.
    thrust_scale: float = 1.0
    # Whole mocap frames the command link adds before a command reaches the drones, on top
    # of compute_delay_s (compiled engine).
    command_latency_frames: int = 0
    # Each command arrives up to this much later again, uniformly and seeded, within its
    # frame, s (compiled engine; < one frame minus compute_delay_s).
    command_jitter_s: float = 0.0
    # Fraction of the ground's command frames the link loses, in [0, 1): a drone that
    # misses one holds the last it got (as a radio link does).
    command_loss: float = 0.0
    # Every body's air drag coefficients, as a multiple of the modelled ones.
    drag_scale: float = 1.0
    # The wind over the flight, steady plus gusts, on the payload and every quad (the
    # controller knows nothing of it).
    wind: WindSettings = field(default_factory=WindSettings)
    # A hover start disturbed: each cable tilted from its hover direction by this angle,
    # and the payload by the other, each about a horizontal axis drawn from the seed, deg.
    initial_cable_angle_deg: float = 0.0
    initial_payload_angle_deg: float = 0.0
    # The start (hover or floor) with the payload moved by this much along a direction drawn
    # from the seed, m: a rounding-sized nudge (1e-9) shows whether a verdict hangs on the
    # last bits of a number (another CPU, another order of sums).
    initial_nudge_m: float = 0.0
    # Seed of the link's losses and the start's axes: the same on every machine.
    seed: int = 0

    def validate(self, n, where="truth"):
        """Raise ParameterError naming the field when a value is out of range; n: the number
        of quads the per-quad lists must match (None: not known yet, not checked)."""
        for name in ("payload_mass_scale", "payload_inertia_scale", "cable_length_scale",
                     "quad_mass_scale", "quad_inertia_scale", "pid_gain_scale",
                     "thrust_scale"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ParameterError(f"{where}.{name}: must be a positive number, got {v!r}")
        if not np.isfinite(self.drag_scale) or self.drag_scale < 0:
            raise ParameterError(f"{where}.drag_scale: must be >= 0, got {self.drag_scale!r}")
        try:
            self.wind.validate(f"{where}.wind")
        except ValueError as e:
            raise ParameterError(str(e)) from None
        if len(self.payload_com_offset_m) != 3 or not np.all(np.isfinite(
                self.payload_com_offset_m)):
            raise ParameterError(f"{where}.payload_com_offset_m: expected 3 numbers (m), got "
                                 f"{self.payload_com_offset_m!r}")
        if self.attachment_offsets_m and n is not None:
            a = np.asarray(self.attachment_offsets_m, float)
            if a.shape != (n, 3) or not np.all(np.isfinite(a)):
                raise ParameterError(f"{where}.attachment_offsets_m: expected {n} rows of 3 "
                                     f"numbers (m), got {self.attachment_offsets_m!r}")
        if self.cable_length_scales and n is not None:
            s = np.asarray(self.cable_length_scales, float)
            if s.shape != (n,) or not np.all(s > 0):
                raise ParameterError(f"{where}.cable_length_scales: expected {n} positive "
                                     f"numbers, got {self.cable_length_scales!r}")
        if not (np.isfinite(self.initial_nudge_m) and 0 <= self.initial_nudge_m <= 0.1):
            raise ParameterError(f"{where}.initial_nudge_m: must be in [0, 0.1] m, got "
                                 f"{self.initial_nudge_m!r}")
        for name in ("initial_cable_angle_deg", "initial_payload_angle_deg"):
            v = getattr(self, name)
            if not np.isfinite(v) or not 0 <= v < 90:
                raise ParameterError(f"{where}.{name}: must be in [0, 90) deg, got {v!r}")
        if not 0 <= self.command_latency_frames <= 50:
            raise ParameterError(f"{where}.command_latency_frames: must be in [0, 50], got "
                                 f"{self.command_latency_frames!r}")
        if not np.isfinite(self.command_jitter_s) or self.command_jitter_s < 0:
            raise ParameterError(f"{where}.command_jitter_s: must be >= 0 s, got "
                                 f"{self.command_jitter_s!r}")
        # The vehicles keep it in a float parameter: exact below 2^53.
        if not isinstance(self.seed, int) or not 0 <= self.seed < 2**53:
            raise ParameterError(f"{where}.seed: must be a non-negative integer below 2^53, "
                                 f"got {self.seed!r}")
        if not 0 <= self.command_loss < 1:
            raise ParameterError(f"{where}.command_loss: must be in [0, 1), got "
                                 f"{self.command_loss!r}")
        return self

    def apply(self, params):
        """The true SystemParams: a perturbed copy of the designed ``params`` (unchanged)."""
        self.validate(params.n)
        p = copy.deepcopy(params)
        p.payload.mass *= self.payload_mass_scale
        p.payload.inertia = (np.asarray(p.payload.inertia, float) *
                             self.payload_inertia_scale).tolist()
        rho = np.asarray(p.payload.attachment_points, float) - np.asarray(
            self.payload_com_offset_m, float)
        if self.attachment_offsets_m:
            rho = rho + np.asarray(self.attachment_offsets_m, float)
        p.payload.attachment_points = rho.tolist()
        scales = np.asarray(self.cable_length_scales or [1.0] * p.n, float)
        for cable, s in zip(p.cables, scales):
            cable.length *= self.cable_length_scale * s
        for body in [p.payload, *p.quads]:
            for name in DRAG_FIELDS:
                setattr(body.drag, name, [c * self.drag_scale
                                          for c in getattr(body.drag, name)])
        for q in p.quads:
            q.mass *= self.quad_mass_scale
            # The motors' true thrust per newton of the map, over what the model believes.
            q.thrust_scale *= self.thrust_scale
            q.inertia = (np.asarray(q.inertia, float) * self.quad_inertia_scale).tolist()
            pid = q.attitude_pid
            pid.kp = [k * self.pid_gain_scale for k in pid.kp]
            pid.ki = [k * self.pid_gain_scale for k in pid.ki]
            pid.kd = [k * self.pid_gain_scale for k in pid.kd]
        p.validate()
        return p

    def disturb(self, state):
        """The hover start ``state`` (PlantState, every cable taut, at rest) with the cables
        and the payload tilted as ``initial_*_angle_deg`` say; a new PlantState."""
        if not (self.initial_cable_angle_deg or self.initial_payload_angle_deg):
            return state
        rng = np.random.default_rng([self.seed, 1])

        def tilt(angle_deg):
            a = rng.uniform(0.0, 2.0 * np.pi)
            axis = np.array([np.cos(a), np.sin(a), 0.0])
            return RotationMatrix(AngleAxis(np.radians(angle_deg), axis)).matrix()

        st = copy.deepcopy(state)
        st.R0 = tilt(self.initial_payload_angle_deg) @ st.R0
        st.q = np.array([tilt(self.initial_cable_angle_deg) @ q for q in st.q])
        return st

    def nudge(self, state):
        """The start ``state`` (PlantState) with the payload moved by ``initial_nudge_m``
        along a seeded direction (upwards, so a floor start stays out of the floor); a new
        PlantState, or ``state`` itself with no nudge."""
        if not self.initial_nudge_m:
            return state
        direction = np.random.default_rng([self.seed, 2]).normal(size=3)
        direction[2] = abs(direction[2])
        st = copy.deepcopy(state)
        st.x0 = st.x0 + self.initial_nudge_m * direction / np.linalg.norm(direction)
        return st

    def structure(self, engine):
        """What of this truth a flight on ``engine`` ("compiled", "drake") is built of
        rather than given in its Context (sim.compiled_vehicles, sim.vehicles): the link's
        latency in whole frames (the queue of commands on their way is state); on the Drake
        engine also whether the air moves (a wind source or none) and whether there is drag
        at all. Every other field is a parameter."""
        if engine == "compiled":
            return dict(command_latency_frames=int(self.command_latency_frames))
        return dict(command_latency_frames=int(self.command_latency_frames),
                    windy=not self.wind.is_still(), drag=self.drag_scale != 0)

    def link_faults(self):
        """True when the command link or the motors differ from the model (what the
        compiled engine alone simulates)."""
        return bool(self.command_loss or self.command_latency_frames or self.command_jitter_s
                    or self.thrust_scale != 1.0)

    def is_nominal(self):
        """True when the world is exactly the designed one."""
        return self == TruthSettings(seed=self.seed)
