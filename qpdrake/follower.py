"""The ground-side controllers: the leader's pilot model and the followers' PAC + CAC.

Both read the vehicles' measured state (the PayloadQuadsPlant state layout) and
output attitude commands [roll_d, pitch_d, yaw_d, thrust_d] per quad, the
format the onboard AttitudePid takes.

FollowerController (a Diagram):
    measured_state -> FollowerErrors -> (PAC MatrixGain) + (CAC MatrixGain)
                   -> + u_ie -> ThrustToAttitude -> commands (4 (n-1))
LeaderPilotModel: measured_state, target -> PD -> ThrustToAttitude -> commands (4)
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain
from pydrake.systems.scalar_conversion import TemplateSystem

from . import dynamics
from ._math import cross, vee
from .hover import hover_equilibrium
from .state import StateLayout
from .thrust_map import ThrustToAttitude


def _error_size(n):
    return 6 + 4 * (n - 1)


@TemplateSystem.define("FollowerErrors_", T_list=(float, AutoDiffXd))
def FollowerErrors_(T):

    class Impl(LeafSystem_[T]):
        """Online errors on SO(3) and S^2 (DESIGN.md section 2) about level hover.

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


@TemplateSystem.define("LeaderPd_", T_list=(float, AutoDiffXd))
def LeaderPd_(T):

    class Impl(LeafSystem_[T]):
        """The leader's thrust vector from a PD pilot model (gains.LeaderModel).

        Inputs: ``measured_state`` (plant layout), ``target`` (3, payload target, m, world).
        Output ``thrust_vector`` (3, N, world): u_1e - kp (p - p*) - kd p', where p is
        the leader's position (p* = target + rho_1 + l_1 e3) or the payload's (p* = target).
        """

        def _construct(self, params, leader, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params, self.leader = params, leader
            self._p = params.arrays()
            a = self._p
            m_total = a["m0"] + a["m"].sum()
            w = np.asarray(leader.natural_frequency, float)
            self._kp = m_total * w**2
            self._kd = 2 * np.asarray(leader.damping, float) * w * m_total
            self._u_hover = hover_equilibrium(params, check_thrust_limits=False).thrust_vectors[0]
            self._offset = a["rho"][0] + a["l"][0] * np.array([0.0, 0.0, 1.0])
            if leader.feedback not in ("leader_position", "payload_position"):
                raise ValueError("leader.feedback: expected 'leader_position' or "
                                 f"'payload_position', got {leader.feedback!r}")
            self.layout = StateLayout(params.n, quad_attitudes=True)
            self.DeclareVectorInputPort("measured_state", self.layout.size)
            self.DeclareVectorInputPort("target", 3)
            self.DeclareVectorOutputPort("thrust_vector", 3, self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.leader, converter=converter)

        def _calc(self, context, output):
            st = self.layout.unpack(self.get_input_port(0).Eval(context))
            target = self.get_input_port(1).Eval(context)
            if self.leader.feedback == "leader_position":
                p = dynamics.quad_positions(self._p, st)[0]
                v = dynamics.quad_velocities(self._p, st)[0]
                target = target + self._offset
            else:
                p, v = st.x0, st.v0
            output.SetFromVector(self._u_hover - self._kp * (p - target) - self._kd * v)

    return Impl


LeaderPd = LeaderPd_[None]


def make_leader_pilot(params, leader, thrust_map="small_angle"):
    """The modelled person on the leader as a Diagram: inputs ``measured_state``, ``target``
    (payload target, m); output ``commands`` (4) for quad 0."""
    hover = hover_equilibrium(params, check_thrust_limits=False)
    builder = DiagramBuilder()
    pd = builder.AddNamedSystem("pd", LeaderPd(params, leader))
    to_attitude = builder.AddNamedSystem(
        "thrust_to_attitude", ThrustToAttitude(params.quads[:1], hover.thrusts[:1], mode=thrust_map))
    builder.Connect(pd.get_output_port(), to_attitude.get_input_port())
    builder.ExportInput(pd.get_input_port(0), "measured_state")
    builder.ExportInput(pd.get_input_port(1), "target")
    builder.ExportOutput(to_attitude.get_output_port(), "commands")
    diagram = builder.Build()
    diagram.set_name("leader_pilot")
    return diagram
