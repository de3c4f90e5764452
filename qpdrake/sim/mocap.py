"""Motion capture and state estimation: what the ground station knows about the vehicles.

A mocap system sees rigid-body poses (payload and quads) at a fixed rate, a bit
late and a bit noisy. The ground controllers need the full state in the plant's
layout, so ``MocapEstimator`` rebuilds it from poses alone, as the paper did
from Vicon: cable directions from the quad and attachment positions, and every
rate by differencing consecutive frames. The onboard attitude PIDs do not use
this: they read their own IMU (the true attitude and rate).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem
from scipy.spatial.transform import Rotation

from ..model.state import StateLayout
from ..model import poses


@dataclass
class MocapSettings:
    """The motion-capture model."""

    # Frame rate, Hz (Vicon in the paper: 100 Hz).
    rate_hz: float = 100.0
    # Delay between the pose and its arrival at the ground station, in whole frames.
    latency_frames: int = 0
    # Standard deviation of position noise, m, and of orientation noise, rad.
    position_noise_m: float = 0.0
    orientation_noise_rad: float = 0.0
    # Seed of the noise generator (runs are reproducible).
    seed: int = 0


def estimate_vector(p, t1, p1, R1, t2, p2, R2, stretch=None):
    """The estimated state as a vector (StateLayout with quad attitudes) from two poses of
    every body (payload first, then the quads); the arithmetic is poses.estimate.

    ``p`` is ``SystemParams.arrays()``; t1, t2 are the capture times (s), one for all
    bodies or one per body (a real mocap link loses frames body by body); p1, p2 (n+1, 3)
    and R1, R2 (n+1, 3, 3) the older and newer poses. Measured rotations that noise has
    made slightly non-orthogonal are replaced by the nearest rotation (scipy's
    ``Rotation.from_matrix``) on the way to quaternions. ``stretch`` (n), when given, is
    filled with each cable's |attachment - quad| / length in the newer poses.
    """
    n = len(p1) - 1
    frames = [_frame(np.asarray(pos, float), np.asarray(R, float)) for pos, R in ((p1, R1),
                                                                                (p2, R2))]
    times = [np.ascontiguousarray(np.broadcast_to(np.asarray(t, float), (n + 1,)))
             for t in (t1, t2)]
    x = np.empty(StateLayout(n, quad_attitudes=True).size)
    out = np.empty(n) if stretch is None else stretch
    poses.compiled()[1](times[0], times[1], frames[0], frames[1],
                        np.ascontiguousarray(p["rho"], float).ravel(),
                        np.ascontiguousarray(p["l"], float), n, x, out)
    return x


def estimate_state(p, t1, p1, R1, t2, p2, R2):
    """PlantState from two poses of every body: ``estimate_vector``, unpacked. Positions
    and attitudes are the newer poses; q_i = unit(x0 + R0 rho_i - x_i); v0, Omega0,
    omega_i and Omega_i come from the differences (zero where dt <= 0)."""
    x = estimate_vector(p, t1, p1, R1, t2, p2, R2)
    return StateLayout(len(p1) - 1, quad_attitudes=True).unpack(x)


def _frame(positions, rotations):
    """A frame (model.poses) from positions (k, 3) and rotation matrices (k, 3, 3)."""
    xyzw = Rotation.from_matrix(rotations).as_quat()
    return np.ascontiguousarray(np.hstack([positions, xyzw[:, 3:], xyzw[:, :3]])).ravel()


class MocapFrames:
    """The frames a mocap link has delivered: measuring (with noise), keeping the last
    ``latency_frames + 2``, and the estimate from the two the latency selects.

    Shared by the Drake-engine MocapEstimator and the compiled vehicles, so both see the
    same poses and noise. Each kept frame is [time (s), then a model.poses frame].

    The bodies' geometry (attachment points and cable lengths, ``geometry(params)``) is
    the owning system's numeric parameter, handed to measure and estimate_into; the noise
    generator restarts from its seed at every flight's start (``restart``).
    """

    def __init__(self, params, settings):
        self.settings = settings
        if not settings.rate_hz > 0:
            raise ValueError(f"mocap.rate_hz: must be positive, got {settings.rate_hz}")
        if settings.latency_frames < 0:
            raise ValueError("mocap.latency_frames: must be >= 0")
        self.n = params.n
        self.default_geometry = self.geometry(params)
        self.period = 1.0 / settings.rate_hz
        self.kept = settings.latency_frames + 2
        self.row = 1 + poses.frame_size(self.n)
        self.size = self.kept * self.row
        self._rng = np.random.default_rng(settings.seed)
        self._measure, self._estimate = poses.compiled()
        self._times = np.empty((2, self.n + 1))
        self._stretch = np.empty(self.n)

    @staticmethod
    def geometry(params):
        """[attachment points (3n, m, payload frame), cable lengths (n, m)] of ``params``
        (SystemParams): what turns a state into poses and poses into a state."""
        a = params.arrays()
        return np.concatenate([np.asarray(a["rho"], float).ravel(),
                               np.asarray(a["l"], float)])

    def restart(self):
        """Restart the noise from its seed: every flight draws the same noise."""
        self._rng = np.random.default_rng(self.settings.seed)

    def measure(self, t, x, geometry):
        """One kept-frame row: time t (s) and the poses of state x, noise added; geometry:
        as ``geometry(params)`` gives it."""
        row = np.empty(self.row)
        row[0] = t
        self._measure(np.ascontiguousarray(x, float), geometry[:3 * self.n],
                      geometry[3 * self.n:], self.n, row[1:])
        s = self.settings
        if s.position_noise_m > 0 or s.orientation_noise_rad > 0:
            body = row[1:].reshape(self.n + 1, poses.FRAME_PER_BODY)
            if s.position_noise_m > 0:
                body[:, :3] += self._rng.normal(scale=s.position_noise_m, size=(self.n + 1, 3))
            if s.orientation_noise_rad > 0:
                tilt = Rotation.from_rotvec(self._rng.normal(scale=s.orientation_noise_rad,
                                                             size=(self.n + 1, 3)))
                wxyz = body[:, 3:]
                xyzw = (Rotation.from_quat(np.hstack([wxyz[:, 1:], wxyz[:, :1]])) * tilt
                        ).as_quat()
                body[:, 3:] = np.hstack([xyzw[:, 3:], xyzw[:, :3]])
        return row

    def initial(self, t, x, geometry):
        """Every kept row filled with one measurement of x at t (as at start-up)."""
        return np.tile(self.measure(t, x, geometry), self.kept)

    def push(self, frames, row):
        """The kept rows with the oldest dropped and ``row`` appended."""
        return np.concatenate([frames[self.row:], row])

    def estimate_into(self, frames, x, geometry, stretch=None):
        """Fill x (plant layout) from the oldest two kept rows (latency_frames behind the
        newest), and ``stretch`` (n, if given) with each cable's |attachment - quad| /
        length in the newer of them."""
        r = self.row
        self._times[0] = frames[0]
        self._times[1] = frames[r]
        self._estimate(self._times[0], self._times[1], frames[1:r], frames[r + 1:2 * r],
                       geometry[:3 * self.n], geometry[3 * self.n:], self.n, x,
                       self._stretch if stretch is None else stretch)
        return x

    def frame_time(self, frames):
        """Capture time (s) of the newer frame the estimate rests on."""
        return frames[self.row]


class MocapEstimator(LeafSystem):
    """Sampled, delayed, noisy poses -> estimated plant state (float only).

    Input ``true_state``: PayloadQuadsPlant state (thrust-moment layout).
    Output ``measured_state``: the same layout, rebuilt from poses: positions and
    attitudes as measured, q_i = unit(x0 + R0 rho_i - x_i), and v0, Omega0,
    omega_i, Omega_i from the difference of the last two frames (rad/s, m/s).
    Output ``frame_time``: time stamp (s) of the frame the estimate rests on.
    """

    def __init__(self, params, settings=None):
        super().__init__()
        self.settings = settings or MocapSettings()
        self.params = params
        self.n = params.n
        self.frames = MocapFrames(params, self.settings)
        self.layout = StateLayout(self.n, quad_attitudes=True)
        self.period = self.frames.period
        self._in = self.DeclareVectorInputPort("true_state", self.layout.size)
        # The bodies' geometry (MocapFrames.geometry: attachment points and cable lengths,
        # m), a numeric parameter SetGeometry changes in a built Diagram's Context.
        self._geometry = self.DeclareNumericParameter(BasicVector(self.frames.default_geometry))
        self.DeclareDiscreteState(self.frames.size)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclareVectorOutputPort("measured_state", self.layout.size, self._calc_state,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("frame_time", 1, self._calc_time,
                                     prerequisites_of_calc={self.xd_ticket()})
        # Each cable's |attachment - quad| / length from the poses (1 taut, < 1 slack).
        self.DeclareVectorOutputPort("cable_stretch", self.n, self._calc_stretch,
                                     prerequisites_of_calc={self.xd_ticket()})

    def SetGeometry(self, context, params):
        """Measure and estimate the bodies of ``params`` (SystemParams) in ``context``."""
        if params.n != self.n:
            raise ValueError(f"MocapEstimator.SetGeometry: {self.n} quads, the world {params.n}")
        context.get_mutable_numeric_parameter(self._geometry).SetFromVector(
            self.frames.geometry(params))

    def _geometry_of(self, context):
        return context.get_numeric_parameter(self._geometry).get_value()

    def _measure(self, context):
        return self.frames.measure(context.get_time(), self._in.Eval(context),
                                   self._geometry_of(context))

    def InitializeFrames(self, context):
        """Start a flight: the noise from its seed, and every kept frame a measurement of the
        current input (as at start-up)."""
        self.frames.restart()
        context.SetDiscreteState(self.frames.initial(context.get_time(), self._in.Eval(context),
                                                     self._geometry_of(context)))

    def _initialize(self, context, discrete_state):
        discrete_state.get_mutable_vector().SetFromVector(
            self.frames.initial(context.get_time(), self._in.Eval(context),
                                self._geometry_of(context)))

    def _update(self, context, discrete_state):
        frames = context.get_discrete_state_vector().get_value()
        discrete_state.get_mutable_vector().SetFromVector(
            self.frames.push(frames, self._measure(context)))

    def _calc_state(self, context, output):
        x = np.empty(self.layout.size)
        output.SetFromVector(self.frames.estimate_into(
            context.get_discrete_state_vector().get_value(), x, self._geometry_of(context)))

    def _calc_stretch(self, context, output):
        stretch = np.empty(self.n)
        self.frames.estimate_into(context.get_discrete_state_vector().get_value(),
                                  np.empty(self.layout.size), self._geometry_of(context),
                                  stretch)
        output.SetFromVector(stretch)

    def _calc_time(self, context, output):
        output.SetFromVector([self.frames.frame_time(context.get_discrete_state_vector()
                                                     .get_value())])
