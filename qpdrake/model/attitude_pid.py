"""AttitudePid: the drones' onboard roll/pitch/yaw angle PID, for all n quads at once.

It stands in for the flight controller's "angle mode": it takes attitude and
thrust commands and gives the PayloadQuadsPlant its "thrust_moment" input.

The helpers at the top (_value, _atan2, _clip, ...) work on float arrays and
on object arrays of AutoDiffXd alike; thrust_map.py uses them too.
"""

import numpy as np
import pydrake.math as drake_math
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from . import pid_kernel
from .state import StateLayout

# --- scalar-generic helpers ---------------------------------------------------


def _value(a):
    """Float values of an array of float or AutoDiffXd (for branch decisions only)."""
    a = np.asarray(a)
    if a.dtype != object:
        return a
    return np.array([x.value() if hasattr(x, "value") else float(x) for x in a.flat],
                    dtype=float).reshape(a.shape)


def _atan2(y, x):
    """Elementwise atan2; np.arctan2 on object arrays fails when y holds a plain float."""
    y, x = np.broadcast_arrays(np.asarray(y), np.asarray(x))
    if y.dtype != object and x.dtype != object:
        return np.arctan2(y, x)
    return np.array([drake_math.atan2(a, b) for a, b in zip(y.flat, x.flat)],
                    dtype=object).reshape(y.shape)


def _select(mask, a, b):
    """np.where that keeps an object array homogeneous (constants become zero-gradient)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == object or b.dtype == object:
        zero = 0.0 * (a if a.dtype == object else b)
        a, b = a + zero, b + zero
    return np.where(mask, a, b)


def _clip(x, lo, hi):
    """Clamp x to [lo, hi]; the comparison uses values, so AutoDiff passes through."""
    x = np.asarray(x)
    if x.dtype != object:
        return np.clip(x, lo, hi)
    v = _value(x)
    lo, hi = np.broadcast_to(lo, x.shape), np.broadcast_to(hi, x.shape)
    return _select(v < lo, lo, _select(v > hi, hi, x))


def _per_quad(quads, getter, name):
    a = np.array([getter(q) for q in quads], dtype=float)
    if a.shape != (len(quads), 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"quads[*].{name}: expected 3 finite numbers per quad, got {a.tolist()}")
    return a


# --- the system ---------------------------------------------------------------


# float and AutoDiffXd only, like PayloadQuadsPlant, so the two convert together.
@TemplateSystem.define("AttitudePid_", T_list=(float, AutoDiffXd))
def AttitudePid_(T):

    class Impl(LeafSystem_[T]):
        """Onboard attitude PID of n quads: angle commands -> thrust and body moments.

        Ports (n = number of quads, values per quad, quad after quad):
          - input "commands" (4n): [roll_d (rad), pitch_d (rad), yaw_d (rad), thrust_d (N)].
          - input "plant_state" (StateLayout(n, True).size): PayloadQuadsPlant "state";
            the quad quaternions (w, x, y, z, any norm) and body rates (rad/s) are read.
          - output "thrust_moment" (4n): [f (N), M_x, M_y, M_z (N m, quad body)], the
            plant's "thrust_moment" input. Direct feedthrough from both inputs.

        Per body axis: M = kp e + ki integral(e) - kd Omega, clamped to +-max_moment,
        with e = desired - measured Drake roll/pitch/yaw (yaw error wrapped to
        (-pi, pi]); f = thrust_d clamped to [0, max_thrust]. Like firmware angle
        modes, the Euler-angle errors act directly on the body axes, which is
        exact at level attitude and a good approximation within the tilt limit.

        Continuous state (3n): the integrals of [e_roll, e_pitch, e_yaw] per quad,
        rad s. Anti-windup: an integral stops growing at +-integral_limit when the
        error pushes it further out. The integrator step that reaches the limit may
        cross it by that step's worth (~1e-4 of the limit at default accuracy);
        the value used in M is clamped, so the moment never sees the excess.

        One system covers all quads, one kernel call for all of them;
        n Python LeafSystems would multiply the per-step Python overhead by n,
        which dominates simulation time for n = 16.
        """

        def _construct(self, quads, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.quads = list(quads)
            n = len(self.quads)
            if n < 1:
                raise ValueError("AttitudePid: need at least one quad")
            self.n = n
            self.layout = StateLayout(n, quad_attitudes=True)
            # Every gain and limit is checked here, where the error can name the field; the
            # law itself is pid_kernel.pid (compiled for floats, the same source in Python for
            # AutoDiffXd) on the packed values.
            for name, get in (("attitude_pid.kp", lambda q: q.attitude_pid.kp),
                              ("attitude_pid.ki", lambda q: q.attitude_pid.ki),
                              ("attitude_pid.kd", lambda q: q.attitude_pid.kd),
                              ("attitude_pid.integral_limit",
                               lambda q: q.attitude_pid.integral_limit),
                              ("max_moment", lambda q: q.max_moment)):
                _per_quad(self.quads, get, name)
            self._pp = pid_kernel.pack_pid_params(self.quads)
            # Every quad's gains and limits (pid_kernel.pack_pid_params), a numeric
            # parameter: SetGains flies other onboard gains in a built Diagram's Context.
            self._gains = self.DeclareNumericParameter(BasicVector_[T](self._pp))
            self._is_float = T is float
            if self._is_float:
                pid_kernel.compiled_pid()       # compile or load now, never mid-flight
            self._commands = self.DeclareVectorInputPort("commands", 4 * n)
            self._plant_state = self.DeclareVectorInputPort("plant_state", self.layout.size)
            self.DeclareContinuousState(3 * n)
            self.DeclareVectorOutputPort(
                "thrust_moment", 4 * n, self._calc_thrust_moment,
                prerequisites_of_calc={self._commands.ticket(), self._plant_state.ticket(),
                                       self.xc_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.quads, converter=converter)

        def SetGains(self, context, quads, ground_scales=None):
            """Fly the onboard gains and limits of ``quads`` (QuadParams, one per quad) in
            ``context``; ground_scales: the thrust_scale the ground believes each has
            (pid_kernel.pack_pid_params; None: theirs)."""
            if len(quads) != self.n:
                raise ValueError(f"AttitudePid.SetGains: {self.n} quads, got {len(quads)}")
            context.get_mutable_numeric_parameter(self._gains).SetFromVector(
                pid_kernel.pack_pid_params(quads, ground_scales))

        def _law(self, context):
            """(thrust_moment (4n), integral rates (3n)) from pid_kernel.pid at this context."""
            x = self._plant_state.Eval(context)
            cmd = self._commands.Eval(context)
            integ = context.get_continuous_state_vector().CopyToVector()
            n, L = self.n, self.layout
            pp = context.get_numeric_parameter(self._gains).get_value()
            if not self._is_float:
                pp = np.array([a.value() for a in pp], float)    # no gradient in the gains
            args = (pp, n, L["quat"].start, L["Omega"].start)
            if self._is_float:
                tm, dinteg = np.empty(4 * n), np.empty(3 * n)
                pid_kernel.compiled_pid()(np.require(x, float, "C"), np.require(cmd, float, "C"),
                                      integ, *args, tm, dinteg)
            else:
                tm, dinteg = np.empty(4 * n, dtype=object), np.empty(3 * n, dtype=object)
                pid_kernel.python_pid()(x, cmd, integ, *args, tm, dinteg)
            return tm, dinteg

        def _calc_thrust_moment(self, context, output):
            output.SetFromVector(self._law(context)[0])

        def DoCalcTimeDerivatives(self, context, derivatives):
            derivatives.get_mutable_vector().SetFromVector(self._law(context)[1])

    return Impl


AttitudePid = AttitudePid_[None]
