"""PayloadQuadsPlant: n quadrotors carrying one rigid payload on taut massless cables.

A Drake LeafSystem, templated on the scalar type (float, AutoDiffXd)
through TemplateSystem, so Drake can convert it for linearization. The
equations of motion live in kernel.py (compiled for float, the same source run
as Python for AutoDiffXd); this file only wires them to ports.

Two input modes share those equations:
  - "thrust_moment" (the flying model): input port ``thrust_moment`` (4n) =
    [f_i (N), M_i (N m, quad body frame)] per quad; quad attitudes are states.
  - "thrust_vector" (the paper's design model): input port ``thrust_vector``
    (3n) = inertial thrust vectors u_i (N); no quad attitude states.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from . import dynamics, kernel
from .hover import hover_equilibrium
from .hybrid import HybridCables
from .state import PlantState, StateLayout

INPUT_MODES = ("thrust_moment", "thrust_vector")


# float and AutoDiffXd only: the 6x6 solve has no useful symbolic form, and
# leaving Expression out tells Drake to trust the declared port prerequisites
# for direct feedthrough instead of probing the system symbolically.
@TemplateSystem.define("PayloadQuadsPlant_", T_list=(float, AutoDiffXd))
def PayloadQuadsPlant_(T):

    class Impl(LeafSystem_[T]):
        """n quads + cables + rigid payload (see the module docstring for ports)."""

        def _construct(self, params, input_mode="thrust_moment", stabilization_rate=10.0,
                       hybrid=False, floor=None, floor_z=0.0, wind_input=False,
                       converter=None):
            LeafSystem_[T].__init__(self, converter)
            if input_mode not in INPUT_MODES:
                raise ValueError(f"input_mode: expected one of {INPUT_MODES}, got {input_mode!r}")
            params.validate()
            self.params = params
            self.input_mode = input_mode
            # Rate (1/s) pulling stored quaternions / cable vectors back to unit length.
            self.stabilization_rate = float(stabilization_rate)
            self._p = params.arrays()
            n = params.n
            self.n = n
            self.layout = StateLayout(n, quad_attitudes=(input_mode == "thrust_moment"))
            self._quad_attitudes = self.layout.quad_attitudes
            self._prm = kernel.pack_params(self._p)
            # Float path: buffers reused by every evaluation (the kernel fills them and
            # Drake copies them out before the call returns), so the hot path allocates
            # nothing; AutoDiffXd evaluations allocate object arrays instead.
            self._is_float = T is float
            if self._is_float:
                # Compile (or load numba's disk cache) now, while the plant is built, never
                # in the first step of a realtime loop (hwsim would stall at take-off).
                kernel.compiled()
                if hybrid or floor is not None or kernel.has_drag(self._prm, n):
                    kernel.compiled_hybrid()
            self._xdot = np.empty(self.layout.size)
            self._tension = np.empty(n)
            self._work = np.empty(kernel.work_size(n))
            # The world the equations fly (masses, inertias, cables, attachments, drag:
            # kernel.pack_params), a numeric parameter, as MultibodyPlant keeps its masses:
            # SetWorld gives a built plant another world in its Context, no rebuild.
            self._world = self.DeclareNumericParameter(BasicVector_[T](self._prm))
            self.DeclareContinuousState(self.layout.size)
            # hybrid: cables may go slack and jerk taut again (model/hybrid.py); floor: a
            # FloorContact (model/floor.py) or None, at height floor_z (m). Neither:
            # today's taut model exactly.
            self.hybrid, self.floor, self.floor_z = bool(hybrid), floor, float(floor_z)
            self._env = floor.env(floor_z) if floor is not None else np.zeros(kernel.ENV_SIZE)
            self._all_taut = np.ones(n)
            self._cables = None         # HybridCables, once the ports below exist
            width = 4 if input_mode == "thrust_moment" else 3
            # [f_i, M_i] per quad (N, N m body) or u_i per quad (N, world).
            self._u_port = self.DeclareVectorInputPort(input_mode, width * n)
            self._u_index = self._u_port.get_index()
            # With wind_input: the air's velocity, m/s, world (3), still air when not
            # connected (model/wind.py's Wind drives it); only drag feels it. Off by
            # default so the plant keeps one input port (get_input_port()).
            self.wind_input = bool(wind_input)
            self._wind_index = None
            if self.wind_input:
                self._wind_index = self.DeclareVectorInputPort("wind_velocity", 3).get_index()
            self._has_drag = kernel.has_drag(self._prm, n)
            state_only = {self.all_state_ticket()}
            # Full state vector, layout in state.py.
            self.DeclareVectorOutputPort("state", self.layout.size, self._calc_state,
                                         prerequisites_of_calc=state_only)
            # [x0 (m, world), quat0 (w, x, y, z, unit)] of the payload.
            self.DeclareVectorOutputPort("payload_pose", 7, self._calc_payload_pose,
                                         prerequisites_of_calc=state_only)
            # x_i, m, world, 3 per quad.
            self.DeclareVectorOutputPort("quad_positions", 3 * n, self._calc_quad_positions,
                                         prerequisites_of_calc=state_only)
            # Unit q_i (quad -> attachment), world, 3 per cable.
            self.DeclareVectorOutputPort("cable_directions", 3 * n, self._calc_cable_dirs,
                                         prerequisites_of_calc=state_only)
            # T_i, N, one per cable; negative where the cable would go slack.
            self.DeclareVectorOutputPort("cable_tensions", n, self._calc_tensions)
            # 1.0 where T_i < 0 (taut model invalid), else 0.0, one per cable.
            self.DeclareVectorOutputPort("slack_cables", n, self._calc_slack)
            # Total mechanical energy E (J), docs/dynamics.md.
            self.DeclareVectorOutputPort("energy", 1, self._calc_energy,
                                         prerequisites_of_calc=state_only)
            if self.hybrid:
                self._cables = HybridCables(self)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.input_mode, other.stabilization_rate,
                            other.hybrid, other.floor, other.floor_z, other.wind_input,
                            converter=converter)

        # --- the world ----------------------------------------------------

        def SetWorld(self, context, params):
            """Fly ``params`` (SystemParams of this plant's n quads) in ``context``: its
            masses, inertias, cables, attachments and drag. Whether there is any drag at all
            is fixed when the plant is built (it decides whether the wind input is read)."""
            if params.n != self.n:
                raise ValueError(f"PayloadQuadsPlant.SetWorld: the plant has {self.n} quads, "
                                 f"the world {params.n}")
            prm = kernel.pack_params(params.arrays())
            if kernel.has_drag(prm, self.n) != self._has_drag:
                raise ValueError("PayloadQuadsPlant.SetWorld: truth.drag_scale: this plant "
                                 "was built " + ("with" if self._has_drag else "without") +
                                 " air drag; build one for the other world")
            context.get_mutable_numeric_parameter(self._world).SetFromVector(prm)

        def world(self, context):
            """The packed world (kernel.pack_params) the context flies, as floats."""
            v = context.get_numeric_parameter(self._world).get_value()
            if self._is_float:
                return v
            # AutoDiffXd copies linearize about the state and input; no gradient is taken
            # with respect to the world.
            return np.array([a.value() for a in v], float)

        def world_arrays(self, context):
            """The context's world as SystemParams.arrays()'s dict (model.dynamics)."""
            return kernel.unpack_params(self.world(context), self.n)

        # --- state access -------------------------------------------------

        def SetState(self, context, state, taut=None):
            """Write a PlantState into the context's continuous state, and its cable modes
            (``taut`` (n) or state.taut; default all taut) into the hybrid plant's."""
            if state.R is not None and not self.layout.quad_attitudes:
                raise ValueError("PlantState.R: this plant (thrust_vector mode) has no "
                                 "quad attitudes")
            modes = state.taut if taut is None else taut
            context.SetContinuousState(self.layout.pack(state, taut=modes))
            if modes is not None:
                modes = np.asarray(modes, float)
                if self._cables is None and modes.min() < 0.5:
                    raise ValueError("PayloadQuadsPlant.SetState: slack cables need hybrid=True")
                if self._cables is not None:
                    self._cables.set_taut(context, modes)

        def GetState(self, context):
            """Read the context's continuous state as a PlantState."""
            return self.layout.unpack(context.get_continuous_state_vector().CopyToVector())

        def HoverState(self, x0=(0.0, 0.0, 1.0)):
            """PlantState at rest at hover with the payload's centre of mass at x0 (m)."""
            n = self.n
            return PlantState(
                x0=np.array(x0, float), R0=np.identity(3), v0=np.zeros(3),
                Omega0=np.zeros(3), q=np.tile([0.0, 0.0, -1.0], (n, 1)),
                omega=np.zeros((n, 3)),
                R=np.tile(np.identity(3), (n, 1, 1)) if self.layout.quad_attitudes else None,
                Omega=np.zeros((n, 3)) if self.layout.quad_attitudes else None)

        def HoverInput(self):
            """Input vector that holds the hover state (static tension split)."""
            hover = hover_equilibrium(self.params, check_thrust_limits=False)
            if self.layout.quad_attitudes:
                u = np.zeros((self.n, 4))
                u[:, 0] = hover.thrusts
                return u.ravel()
            return hover.thrust_vectors.ravel()

        # --- dynamics -----------------------------------------------------

        def _x(self, context):
            return context.get_continuous_state_vector().CopyToVector()

        def taut(self, context):
            """1.0 per taut cable, 0.0 per slack one (all taut unless hybrid)."""
            return self._cables.taut(context) if self._cables else self._all_taut

        def _wind(self, context):
            """True when the wind port is connected, after copying its value into env."""
            if self._wind_index is None or not self._has_drag:
                return False
            wind = self.EvalVectorInput(context, self._wind_index)
            if wind is None:
                return False
            value = wind.get_value()
            for a in range(3):
                self._env[kernel._WIND + a] = float(value[a]) if self._is_float else \
                    value[a].value()
            return True

        def _run_kernel(self, context):
            """(xdot, T_i in N) at the context's state and input, from kernel.eom."""
            windy = self._wind(context)
            if (self.hybrid or self.floor is not None or windy) and not self._is_float:
                x, u = self._x(context), self._u_port.Eval(context)
                return self._hybrid_kernel(x, u, self.taut(context), self.world(context))
            if not self._is_float:
                return kernel.evaluate(self._x(context), self._u_port.Eval(context),
                                       self.world(context), self.n, self._quad_attitudes,
                                       self.stabilization_rate)
            # Read-only views of the context's vectors: the kernel only reads them, and a
            # copy of each would cost as much as the compiled kernel itself.
            u = self.EvalVectorInput(context, self._u_index)
            if u is None:
                self._u_port.Eval(context)  # raises Drake's "not connected" error
            x = context.get_continuous_state_vector().get_value()
            prm = context.get_numeric_parameter(self._world).get_value()
            if self.hybrid or self.floor is not None or windy:
                # Same buffers as the taut path: no allocation per evaluation.
                kernel.compiled_hybrid()(x, u.get_value(), self.taut(context), self._env,
                                         prm, self.n, self._quad_attitudes,
                                         self.stabilization_rate, self._xdot, self._tension,
                                         self._work)
            else:
                kernel.compiled()(x, u.get_value(), prm, self.n, self._quad_attitudes,
                                  self.stabilization_rate, self._xdot, self._tension,
                                  self._work)
            return self._xdot, self._tension

        def _hybrid_kernel(self, x, u, taut, prm):
            """(xdot, T_i) from kernel.eom_hybrid with the given cable modes and this floor."""
            f = kernel.compiled_hybrid() if self._is_float else kernel.python_hybrid()
            dtype = float if self._is_float else object
            xdot, tension = np.empty(len(x), dtype=dtype), np.empty(self.n, dtype=dtype)
            f(x, u, np.asarray(taut, float), self._env, prm, self.n, self._quad_attitudes,
              self.stabilization_rate, xdot, tension,
              np.empty(kernel.work_size(self.n), dtype=dtype))
            return xdot, tension

        def DoGetWitnessFunctions(self, context):
            return self._cables.witnesses(context) if self._cables else []

        def DoCalcTimeDerivatives(self, context, derivatives):
            derivatives.get_mutable_vector().SetFromVector(self._run_kernel(context)[0])

        # --- outputs ------------------------------------------------------

        def _calc_state(self, context, output):
            output.SetFromVector(self._x(context))

        def _calc_payload_pose(self, context, output):
            x = self._x(context)
            quat = x[self.layout["quat0"]]
            output.SetFromVector(np.concatenate([x[self.layout["x0"]],
                                                 quat / np.sqrt(quat @ quat)]))

        def _calc_quad_positions(self, context, output):
            st = self.layout.unpack(self._x(context))
            output.SetFromVector(dynamics.quad_positions(self.world_arrays(context),
                                                         st).ravel())

        def _calc_cable_dirs(self, context, output):
            output.SetFromVector(self.layout.unpack(self._x(context)).q.ravel())

        def _calc_tensions(self, context, output):
            output.SetFromVector(self._run_kernel(context)[1])

        def _calc_slack(self, context, output):
            tension = self.GetOutputPort("cable_tensions").Eval(context)
            output.SetFromVector(np.array([1.0 if t < 0 else 0.0 for t in tension]))

        def _calc_energy(self, context, output):
            st = self.layout.unpack(self._x(context))
            output.SetFromVector(np.array([dynamics.energy(self.world_arrays(context), st)]))

    return Impl


PayloadQuadsPlant = PayloadQuadsPlant_[None]
