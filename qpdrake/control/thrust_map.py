"""ThrustToAttitude: desired inertial thrust vectors -> roll/pitch/yaw/thrust commands.

The follower controllers design thrust vectors u_id (docs/linearization.md); the
drones only accept attitude and thrust set-points. This system converts the
first into the second, in the AttitudePid "commands" format.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from ..model.attitude_pid import _atan2, _clip, _select, _value

MODES = ("small_angle", "exact")


def _safe_sqrt(a, tiny=1e-24):
    """sqrt(a), with sqrt(1) where a ~ 0 (AutoDiff's sqrt'(0) is infinite; callers
    replace those entries anyway)."""
    return np.sqrt(_select(_value(a) > tiny, a, 1.0)), _value(a) > tiny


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
            self._cos_tilt, self._sin_tilt = np.cos(tilt), np.sin(tilt)
            self._max_thrust = np.array([float(q.max_thrust) for q in self.quads])
            self._u = self.DeclareVectorInputPort("thrust_vectors", 3 * n)
            self.DeclareVectorOutputPort("commands", 4 * n, self._calc_commands,
                                         prerequisites_of_calc={self._u.ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.quads, other.hover_thrusts, other.mode, other.yaw_d,
                            converter=converter)

        def _calc_commands(self, context, output):
            u = self._u.Eval(context).reshape(self.n, 3)
            c, s = np.cos(self.yaw_d), np.sin(self.yaw_d)
            ux = c * u[:, 0] + s * u[:, 1]
            uy = -s * u[:, 0] + c * u[:, 1]
            uz = u[:, 2]
            if self.mode == "small_angle":
                roll, pitch, thrust = -uy / self.hover_thrusts, ux / self.hover_thrusts, uz
                # Past +-90 deg, cos(roll) cos(pitch) no longer tells a steep
                # request from a level one; such requests are clamped anyway.
                roll = _clip(roll, -np.pi / 2, np.pi / 2)
                pitch = _clip(pitch, -np.pi / 2, np.pi / 2)
            else:
                thrust, nonzero = _safe_sqrt(ux * ux + uy * uy + uz * uz)
                bx = _select(nonzero, ux / thrust, 0.0)
                by = _select(nonzero, uy / thrust, 0.0)
                bz = _select(nonzero, uz / thrust, 1.0)
                thrust = _select(nonzero, thrust, 0.0)
                roll = np.arcsin(_clip(-by, -1.0, 1.0))
                pitch = _atan2(bx, bz)
            roll, pitch = self._limit_tilt(roll, pitch, ux, uy)
            thrust = _clip(thrust, 0.0, self._max_thrust)
            yaw = self.yaw_d + 0.0 * thrust
            output.SetFromVector(np.stack([roll, pitch, yaw, thrust], axis=1).ravel())

        def _limit_tilt(self, roll, pitch, ux, uy):
            """Where the angles tilt R e3 past the limit, the limit tilt towards (ux, uy)."""
            # Thrust axis z component in the yaw frame (b3 formula with yaw 0).
            steep = _value(np.cos(roll) * np.cos(pitch)) < self._cos_tilt
            if not np.any(steep):
                return roll, pitch
            h, has_heading = _safe_sqrt(ux * ux + uy * uy)
            hx = _select(has_heading, ux / h, 0.0) * self._sin_tilt
            hy = _select(has_heading, uy / h, 0.0) * self._sin_tilt
            # No horizontal request (zero or straight down): hx = hy = 0, level.
            roll_c = np.arcsin(-hy)
            pitch_c = _atan2(hx, self._cos_tilt + 0.0 * hx)
            return _select(steep, roll_c, roll), _select(steep, pitch_c, pitch)

    return Impl


ThrustToAttitude = ThrustToAttitude_[None]
