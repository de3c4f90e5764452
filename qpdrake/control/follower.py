"""The followers' ground-side controller: PAC + CAC (the leader's pilot model is leader.py).

It reads the vehicles' measured state (the PayloadQuadsPlant state layout) and
output attitude commands [roll_d, pitch_d, yaw_d, thrust_d] per quad, the
format the onboard AttitudePid takes.

FollowerController (a Diagram around one FollowerLaw, so one callback per frame):
    measured_state -> errors (FollowerErrors' law) -> u_ie - (PAC + CAC) errors
                   -> ThrustToAttitude's map -> commands (4 (n-1))
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from ..model.hover import hover_equilibrium
from ..model.state import StateLayout
from . import ground_kernel
from .thrust_map import ThrustToAttitude


class ErrorLayout:
    """Slices of the followers' online error vector (FollowerErrors ``errors``; rad, rad/s).

        e_R0 (3)  e_Omega0 (3)  |  per follower j = 0..n-2 (quad j+1): C^T e_q (2)  C^T e_omega (2)

    ``payload`` is what PAC reads, ``followers`` what CAC reads.
    """

    def __init__(self, n):
        self.n = n
        self.num_followers = n - 1
        self.e_R0 = slice(0, 3)
        self.e_Omega0 = slice(3, 6)
        self.payload = slice(0, 6)
        self.size = 6 + 4 * self.num_followers
        self.followers = slice(6, self.size)

    def _part(self, j, offset):
        """Slice of 2 entries at ``offset`` in follower j's block of 4."""
        if not 0 <= j < self.num_followers:
            raise IndexError(f"ErrorLayout: follower {j} out of range for n = {self.n}")
        start = self.followers.start + 4 * j + offset
        return slice(start, start + 2)

    def e_q(self, j):
        """Slice of follower j's C^T e_q (2, rad); follower j is quad j + 1."""
        return self._part(j, 0)

    def e_omega(self, j):
        """Slice of follower j's C^T e_omega (2, rad/s)."""
        return self._part(j, 2)


def _unit_axis(axis):
    """axis (3) as a unit float array, or zeros when it is (near) zero: no invariant axis."""
    a = np.asarray(axis, float).reshape(3)
    norm = np.linalg.norm(a)
    if not np.isfinite(norm):
        raise ValueError(f"invariant_axis: must be 3 finite numbers, got {axis!r}")
    return np.ascontiguousarray(a / norm if norm > 0.5 else np.zeros(3))


@TemplateSystem.define("FollowerErrors_", T_list=(float, AutoDiffXd))
def FollowerErrors_(T):

    class Impl(LeafSystem_[T]):
        """Online errors on SO(3) and S^2 (docs/linearization.md) about level hover.

        Input ``measured_state``: PayloadQuadsPlant state layout (thrust-moment mode).
        Output ``errors`` (ErrorLayout): [e_R0 (rad), e_Omega0 (rad/s), then per
        follower C^T e_q_i (rad), C^T e_omega_i (rad/s)] with R0d = I, q_di = -e3
        and zero desired rates: e_R0 = 1/2 (R0 - R0^T)^vee, e_Omega0 = Omega0,
        e_q_i = hat(q_di) q_i, e_omega_i = omega_i. To first order these are the
        minimal coordinates eta0, eta0', s_i, s_i' of linearize.py.
        """

        def _construct(self, n, axis=(0.0, 0.0, 0.0), converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.n = n
            # The payload axis whose spin the errors leave out (zeros: none).
            self.axis = _unit_axis(axis)
            self.layout = StateLayout(n, quad_attitudes=True)
            self._kernel = ground_kernel.functions(T is float)["follower_errors"]
            self.DeclareVectorInputPort("measured_state", self.layout.size)
            # Depends on the input only (not time), so Drake caches it between mocap frames.
            self.DeclareVectorOutputPort("errors", ErrorLayout(n).size, self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.n, other.axis, converter=converter)

        def _calc(self, context, output):
            x = self.get_input_port().Eval(context)
            e = np.empty(ErrorLayout(self.n).size, dtype=x.dtype)
            self._kernel(x, self.n, self.axis, e, np.empty(15, dtype=x.dtype))
            output.SetFromVector(e)

    return Impl


FollowerErrors = FollowerErrors_[None]


def error_gain(gains, n):
    """K_err (3(n-1) x ErrorLayout(n).size; N/rad, N s/rad): du_f = -K_err errors."""
    E = ErrorLayout(n)
    K = np.zeros((3 * E.num_followers, E.size))
    for j in range(E.num_followers):
        rows = slice(3 * j, 3 * j + 3)
        K[rows, E.e_R0] = gains.K_eta0[j]
        K[rows, E.e_Omega0] = gains.K_eta0dot[j]
        K[rows, E.e_q(j)] = gains.K_xi[j]
        K[rows, E.e_omega(j)] = gains.K_xidot[j]
    return K


@TemplateSystem.define("FollowerLaw_", T_list=(float, AutoDiffXd))
def FollowerLaw_(T):

    class Impl(LeafSystem_[T]):
        """The followers' whole ground-side law in one system (one callback per frame):
        FollowerErrors, u_id = u_ie - K_err errors (PAC + CAC), then ThrustToAttitude, all
        through control.ground_kernel.

        Input ``measured_state`` (plant layout); output ``commands`` (4 (n-1)): [roll_d,
        pitch_d, yaw_d (rad), thrust_d (N)] for quads 1..n-1.
        """

        def _construct(self, params, K, thrust_map="small_angle", axis=(0.0, 0.0, 0.0),
                       converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params, self.n = params, params.n
            self.K = np.ascontiguousarray(K, dtype=float)
            # The payload axis whose spin the errors leave out (zeros: none).
            self.axis = _unit_axis(axis)
            self.thrust_map = thrust_map
            hover = hover_equilibrium(params, check_thrust_limits=False)
            self._u_hover = np.ascontiguousarray(hover.thrust_vectors[1:].ravel())
            # ThrustToAttitude checks the quads' limits and packs the map's arguments.
            self._map = ThrustToAttitude(params.quads[1:], hover.thrusts[1:], mode=thrust_map)
            self._kernel = ground_kernel.functions(T is float)["follower_commands"]
            E = ErrorLayout(self.n)
            if self.K.shape != (3 * E.num_followers, E.size):
                raise ValueError(f"FollowerLaw: K must be {3 * E.num_followers} x {E.size}, "
                                 f"got {self.K.shape}")
            layout = StateLayout(self.n, quad_attitudes=True)
            self.DeclareVectorInputPort("measured_state", layout.size)
            self.DeclareVectorOutputPort("commands", 4 * E.num_followers, self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.K, other.thrust_map, other.axis,
                            converter=converter)

        def _calc(self, context, output):
            x = self.get_input_port().Eval(context)
            n, dt = self.n, x.dtype
            out = np.empty(4 * (n - 1), dtype=dt)
            self._kernel(x, n, self.axis, self.K, self._u_hover, *self._map.map_args, out,
                         np.empty(self.K.shape[1], dtype=dt), np.empty(3 * (n - 1), dtype=dt),
                         np.empty(15, dtype=dt))
            output.SetFromVector(out)

    return Impl


FollowerLaw = FollowerLaw_[None]


def make_follower_controller(params, gains, thrust_map="small_angle", enabled=True):
    """The followers' ground-side controller as a Diagram around one FollowerLaw.

    Ports: input ``measured_state``; output ``commands`` (4 (n-1)) for quads 1..n-1.
    enabled=False holds hover thrust and level attitude (the paper's uncontrolled case).
    """
    K = error_gain(gains, params.n)
    builder = DiagramBuilder()
    law = builder.AddNamedSystem("law", FollowerLaw(params, K if enabled else 0.0 * K,
                                                    thrust_map, gains.invariant_axis))
    builder.ExportInput(law.get_input_port(), "measured_state")
    builder.ExportOutput(law.get_output_port(), "commands")
    diagram = builder.Build()
    diagram.set_name("follower_controller")
    return diagram
