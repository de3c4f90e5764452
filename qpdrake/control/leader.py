"""The leader's pilot model: a person flying quad 0 toward a target, modelled as a PD law.

    measured_state, target -> LeaderPd -> ThrustToAttitude -> commands (4)

It reads the vehicles' measured state (the PayloadQuadsPlant layout) and outputs the
attitude command [roll_d, pitch_d, yaw_d, thrust_d] the onboard AttitudePid takes.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from ..model import dynamics
from ..model.hover import hover_equilibrium
from ..model.state import StateLayout
from .thrust_map import ThrustToAttitude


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
