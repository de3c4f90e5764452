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
from pydrake.systems.framework import LeafSystem
from scipy.spatial.transform import Rotation

from ..model import dynamics
from ..model.linalg import cross
from ..model.state import PlantState, StateLayout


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


def _nearest_rotation(R):
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def estimate_state(p, t1, p1, R1, t2, p2, R2, orthonormalize=True):
    """PlantState from two poses of every body (payload first, then the quads).

    ``p`` is ``SystemParams.arrays()``; t1, t2 are the capture times (s), one for all
    bodies or one per body (a real mocap link loses frames body by body);
    p1, p2 (n+1, 3) and R1, R2 (n+1, 3, 3) the older and newer poses. Positions and
    attitudes are the newer poses; q_i = unit(x0 + R0 rho_i - x_i); v0, Omega0,
    omega_i and Omega_i come from the differences (zero where dt <= 0).
    """
    n = len(p1) - 1
    dt = np.broadcast_to(np.asarray(t2, float) - np.asarray(t1, float), (n + 1,))
    ok = dt > 0
    inv = np.where(ok, 1.0 / np.where(ok, dt, 1.0), 0.0)

    def cables(pos, R):
        attach = pos[0] + p["rho"] @ R[0].T
        d = attach - pos[1:]
        return d / np.linalg.norm(d, axis=1)[:, None]

    q1, q2 = cables(p1, R1), cables(p2, R2)
    v0 = (p2[0] - p1[0]) * inv[0]
    # Body rates from the relative rotation R1^T R2 = exp(hat(w dt)) (body frame).
    rel = np.einsum("kji,kjl->kil", R1, R2)
    w_body = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0],
                       rel[:, 1, 0] - rel[:, 0, 1]], axis=1) * (0.5 * inv[:, None])
    # A cable moves with both its ends: difference over both bodies' mean interval.
    cable_inv = np.where(ok[0] & ok[1:], 2.0 / np.where(ok[1:], dt[0] + dt[1:], 1.0), 0.0)
    omega = cross(q2, (q2 - q1) * cable_inv[:, None])      # omega = q x q', normal to q
    omega = omega - np.sum(omega * q2, axis=1)[:, None] * q2
    # Re-orthonormalise measured rotations (noise breaks orthogonality slightly); rotations
    # decoded from unit quaternions off the wire are already orthonormal.
    if orthonormalize:
        R2 = np.array([_nearest_rotation(R) for R in R2])
    return PlantState(x0=p2[0], R0=R2[0], v0=v0, Omega0=w_body[0], q=q2, omega=omega,
                      R=R2[1:], Omega=w_body[1:])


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
        if not self.settings.rate_hz > 0:
            raise ValueError(f"mocap.rate_hz: must be positive, got {self.settings.rate_hz}")
        if self.settings.latency_frames < 0:
            raise ValueError("mocap.latency_frames: must be >= 0")
        self.params = params
        self._p = params.arrays()
        self.n = params.n
        self.layout = StateLayout(self.n, quad_attitudes=True)
        self.period = 1.0 / self.settings.rate_hz
        self._rng = np.random.default_rng(self.settings.seed)
        k = self.settings.latency_frames + 2        # frames kept: latency + two for rates
        self._frame_size = 1 + 12 * (self.n + 1)     # time, then (p, R) per body
        self._k = k
        self._in = self.DeclareVectorInputPort("true_state", self.layout.size)
        self._frames = self.DeclareDiscreteState(k * self._frame_size)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclareVectorOutputPort("measured_state", self.layout.size, self._calc_state,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("frame_time", 1, self._calc_time,
                                     prerequisites_of_calc={self.xd_ticket()})

    # --- measuring ----------------------------------------------------------

    def _measure(self, context):
        st = self.layout.unpack(self._in.Eval(context))
        bodies_p = np.vstack([st.x0[None], dynamics.quad_positions(self._p, st)])
        bodies_R = np.concatenate([st.R0[None], st.R])
        s = self.settings
        if s.position_noise_m > 0:
            bodies_p = bodies_p + self._rng.normal(scale=s.position_noise_m, size=bodies_p.shape)
        if s.orientation_noise_rad > 0:
            tilt = Rotation.from_rotvec(self._rng.normal(scale=s.orientation_noise_rad,
                                                         size=(len(bodies_R), 3)))
            bodies_R = bodies_R @ tilt.as_matrix()
        return np.concatenate([[context.get_time()],
                               np.hstack([bodies_p, bodies_R.reshape(-1, 9)]).ravel()])

    def InitializeFrames(self, context):
        """Fill every kept frame with a measurement of the current input (as at start-up)."""
        context.SetDiscreteState(np.tile(self._measure(context), self._k))

    def _initialize(self, context, discrete_state):
        frame = self._measure(context)
        discrete_state.get_mutable_vector().SetFromVector(np.tile(frame, self._k))

    def _update(self, context, discrete_state):
        frames = context.get_discrete_state_vector().CopyToVector().reshape(self._k, -1)
        frames = np.vstack([frames[1:], self._measure(context)[None]])
        discrete_state.get_mutable_vector().SetFromVector(frames.ravel())

    # --- estimating -----------------------------------------------------------

    def _unframe(self, frame):
        bodies = frame[1:].reshape(self.n + 1, 12)
        return frame[0], bodies[:, :3], bodies[:, 3:].reshape(-1, 3, 3)

    def estimate(self, frames):
        """PlantState from the two frames the latency selects (older, newer)."""
        t1, p1, R1 = self._unframe(frames[0])
        t2, p2, R2 = self._unframe(frames[1])
        return estimate_state(self._p, t1, p1, R1, t2, p2, R2)

    def _frames_used(self, context):
        frames = context.get_discrete_state_vector().CopyToVector().reshape(self._k, -1)
        return frames[:2]     # the oldest two: latency_frames behind the newest

    def _calc_state(self, context, output):
        output.SetFromVector(self.layout.pack(self.estimate(self._frames_used(context))))

    def _calc_time(self, context, output):
        output.SetFromVector(self._frames_used(context)[1][:1])

