"""ThrustToAttitude: desired inertial thrust vectors -> roll/pitch/yaw/thrust commands.

The follower controllers design thrust vectors u_id (docs/linearization.md); the
drones only accept attitude and thrust set-points. This system converts the
first into the second, in the AttitudePid "commands" format.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from . import ground_kernel

MODES = ("small_angle", "exact")


@TemplateSystem.define("ThrustToAttitude_", T_list=(float, AutoDiffXd))
def ThrustToAttitude_(T):

    class Impl(LeafSystem_[T]):
        """Thrust vectors of n quads -> attitude PID commands, no state.

        Ports (n = number of quads, values per quad, quad after quad):
          - input "thrust_vectors" (3n): desired thrust u_id, world frame, N.
          - output "commands" (4n): [roll_d (rad), pitch_d (rad), yaw_d (rad),
            thrust_d (N)], the AttitudePid "commands" input. Direct feedthrough.

        With u' = Rz(yaw_d)^T u the request in the quad's yaw frame:
          - mode "small_angle" (the paper's linear map): pitch_d = u'_x / f_ie,
            roll_d = -u'_y / f_ie, thrust_d = u_z. The paper divides by m_i g; we
            divide by the hover thrust f_ie, because at hover the quad carries its
            own weight and its cable's pull, f_ie = m_i g + T_i, and tilting that
            thrust by a small angle a gives a horizontal force f_ie a. Using m_i g
            would over-tilt by 1 + T_i/(m_i g) (about 1.23 for the paper's rod).
          - mode "exact": thrust_d = |u|, b = u'/|u|, pitch_d = atan2(b_x, b_z),
            roll_d = asin(-b_y), so the quad's thrust axis R e3 equals u/|u|.
        Both then limit the tilt (angle of R e3 from vertical) to max_tilt_deg:
        a steeper request becomes the thrust axis tilted exactly max_tilt_deg
        towards the requested horizontal direction (u_x, u_y), so roll and
        pitch shrink together and the push stays where it was asked for; then
        thrust_d is clamped to [0, max_thrust]. A request with no horizontal
        part that is still too steep (straight down) gives level attitude.
        """

        def _construct(self, quads, hover_thrusts, mode="small_angle", yaw_d=None,
                       converter=None):
            LeafSystem_[T].__init__(self, converter)
            if mode not in MODES:
                raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
            self.quads = list(quads)
            n = len(self.quads)
            if n < 1:
                raise ValueError("ThrustToAttitude: need at least one quad")
            self.n = n
            self.mode = mode
            self.hover_thrusts = np.array(hover_thrusts, dtype=float).reshape(-1)
            if self.hover_thrusts.shape != (n,) or not np.all(self.hover_thrusts > 0):
                raise ValueError(f"hover_thrusts: expected {n} positive numbers (N), "
                                 f"got {np.asarray(hover_thrusts).tolist()}")
            self.yaw_d = (np.zeros(n) if yaw_d is None
                          else np.array(yaw_d, dtype=float).reshape(-1))
            if self.yaw_d.shape != (n,):
                raise ValueError(f"yaw_d: expected {n} angles (rad), got {self.yaw_d.tolist()}")
            tilt = np.radians([float(q.max_tilt_deg) for q in self.quads])
            if not np.all((tilt > 0) & (tilt < np.pi / 2)):
                raise ValueError("quads[*].max_tilt_deg: must lie in (0, 90)")
            # Everything attitude_commands takes after (u, n), in its order.
            self.map_args = (self.hover_thrusts, self.yaw_d, np.cos(tilt), np.sin(tilt),
                             np.array([float(q.max_thrust) for q in self.quads]),
                             mode == "small_angle")
            self._kernel = ground_kernel.functions(T is float)["attitude_commands"]
            self._u = self.DeclareVectorInputPort("thrust_vectors", 3 * n)
            self.DeclareVectorOutputPort("commands", 4 * n, self._calc_commands,
                                         prerequisites_of_calc={self._u.ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.quads, other.hover_thrusts, other.mode, other.yaw_d,
                            converter=converter)

        def _calc_commands(self, context, output):
            u = self._u.Eval(context)
            out = np.empty(4 * self.n, dtype=u.dtype)
            self._kernel(u, self.n, *self.map_args, out)
            output.SetFromVector(out)

    return Impl


ThrustToAttitude = ThrustToAttitude_[None]
