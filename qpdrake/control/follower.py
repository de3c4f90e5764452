"""The followers' ground-side controller: PAC + CAC (the leader's pilot model is leader.py).

It reads the vehicles' measured state (the PayloadQuadsPlant state layout) and
output attitude commands [roll_d, pitch_d, yaw_d, thrust_d] per quad, the
format the onboard AttitudePid takes.

FollowerController (the Diagram ``follower_controller``, its blocks by name):

    measured_state -> errors (FollowerErrors) -> error_split (Demultiplexer)
        payload errors e_R0, e_Omega0 (6) ------------> PAC     (MatrixGain, 3(n-1) x 6)
        follower j's C^T e_q, C^T e_omega (4) --------> CAC[j]  (MatrixGain, 3 x 4)
    u_id (Adder) = u_ie (ConstantVectorSource) + PAC + cac_stack (Multiplexer of the CAC[j])
        -> thrust_to_attitude (ThrustToAttitude) -> commands (4 (n-1))

The gain blocks hold -K (error_gain, split by ErrorLayout), so their outputs are the
thrust corrections themselves and the picture reads as the paper's u_id = u_ie - PAC - CAC.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import (Adder, ConstantVectorSource, Demultiplexer, MatrixGain,
                                        Multiplexer)
from pydrake.systems.scalar_conversion import TemplateSystem

from ..model.hover import hover_equilibrium
from ..model.state import StateLayout
from . import ground_kernel
from .thrust_map import ThrustToAttitude


class ErrorLayout:
    """Slices of the followers' online error vector (FollowerErrors ``errors``; rad, rad/s).

        e_R0 (3)  e_Omega0 (3)  |  per follower j = 0..n-2 (quad j+1): C^T e_q (2)  C^T e_omega (2)

    ``payload`` is what PAC reads, ``follower(j)`` what CAC[j] reads.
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

    def follower(self, j):
        """Slice of follower j's own 4 errors, [C^T e_q, C^T e_omega]."""
        return slice(self.e_q(j).start, self.e_omega(j).stop)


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
            self._size = ErrorLayout(n).size     # kept: _calc runs every frame
            self.DeclareVectorInputPort("measured_state", self.layout.size)
            # Depends on the input only (not time), so Drake caches it between mocap frames.
            self.DeclareVectorOutputPort("errors", self._size, self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.n, other.axis, converter=converter)

        def _calc(self, context, output):
            x = self.get_input_port().Eval(context)
            e = np.empty(self._size, dtype=x.dtype)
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


def make_follower_controller(params, gains, thrust_map="small_angle", enabled=True):
    """The followers' ground-side controller as a Diagram (blocks in the module docstring).

    Ports: input ``measured_state`` (plant layout); output ``commands`` (4 (n-1)): [roll_d,
    pitch_d, yaw_d (rad), thrust_d (N)] for quads 1..n-1. enabled=False holds hover thrust
    and level attitude (the paper's uncontrolled case): the same blocks with zero gains.
    """
    n = params.n
    if n < 2:
        raise ValueError("make_follower_controller: n = 1 has no followers")
    E = ErrorLayout(n)
    K = error_gain(gains, n) if enabled else np.zeros((3 * E.num_followers, E.size))
    hover = hover_equilibrium(params, check_thrust_limits=False)
    builder = DiagramBuilder()
    errors = builder.AddNamedSystem("errors", FollowerErrors(n, gains.invariant_axis))
    parts = [E.payload] + [E.follower(j) for j in range(E.num_followers)]
    split = builder.AddNamedSystem("error_split", Demultiplexer(
        [part.stop - part.start for part in parts]))
    builder.Connect(errors.get_output_port(), split.get_input_port())
    # PAC: every follower's push against the payload's attitude error (K_eta0, K_eta0dot).
    pac = builder.AddNamedSystem("PAC", MatrixGain(-K[:, E.payload]))
    builder.Connect(split.get_output_port(0), pac.get_input_port())
    # CAC[j]: follower j's push against its own cable's error (K_xi, K_xidot); stacked in
    # quad order so the Adder sees one 3(n-1) vector. K_err is zero outside PAC's columns
    # and these diagonal blocks (no follower reads another's cable), so PAC + CAC = K_err e.
    cac = [builder.AddNamedSystem(f"CAC[{j}]", MatrixGain(-K[3 * j:3 * j + 3, E.follower(j)]))
           for j in range(E.num_followers)]
    stack = builder.AddNamedSystem("cac_stack", Multiplexer([3] * E.num_followers))
    for j, block in enumerate(cac):
        builder.Connect(split.get_output_port(1 + j), block.get_input_port())
        builder.Connect(block.get_output_port(), stack.get_input_port(j))
    u_ie = builder.AddNamedSystem("u_ie", ConstantVectorSource(hover.thrust_vectors[1:].ravel()))
    u_id = builder.AddNamedSystem("u_id", Adder(3, 3 * E.num_followers))
    for k, part in enumerate((u_ie, pac, stack)):
        builder.Connect(part.get_output_port(), u_id.get_input_port(k))
    to_attitude = builder.AddNamedSystem("thrust_to_attitude", ThrustToAttitude(
        params.quads[1:], hover.thrusts[1:], mode=thrust_map))
    builder.Connect(u_id.get_output_port(), to_attitude.get_input_port())
    builder.ExportInput(errors.get_input_port(), "measured_state")
    builder.ExportOutput(to_attitude.get_output_port(), "commands")
    diagram = builder.Build()
    diagram.set_name("follower_controller")
    return diagram
