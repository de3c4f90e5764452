"""Independent MultibodyPlant reference model of n quadcopters carrying a payload.

This module deliberately does NOT import ``qpdrake``: it rebuilds the same
mechanism from Drake's general multibody machinery (joints, bodies, Drake's
own articulated-body forward dynamics) so that tests and benchmarks can
cross-check the library's hand-derived reduced-coordinate equations of motion.

Mechanism (SI units throughout: m, kg, s, N, N m, rad)
------------------------------------------------------
* Inertial frame W, z up; uniform gravity ``-g e3`` (set explicitly on the
  plant, so it does not depend on Drake's default value).
* Payload P: free rigid body (``QuaternionFloatingJoint`` to the world), mass
  ``m0``, rotational inertia ``J0`` about its CoM in its body frame; the body
  frame origin is the CoM.
* Cable i: a *massless* rigid link C_i (``SpatialInertia.Zero()``: exactly
  zero mass and inertia) of length ``l_i``.  MultibodyPlant accepts this
  because each link has a massive outboard body (its quad), so the
  articulated inertia seen by the universal joint is that of a point mass
  m_i at distance l_i, which is positive definite.  (A massless link with
  nothing outboard passes ``Finalize()`` but forward dynamics throws "An
  internal mass matrix associated with the joint ... is not
  positive-definite".)  It is attached to
  the payload at ``rho_i`` (payload frame) by a ``UniversalJoint``.  The
  universal joint gives the cable exactly the two physical degrees of freedom
  of a direction ``q_i``; the spin about its own axis is not a state.
* Quad i: rigid body, mass ``m_i``, inertia ``J_i`` about its CoM (body frame,
  origin at the CoM), attached to the far end of the link by a
  ``BallRpyJoint`` at the quad's CoM.

Frames used to build the joints
-------------------------------
* ``F_i``  (on P):   origin at ``rho_i``, axes parallel to the payload frame.
* ``C_i``  (link body frame): origin at the attachment point; its +z axis
  points from the attachment point towards the quad, so ``q_i = -z_Ci`` and
  the quad CoM sits at ``[0, 0, l_i]`` in C_i.
* The universal joint connects F_i (parent) to C_i (child):
  ``R_FC = Rx(theta1) Ry(theta2)``, hence the cable direction seen from the
  payload is ``u = R0^T (-q_i) = [s2, -s1 c2, c1 c2]``.  It is singular
  (theta1 undefined) when ``cos(theta2) = 0``, i.e. when the cable is along
  the payload's +-x axis (a horizontal cable in the payload frame).
* ``G_i`` (on C_i): origin at ``[0, 0, l_i]``, axes parallel to C_i.  The ball
  joint connects G_i (parent) to the quad body frame (child).  Zero angles
  means the quad is aligned with the link (level quad at hover).  Its
  roll-pitch-yaw parameterisation has a gimbal lock at pitch = +-pi/2
  (quad x axis along the cable); Drake refuses to compute qdot there.

Inputs
------
Thrust ``f_i`` along the quad body z axis at its CoM and body moment ``M_i``
(quad body frame).  These are *body-fixed* loads, so a value fixed once in the
world frame would be wrong as soon as the quad rotates during ``simulate()``.
They are therefore produced by Drake's ``Propeller`` system, which reads the
body poses and writes ``ExternallyAppliedSpatialForce`` s into the plant's
``get_applied_spatial_force_input_port()``: per quad one "propeller" along
body z with (thrust_ratio, moment_ratio) = (1, 0) for ``f_i`` and three with
(0, 1) along body x, y, z for the components of ``M_i``.  The 4n commands
``[f_1, M_1x, M_1y, M_1z, f_2, ...]`` are a diagram input port held with
``FixValue``.  Because the propellers read the plant's own body poses,
``plant.EvalTimeDerivatives(context)`` is correct for whatever state is in the
context, which is what ``simulate()`` and benchmarks rely on.
"""

import numpy as np
from scipy.integrate import solve_ivp

from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (ExternallyAppliedSpatialForce,
                                     ExternallyAppliedSpatialForceMultiplexer, MultibodyPlant,
                                     Propeller, PropellerInfo)
from pydrake.multibody.tree import (
    BallRpyJoint,
    FixedOffsetFrame,
    QuaternionFloatingJoint,
    RotationalInertia,
    SpatialInertia,
    UniversalJoint,
)
from pydrake.systems.framework import DiagramBuilder, LeafSystem

_E3 = np.array([0.0, 0.0, 1.0])


class AirDragForces(LeafSystem):
    """Air drag on chosen bodies of a MultibodyPlant, from its body poses and velocities.

    Per body b with coefficients c (12: linear, quadratic, rotational linear, rotational
    quadratic, each along body x, y, z) and a steady wind w (world, m/s): with v the body
    origin's velocity relative to the air and W its angular velocity, both in body axes,
    force -(c_lin + c_quad |v|) v and moment -(c_rot + c_rotquad |W|) W, applied at the
    body origin (its centre of mass here). Written from the law in docs/dynamics.md
    with Drake's own kinematics, independently of qpdrake's kernel."""

    def __init__(self, plant, bodies, coefficients, wind):
        super().__init__()
        self._bodies = [b.index() for b in bodies]
        self._c = [np.asarray(c, float).reshape(4, 3) for c in coefficients]
        self._wind = np.asarray(wind, float)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self._vels = self.DeclareAbstractInputPort(
            "body_spatial_velocities",
            plant.get_body_spatial_velocities_output_port().Allocate())
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc)

    def _calc(self, context, output):
        poses = self._poses.Eval(context)
        vels = self._vels.Eval(context)
        out = []
        for b, c in zip(self._bodies, self._c):
            R = poses[int(b)].rotation().matrix()
            V = vels[int(b)]
            v = R.T @ (V.translational() - self._wind)
            W = R.T @ V.rotational()
            f = -(c[0] + c[1] * np.abs(v)) * v
            tau = -(c[2] + c[3] * np.abs(W)) * W
            force = ExternallyAppliedSpatialForce()
            force.body_index = b
            force.p_BoBq_B = np.zeros(3)
            force.F_Bq_W = SpatialForce(R @ tau, R @ f)
            out.append(force)
        output.set_value(out)


def _rotational_inertia(J, what):
    """Drake RotationalInertia from a symmetric 3x3 matrix (kg m^2)."""
    J = np.asarray(J, dtype=float)
    if J.shape != (3, 3):
        raise ValueError(f"{what} must be 3x3, got shape {J.shape}")
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(J).max())):
        raise ValueError(f"{what} must be symmetric")
    if np.linalg.eigvalsh(J).min() <= 0.0:
        raise ValueError(f"{what} must be positive definite")
    return RotationalInertia(J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2])


def _check_rotation(R, what):
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{what} must be 3x3, got shape {R.shape}")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0.0:
        raise ValueError(f"{what} is not a rotation matrix")
    return R


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class MultibodyReference:
    """MultibodyPlant model of n quadcopters carrying a rigid payload on rigid cables.

    State conventions (identical to the library's):

    * ``x0`` (m) payload CoM position, world; ``R0`` world-from-payload rotation;
      ``v0`` (m/s) payload CoM velocity, world; ``Omega0`` (rad/s) payload angular
      velocity expressed in the PAYLOAD BODY frame.
    * ``q`` (n,3) unit vectors, world, from quad i to its attachment point, so
      ``x_i = x0 + R0 rho_i - l_i q_i``; ``omega`` (n,3) (rad/s) cable angular
      velocities, world, with ``q_i . omega_i = 0`` and ``dq_i/dt = omega_i x q_i``.
    * ``R`` (n,3,3) world-from-quad rotations; ``Omega`` (n,3) (rad/s) quad angular
      velocities in the QUAD BODY frame.

    Attributes useful to benchmarks:

    * ``plant``: the finalized continuous-time ``MultibodyPlant``.
    * ``context``: the plant's (mutable) context.  It lives inside
      ``diagram_context`` because the thrust/moment inputs come from a
      ``Propeller`` system, so ``plant.EvalTimeDerivatives(context)`` and
      ``plant.CalcTimeDerivatives(context, derivs)`` always see the inputs of
      the last ``set_inputs()`` call, expressed along the current quad axes.
    * ``diagram``, ``diagram_context``: plant + propellers (the root context that
      owns ``context`` and the fixed input values).
    """

    def __init__(self, m0, J0, rho, quad_masses, quad_inertias, cable_lengths,
                 g=9.81, singularity_tol=1e-2, drag0=None, drags=None, wind=(0.0, 0.0, 0.0)):
        """Build and finalize the plant.

        Args:
            m0: payload mass (kg).
            J0: (3,3) payload inertia about its CoM, payload body frame (kg m^2).
            rho: (n,3) attachment points, payload body frame, relative to the CoM (m).
            quad_masses: (n,) quad masses (kg).
            quad_inertias: (n,3,3) quad inertias about their CoM, quad body frames (kg m^2).
            cable_lengths: (n,) cable lengths (m).
            g: gravitational acceleration (m/s^2), gravity is ``-g e3``.
            drag0, drags: air drag coefficients (12, and n x 12; see AirDragForces) of the
                payload and the quads; None: no drag. wind: steady wind, m/s, world.
            singularity_tol: ``set_state`` raises ValueError when the universal
                joint's ``|cos(theta2)|`` or the ball joint's ``|cos(pitch)|`` is
                below this value (the joint coordinates become ill-conditioned
                there; Drake itself throws at |cos(pitch)| < ~1e-3).
        """
        rho = np.atleast_2d(np.asarray(rho, dtype=float))
        n = rho.shape[0]
        if n < 1 or rho.shape != (n, 3):
            raise ValueError(f"rho must have shape (n,3), got {rho.shape}")
        quad_masses = np.asarray(quad_masses, dtype=float).reshape(-1)
        quad_inertias = np.asarray(quad_inertias, dtype=float).reshape(-1, 3, 3)
        cable_lengths = np.asarray(cable_lengths, dtype=float).reshape(-1)
        if quad_masses.shape != (n,) or quad_inertias.shape != (n, 3, 3) \
                or cable_lengths.shape != (n,):
            raise ValueError("quad_masses, quad_inertias, cable_lengths must have n entries")
        if m0 <= 0.0 or np.any(quad_masses <= 0.0) or np.any(cable_lengths <= 0.0):
            raise ValueError("masses and cable lengths must be positive")

        self.n = n
        self.g = float(g)
        self.m0 = float(m0)
        self.J0 = np.array(J0, dtype=float)
        self.rho = rho.copy()
        self.quad_masses = quad_masses.copy()
        self.quad_inertias = quad_inertias.copy()
        self.cable_lengths = cable_lengths.copy()
        self.singularity_tol = float(singularity_tol)

        builder = DiagramBuilder()
        plant = builder.AddSystem(MultibodyPlant(time_step=0.0))  # continuous time
        plant.set_name("plant")
        self.plant = plant
        world = plant.world_frame()

        # Payload: free body whose frame origin is its CoM.
        self.payload = plant.AddRigidBody(
            "payload",
            SpatialInertia.MakeFromCentralInertia(
                self.m0, np.zeros(3), _rotational_inertia(J0, "J0")))
        # Explicit joint so the velocity convention is documented here:
        # v = [w_WP (world), v_WP (world)].
        self.payload_joint = plant.AddJoint(
            QuaternionFloatingJoint("payload_floating", world, self.payload.body_frame()))

        self.cables, self.quads, self.ujoints, self.bjoints = [], [], [], []
        for i in range(n):
            # Truly massless link: no mass, no inertia (fine because its child,
            # the quad, is massive; see the module docstring).
            cable = plant.AddRigidBody(f"cable_{i}", SpatialInertia.Zero())
            quad = plant.AddRigidBody(
                f"quad_{i}",
                SpatialInertia.MakeFromCentralInertia(
                    quad_masses[i], np.zeros(3),
                    _rotational_inertia(quad_inertias[i], f"quad_inertias[{i}]")))
            F = plant.AddFrame(FixedOffsetFrame(
                f"attach_{i}", self.payload.body_frame(), RigidTransform(rho[i])))
            uj = plant.AddJoint(UniversalJoint(f"cable_universal_{i}", F, cable.body_frame()))
            G = plant.AddFrame(FixedOffsetFrame(
                f"cable_end_{i}", cable.body_frame(),
                RigidTransform([0.0, 0.0, cable_lengths[i]])))
            bj = plant.AddJoint(BallRpyJoint(f"quad_ball_{i}", G, quad.body_frame()))
            self.cables.append(cable)
            self.quads.append(quad)
            self.ujoints.append(uj)
            self.bjoints.append(bj)

        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -self.g])
        plant.Finalize()

        # Body-fixed thrust and moments (see module docstring).  Propeller i
        # applies thrust_ratio*u along, and moment_ratio*u about, its own z axis.
        to_x = RigidTransform(RotationMatrix.MakeYRotation(np.pi / 2))   # z_P -> +x_B
        to_y = RigidTransform(RotationMatrix.MakeXRotation(-np.pi / 2))  # z_P -> +y_B
        infos = []
        for quad in self.quads:
            b = quad.index()
            infos += [PropellerInfo(b, RigidTransform(), 1.0, 0.0),  # f_i along z_B
                      PropellerInfo(b, to_x, 0.0, 1.0),              # M_i,x
                      PropellerInfo(b, to_y, 0.0, 1.0),              # M_i,y
                      PropellerInfo(b, RigidTransform(), 0.0, 1.0)]  # M_i,z
        props = builder.AddSystem(Propeller(infos))
        builder.Connect(plant.get_body_poses_output_port(), props.get_body_poses_input_port())
        if drag0 is None and drags is None:
            builder.Connect(props.get_spatial_forces_output_port(),
                            plant.get_applied_spatial_force_input_port())
        else:
            coefficients = [np.zeros(12) if drag0 is None else drag0] + list(
                np.zeros((n, 12)) if drags is None else drags)
            air = builder.AddSystem(AirDragForces(plant, [self.payload, *self.quads],
                                                  coefficients, wind))
            builder.Connect(plant.get_body_poses_output_port(), air.GetInputPort("body_poses"))
            builder.Connect(plant.get_body_spatial_velocities_output_port(),
                            air.GetInputPort("body_spatial_velocities"))
            mux = builder.AddSystem(ExternallyAppliedSpatialForceMultiplexer(2))
            builder.Connect(props.get_spatial_forces_output_port(), mux.get_input_port(0))
            builder.Connect(air.get_output_port(), mux.get_input_port(1))
            builder.Connect(mux.get_output_port(), plant.get_applied_spatial_force_input_port())
        self._input_port_index = builder.ExportInput(props.get_command_input_port(), "f_M")
        self.diagram = builder.Build()
        self.diagram_context = self.diagram.CreateDefaultContext()
        self.context = plant.GetMyMutableContextFromRoot(self.diagram_context)

        # Default: hover configuration at the origin, zero inputs.
        self._f = np.zeros(n)
        self._M = np.zeros((n, 3))
        self.set_inputs(self._f, self._M)
        self.set_state(np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3),
                       np.tile(-_E3, (n, 1)), np.zeros((n, 3)),
                       np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)))

    # ------------------------------------------------------------------ state
    def set_state(self, x0, R0, v0, Omega0, q, omega, R, Omega):
        """Write a library-convention state into the plant's joint coordinates.

        Args (see the class docstring for frames): x0 (3,) m; R0 (3,3);
        v0 (3,) m/s world; Omega0 (3,) rad/s payload frame; q (n,3) unit, world;
        omega (n,3) rad/s world, perpendicular to q; R (n,3,3); Omega (n,3)
        rad/s quad frames.

        Mapping:
        * payload: free-joint pose (R0, x0), spatial velocity (R0 Omega0, v0).
        * universal joint i: with ``u = R0^T (-q_i) = [s2, -s1 c2, c1 c2]``,
          ``theta2 = atan2(u_x, hypot(u_y, u_z))``, ``theta1 = atan2(-u_y, u_z)``.
          Its rates make the link's world angular velocity
          ``w_C = w_P + th1' a + th2' b`` (``a = R0 e1`` = F's x axis,
          ``b = R0 Rx(th1) e2`` = intermediate y axis) have perpendicular part
          ``omega_i``.  ``(I - q q^T) a`` and ``b`` are orthogonal with norms
          ``c2`` and 1, which gives ``th2' = (omega - w_P).b`` and
          ``th1' = (omega - w_P).(I - q q^T) a / c2^2``.
        * ball joint i: rpy of ``R_CQ = R_WC^T R_i``; angular velocity
          ``w_CQ = R_WC^T (R_i Omega_i - w_C)`` expressed in the link frame
          (BallRpyJoint's velocities are w_FM expressed in F).

        Raises:
            ValueError: bad shapes, non-unit q_i, omega_i not perpendicular to q_i,
            non-rotation matrices, or a (near-)singular joint configuration.
        """
        n = self.n
        x0 = np.asarray(x0, dtype=float).reshape(3)
        R0 = _check_rotation(R0, "R0")
        v0 = np.asarray(v0, dtype=float).reshape(3)
        Omega0 = np.asarray(Omega0, dtype=float).reshape(3)
        q = np.asarray(q, dtype=float).reshape(n, 3)
        omega = np.asarray(omega, dtype=float).reshape(n, 3)
        R = np.asarray(R, dtype=float).reshape(n, 3, 3)
        Omega = np.asarray(Omega, dtype=float).reshape(n, 3)

        # Validate and compute all joint coordinates first, so a ValueError
        # leaves the context untouched.
        w_P = R0 @ Omega0
        uj_q, uj_v, bj_q, bj_v = [], [], [], []
        for i in range(n):
            qi = q[i]
            if abs(np.linalg.norm(qi) - 1.0) > 1e-9:
                raise ValueError(f"q[{i}] is not a unit vector")
            if abs(qi @ omega[i]) > 1e-8 * max(1.0, np.linalg.norm(omega[i])):
                raise ValueError(f"omega[{i}] is not perpendicular to q[{i}]")
            Ri = _check_rotation(R[i], f"R[{i}]")

            u = R0.T @ (-qi)
            c2 = np.hypot(u[1], u[2])
            if c2 < self.singularity_tol:
                raise ValueError(
                    f"cable {i} is at/near the universal-joint singularity "
                    f"(cable along the payload x axis, cos(theta2) = {c2:.3g})")
            th1 = np.arctan2(-u[1], u[2])
            th2 = np.arctan2(u[0], c2)
            R_WC = R0 @ _rx(th1) @ _ry(th2)
            a = R0[:, 0]
            b = R0 @ _rx(th1)[:, 1]
            a_perp = a - (a @ qi) * qi
            d = omega[i] - w_P
            th1d = (d @ a_perp) / (a_perp @ a_perp)
            th2d = d @ b
            w_C = w_P + th1d * a + th2d * b

            R_CQ = R_WC.T @ Ri
            rpy = RollPitchYaw(RotationMatrix(R_CQ)).vector()
            if abs(np.cos(rpy[1])) < self.singularity_tol:
                raise ValueError(
                    f"quad {i} is at/near the BallRpyJoint gimbal lock "
                    f"(pitch relative to its cable = {rpy[1]:.6g} rad)")
            uj_q.append([th1, th2])
            uj_v.append([th1d, th2d])
            bj_q.append(rpy)
            bj_v.append(R_WC.T @ (Ri @ Omega[i] - w_C))

        ctx = self.context
        self.plant.SetFreeBodyPose(ctx, self.payload, RigidTransform(RotationMatrix(R0), x0))
        self.plant.SetFreeBodySpatialVelocity(ctx, self.payload, SpatialVelocity(w_P, v0))
        for i in range(n):
            self.ujoints[i].set_angles(ctx, uj_q[i])
            self.ujoints[i].set_angular_rates(ctx, uj_v[i])
            self.bjoints[i].set_angles(ctx, bj_q[i])
            self.bjoints[i].set_angular_velocity(ctx, bj_v[i])

    def get_state(self):
        """Current state as a dict with keys x0, R0, v0, Omega0, q, omega, R, Omega.

        Same units/frames as ``set_state``.  ``q_i = -z_Ci`` (link axis) and
        ``omega_i`` is the part of the link's world angular velocity
        perpendicular to ``q_i`` (the parallel part is the universal joint's
        kinematic spin, not a state of the library model).
        """
        plant, ctx = self.plant, self.context
        X0 = plant.EvalBodyPoseInWorld(ctx, self.payload)
        V0 = plant.EvalBodySpatialVelocityInWorld(ctx, self.payload)
        R0 = X0.rotation().matrix()
        q = np.zeros((self.n, 3))
        omega = np.zeros((self.n, 3))
        R = np.zeros((self.n, 3, 3))
        Omega = np.zeros((self.n, 3))
        for i in range(self.n):
            qi = -plant.EvalBodyPoseInWorld(ctx, self.cables[i]).rotation().matrix()[:, 2]
            w_C = plant.EvalBodySpatialVelocityInWorld(ctx, self.cables[i]).rotational()
            q[i] = qi
            omega[i] = w_C - (w_C @ qi) * qi
            Ri = plant.EvalBodyPoseInWorld(ctx, self.quads[i]).rotation().matrix()
            R[i] = Ri
            Omega[i] = Ri.T @ plant.EvalBodySpatialVelocityInWorld(ctx, self.quads[i]).rotational()
        return dict(x0=X0.translation().copy(), R0=R0, v0=V0.translational().copy(),
                    Omega0=R0.T @ V0.rotational(), q=q, omega=omega, R=R, Omega=Omega)

    # ----------------------------------------------------------------- inputs
    def set_inputs(self, f, M):
        """Hold quad thrusts ``f`` (n,) N along each quad's body z axis (at its
        CoM) and body moments ``M`` (n,3) N m in the quad body frames.

        They act as the world force ``f_i R_i e3`` and world torque ``R_i M_i``
        with R_i the *current* attitude, also during ``simulate()``.
        """
        f = np.asarray(f, dtype=float).reshape(self.n)
        M = np.asarray(M, dtype=float).reshape(self.n, 3)
        self._f, self._M = f.copy(), M.copy()
        u = np.column_stack([f, M]).reshape(-1)  # [f_1, M_1x, M_1y, M_1z, f_2, ...]
        self.diagram.get_input_port(self._input_port_index).FixValue(self.diagram_context, u)

    # ---------------------------------------------------------- accelerations
    def accelerations(self):
        """Accelerations and cable tensions at the current state and inputs.

        All from Drake's forward dynamics (``EvalBodySpatialAccelerationInWorld``,
        i.e. articulated-body algorithm) and joint reaction forces:

        * ``a0`` (3,) m/s^2: payload CoM acceleration, world.
        * ``dOmega0`` (3,) rad/s^2: d/dt Omega0 = R0^T alpha_P (payload frame).
        * ``domega`` (n,3) rad/s^2: ``q_i x q_i''`` with q_i = -z_Ci and
          ``q'' = alpha_C x q + w_C x (w_C x q)`` from the link's spatial
          acceleration (alpha_C, w_C world).  Equals d/dt of ``omega_i = q_i x q_i'``.
        * ``dOmega`` (n,3) rad/s^2: d/dt Omega_i = R_i^T alpha_Qi (quad frame).
        * ``tension`` (n,) N: from the ball joint's reaction force (Drake's
          ``get_reaction_forces_output_port``): the force F the link exerts on
          the quad; T_i = q_i . F (positive when the cable pulls the quad
          towards the payload).  For a massless two-force link F is parallel
          to q_i; the self-check verifies this and the quad's Newton equation.
        * ``a_quad`` (n,3) m/s^2: quad CoM accelerations, world (extra, for checks).
        """
        plant, ctx = self.plant, self.context
        A0 = plant.EvalBodySpatialAccelerationInWorld(ctx, self.payload)
        R0 = plant.EvalBodyPoseInWorld(ctx, self.payload).rotation().matrix()
        reactions = plant.get_reaction_forces_output_port().Eval(ctx)
        n = self.n
        domega = np.zeros((n, 3))
        dOmega = np.zeros((n, 3))
        tension = np.zeros(n)
        a_quad = np.zeros((n, 3))
        for i in range(n):
            cable = self.cables[i]
            qi = -plant.EvalBodyPoseInWorld(ctx, cable).rotation().matrix()[:, 2]
            w_C = plant.EvalBodySpatialVelocityInWorld(ctx, cable).rotational()
            alpha_C = plant.EvalBodySpatialAccelerationInWorld(ctx, cable).rotational()
            qdd = np.cross(alpha_C, qi) + np.cross(w_C, np.cross(w_C, qi))
            domega[i] = np.cross(qi, qdd)

            Ri = plant.EvalBodyPoseInWorld(ctx, self.quads[i]).rotation().matrix()
            Aq = plant.EvalBodySpatialAccelerationInWorld(ctx, self.quads[i])
            dOmega[i] = Ri.T @ Aq.rotational()
            a_quad[i] = Aq.translational()
            # Reaction on the child (quad) at Jc = quad body frame, expressed in it.
            F_quad_W = Ri @ reactions[int(self.bjoints[i].index())].translational()
            tension[i] = qi @ F_quad_W
        return dict(a0=A0.translational().copy(), dOmega0=R0.T @ A0.rotational(),
                    domega=domega, dOmega=dOmega, tension=tension, a_quad=a_quad)

    # ------------------------------------------------------------- simulation
    def simulate(self, duration, times, rtol=1e-12, atol=1e-12):
        """Integrate from the current state with the current inputs held.

        The right-hand side is Drake's own ``plant.EvalTimeDerivatives`` (with
        the body-fixed inputs from the Propeller system); it is integrated by
        scipy's DOP853 (8th-order Dormand-Prince) at ``rtol``/``atol``.  The
        integration is restarted at every sample time, so samples are step end
        points rather than dense-output interpolants.  (Drake's Simulator with
        runge_kutta5 at target accuracy 1e-12 was tried: ~8x more derivative
        evaluations and ~1e-9 relative energy drift over 2 s of tumbling,
        versus ~1e-13 here.)

        The joint coordinates are integrated as-is (the payload quaternion is
        not renormalised; Drake normalises it when computing poses).  A
        trajectory that reaches the BallRpyJoint gimbal lock makes Drake throw;
        one that passes near the universal-joint singularity is merely slow.

        Args:
            duration: final time (s), measured from the current state.
            times: sample times (s) in [0, duration], measured from the current
                state (any order; results come back in the same order).
        Returns:
            list of ``get_state()`` dicts, one per entry of ``times``.
        The model is left at the state at ``duration`` (context time advanced).
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        if duration < 0.0 or np.any(times < 0.0) or np.any(times > duration):
            raise ValueError("need 0 <= times <= duration")
        plant, ctx = self.plant, self.context
        t0 = ctx.get_time()

        def rhs(t, x):
            plant.SetPositionsAndVelocities(ctx, x)
            return plant.EvalTimeDerivatives(ctx).CopyToVector()

        x = plant.GetPositionsAndVelocities(ctx).copy()
        t = 0.0
        out = [None] * len(times)
        for k in list(np.argsort(times, kind="stable")) + [None]:
            t_next = duration if k is None else times[k]
            if t_next > t:
                sol = solve_ivp(rhs, (t, t_next), x, method="DOP853", rtol=rtol, atol=atol)
                if not sol.success:
                    raise RuntimeError(f"integration failed at t = {sol.t[-1]}: {sol.message}")
                x, t = sol.y[:, -1].copy(), t_next
            plant.SetPositionsAndVelocities(ctx, x)
            self.diagram_context.SetTime(t0 + t)
            if k is not None:
                out[k] = self.get_state()
        return out

    # ----------------------------------------------------------------- energy
    def energy(self):
        """Total mechanical energy (J), potential zero at z = 0:

        1/2 m0|v0|^2 + 1/2 Omega0.J0 Omega0 + sum_i (1/2 m_i|x_i'|^2
        + 1/2 Omega_i.J_i Omega_i) + g (m0 z0 + sum_i m_i z_i).
        The massless links carry no energy.
        """
        s = self.get_state()
        E = 0.5 * self.m0 * s["v0"] @ s["v0"] + 0.5 * s["Omega0"] @ self.J0 @ s["Omega0"]
        E += self.g * self.m0 * s["x0"][2]
        for i in range(self.n):
            quad = self.quads[i]
            xi = self.plant.EvalBodyPoseInWorld(self.context, quad).translation()
            vi = self.plant.EvalBodySpatialVelocityInWorld(self.context, quad).translational()
            mi = self.quad_masses[i]
            E += 0.5 * mi * vi @ vi + 0.5 * s["Omega"][i] @ self.quad_inertias[i] @ s["Omega"][i]
            E += self.g * mi * xi[2]
        return float(E)
