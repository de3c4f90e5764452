"""The leader's pilot model: a person flying quad 0 toward a target, modelled as a PD law.

    measured_state, target -> LeaderPd (PD law, then ThrustToAttitude's map) -> commands (4)

It reads the vehicles' measured state (the PayloadQuadsPlant layout) and outputs the
attitude command [roll_d, pitch_d, yaw_d, thrust_d] the onboard AttitudePid takes.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from ..model.hover import hover_equilibrium
from ..model.state import StateLayout
from . import ground_kernel
from .thrust_map import ThrustToAttitude


@TemplateSystem.define("LeaderPd_", T_list=(float, AutoDiffXd))
def LeaderPd_(T):

    class Impl(LeafSystem_[T]):
        """The person on the leader as a PD pilot model (gains.LeaderModel) and the thrust
        map to the drone's attitude command, in one system (one callback per frame).

        Inputs: ``measured_state`` (plant layout), ``target`` (3, payload target, m, world).
        Output ``thrust_vector`` (3, N, world): u_1e - kp (p - p*) - kd p', where p is
        the leader's position (p* = target + rho_1 + l_1 e3) or the payload's (p* = target),
        kp = m_total w^2, kd = 2 zeta w m_total.
        Output ``commands`` (4): that thrust vector through ThrustToAttitude's map.
        Both laws are control.ground_kernel's.
        """

        def _construct(self, params, leader, thrust_map="small_angle", converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params, self.leader, self.thrust_map = params, leader, thrust_map
            a = params.arrays()
            m_total = a["m0"] + a["m"].sum()
            w = np.broadcast_to(np.asarray(leader.natural_frequency, float), (3,))
            zeta = np.broadcast_to(np.asarray(leader.damping, float), (3,))
            self._kp = np.ascontiguousarray(m_total * w**2)
            self._kd = np.ascontiguousarray(2 * zeta * w * m_total)
            hover = hover_equilibrium(params, check_thrust_limits=False)
            self._u_hover = np.ascontiguousarray(hover.thrust_vectors[0], float)
            self._rho = np.ascontiguousarray(a["rho"][0], float)
            self._length = float(a["l"][0])
            if leader.feedback not in ("leader_position", "payload_position"):
                raise ValueError("leader.feedback: expected 'leader_position' or "
                                 f"'payload_position', got {leader.feedback!r}")
            self._by_leader = leader.feedback == "leader_position"
            self._map = ThrustToAttitude(params.quads[:1], hover.thrusts[:1], mode=thrust_map)
            k = ground_kernel.functions(T is float)
            self._thrust, self._attitude = k["leader_thrust"], k["attitude_commands"]
            self.layout = StateLayout(params.n, quad_attitudes=True)
            self.DeclareVectorInputPort("measured_state", self.layout.size)
            self.DeclareVectorInputPort("target", 3)
            inputs = {self.all_input_ports_ticket()}
            self.DeclareVectorOutputPort("thrust_vector", 3, self._calc_thrust,
                                         prerequisites_of_calc=inputs)
            self.DeclareVectorOutputPort("commands", 4, self._calc_commands,
                                         prerequisites_of_calc=inputs)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.leader, other.thrust_map,
                            converter=converter)

        def thrust_at(self, x, target):
            """The law's thrust vector (3, N, world) at measured state x toward ``target``."""
            dt = np.result_type(x.dtype, target.dtype)
            u = np.empty(3, dtype=dt)
            self._thrust(x, self.params.n, target, self._rho, self._length, self._u_hover,
                         self._kp, self._kd, self._by_leader, u, np.empty(15, dtype=dt))
            return u

        def commands_at(self, x, target):
            """The law's attitude command (4) at measured state x toward ``target`` (m):
            what the ``commands`` port gives; the landing phase flies the leader with it."""
            u = self.thrust_at(x, target)
            out = np.empty(4, dtype=u.dtype)
            self._attitude(u, 1, *self._map.map_args, out)
            return out

        def _inputs(self, context):
            return self.get_input_port(0).Eval(context), self.get_input_port(1).Eval(context)

        def _calc_thrust(self, context, output):
            output.SetFromVector(self.thrust_at(*self._inputs(context)))

        def _calc_commands(self, context, output):
            output.SetFromVector(self.commands_at(*self._inputs(context)))

    return Impl


LeaderPd = LeaderPd_[None]


def make_leader_pilot(params, leader, thrust_map="small_angle"):
    """The modelled person on the leader as a Diagram: inputs ``measured_state``, ``target``
    (payload target, m); output ``commands`` (4) for quad 0."""
    builder = DiagramBuilder()
    pd = builder.AddNamedSystem("pd", LeaderPd(params, leader, thrust_map))
    builder.ExportInput(pd.get_input_port(0), "measured_state")
    builder.ExportInput(pd.get_input_port(1), "target")
    builder.ExportOutput(pd.GetOutputPort("commands"), "commands")
    diagram = builder.Build()
    diagram.set_name("leader_pilot")
    return diagram
