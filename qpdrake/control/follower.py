"""The followers' ground-side controller: PAC + CAC (the leader's pilot model is leader.py).

It reads the vehicles' measured state (the PayloadQuadsPlant state layout) and
output attitude commands [roll_d, pitch_d, yaw_d, thrust_d] per quad, the
format the onboard AttitudePid takes.

FollowerController (a Diagram):
    measured_state -> FollowerErrors -> (PAC MatrixGain) + (CAC MatrixGain)
                   -> + u_ie -> ThrustToAttitude -> commands (4 (n-1))
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain
from pydrake.systems.scalar_conversion import TemplateSystem

from ..model.linalg import cross, vee
from ..model.hover import hover_equilibrium
from ..model.state import StateLayout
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

        def _construct(self, n, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.n = n
            self.layout = StateLayout(n, quad_attitudes=True)
            self.DeclareVectorInputPort("measured_state", self.layout.size)
            # Depends on the input only (not time), so Drake caches it between mocap frames.
            self.DeclareVectorOutputPort("errors", ErrorLayout(n).size, self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.n, converter=converter)

        def _calc(self, context, output):
            st = self.layout.unpack(self.get_input_port().Eval(context))
            R0 = st.R0
            e_R = 0.5 * vee(R0 - R0.T)
            q_d = np.array([0.0, 0.0, -1.0])
            e_q = cross(q_d, st.q[1:])
            # Interleaved per follower, in ErrorLayout's order: [e_q (2), e_omega (2)] each.
            per = np.concatenate([e_q[:, :2], st.omega[1:, :2]], axis=1).ravel()
            output.SetFromVector(np.concatenate([e_R, st.Omega0, per]))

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


def pac_cac_matrices(gains, n):
    """PAC (on ErrorLayout.payload) and CAC (on ErrorLayout.followers) gains, N/rad, N s/rad."""
    E = ErrorLayout(n)
    K = error_gain(gains, n)
    return K[:, E.payload], K[:, E.followers]


def make_follower_controller(params, gains, thrust_map="small_angle", enabled=True):
    """The followers' ground-side controller as a Diagram (see the module docstring).

    Ports: input ``measured_state``; output ``commands`` (4 (n-1)) for quads 1..n-1.
    enabled=False holds hover thrust and level attitude (the paper's uncontrolled case).
    """
    n = params.n
    hover = hover_equilibrium(params, check_thrust_limits=False)
    builder = DiagramBuilder()
    errors = builder.AddNamedSystem("errors", FollowerErrors(n))
    pac, cac = pac_cac_matrices(gains, n)
    if not enabled:
        pac, cac = 0 * pac, 0 * cac
    E = ErrorLayout(n)
    sel_pac = np.identity(E.size)[E.payload]
    sel_cac = np.identity(E.size)[E.followers]
    # du_i = -(PAC + CAC): the minus sign lives in the gain blocks.
    pac_block = builder.AddNamedSystem("pac", MatrixGain(-pac @ sel_pac))
    cac_block = builder.AddNamedSystem("cac", MatrixGain(-cac @ sel_cac))
    u_hover = builder.AddNamedSystem("hover_thrust",
                                     ConstantVectorSource(hover.thrust_vectors[1:].ravel()))
    total = builder.AddNamedSystem("u_id", Adder(3, 3 * (n - 1)))
    to_attitude = builder.AddNamedSystem(
        "thrust_to_attitude", ThrustToAttitude(params.quads[1:], hover.thrusts[1:], mode=thrust_map))
    for block in (pac_block, cac_block):
        builder.Connect(errors.get_output_port(), block.get_input_port())
    builder.Connect(pac_block.get_output_port(), total.get_input_port(0))
    builder.Connect(cac_block.get_output_port(), total.get_input_port(1))
    builder.Connect(u_hover.get_output_port(), total.get_input_port(2))
    builder.Connect(total.get_output_port(), to_attitude.get_input_port())
    builder.ExportInput(errors.get_input_port(), "measured_state")
    builder.ExportOutput(to_attitude.get_output_port(), "commands")
    diagram = builder.Build()
    diagram.set_name("follower_controller")
    return diagram
