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


def _error_size(n):
    return 6 + 4 * (n - 1)


@TemplateSystem.define("FollowerErrors_", T_list=(float, AutoDiffXd))
def FollowerErrors_(T):

    class Impl(LeafSystem_[T]):
        """Online errors on SO(3) and S^2 (docs/linearization.md) about level hover.

        Input ``measured_state``: PayloadQuadsPlant state layout (thrust-moment mode).
        Output ``errors`` (6 + 4(n-1)): [e_R0 (rad), e_Omega0 (rad/s), then per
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
            self.DeclareVectorOutputPort("errors", _error_size(n), self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.n, converter=converter)

        def _calc(self, context, output):
            st = self.layout.unpack(self.get_input_port().Eval(context))
            R0 = st.R0
            e_R = 0.5 * vee(R0 - R0.T)
            q_d = np.array([0.0, 0.0, -1.0])
            e_q = cross(q_d, st.q[1:])
            per = np.concatenate([e_q[:, :2], st.omega[1:, :2]], axis=1).ravel()
            output.SetFromVector(np.concatenate([e_R, st.Omega0, per]))

    return Impl


FollowerErrors = FollowerErrors_[None]


def pac_cac_matrices(gains, n):
    """PAC (3(n-1) x 6, on [e_R0, e_Omega0]) and CAC (3(n-1) x 4(n-1)) gains on the errors."""
    f = n - 1
    pac = np.zeros((3 * f, 6))
    cac = np.zeros((3 * f, 4 * f))
    for j in range(f):
        rows = slice(3 * j, 3 * j + 3)
        pac[rows, 0:3] = gains.K_eta0[j]
        pac[rows, 3:6] = gains.K_eta0dot[j]
        cac[rows, 4 * j:4 * j + 2] = gains.K_xi[j]
        cac[rows, 4 * j + 2:4 * j + 4] = gains.K_xidot[j]
    return pac, cac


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
    sel_pac = np.hstack([np.identity(6), np.zeros((6, 4 * (n - 1)))])
    sel_cac = np.hstack([np.zeros((4 * (n - 1), 6)), np.identity(4 * (n - 1))])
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
