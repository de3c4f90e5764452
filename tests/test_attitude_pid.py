"""AttitudePid: errors, clamps, anti-windup, closed-loop steps on the plant, scalar types."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, LogVectorOutput

from helpers import random_state
from qpdrake import PayloadQuadsPlant, paper_rod_system, paper_triangle_system
from qpdrake.model.linalg import quaternion_from_rotation
from qpdrake.model import kernel, pid_kernel
from qpdrake.model.attitude_pid import AttitudePid, AttitudePid_
from qpdrake.model.state import StateLayout


def _plant_state(n, rpys=None, Omegas=None):
    """A plant state vector; only the quad quaternions and body rates matter here."""
    layout = StateLayout(n, True)
    x = np.zeros(layout.size)
    rpys = np.zeros((n, 3)) if rpys is None else rpys
    x[layout["quat"]] = np.concatenate(
        [quaternion_from_rotation(RotationMatrix(RollPitchYaw(r)).matrix()) for r in rpys])
    if Omegas is not None:
        x[layout["Omega"]] = np.ravel(Omegas)
    return x


def _eval(pid, commands, x, integrals=None):
    context = pid.CreateDefaultContext()
    pid.GetInputPort("commands").FixValue(context, commands)
    pid.GetInputPort("plant_state").FixValue(context, x)
    if integrals is not None:
        context.SetContinuousState(integrals)
    out = pid.GetOutputPort("thrust_moment").Eval(context).reshape(-1, 4)
    return out, pid.EvalTimeDerivatives(context).CopyToVector().reshape(-1, 3)


def test_ports_and_feedthrough():
    sysp = paper_triangle_system()
    pid = AttitudePid(sysp.quads)
    n = 3
    assert pid.GetInputPort("commands").size() == 4 * n
    assert pid.GetInputPort("plant_state").size() == StateLayout(n, True).size
    assert pid.GetOutputPort("thrust_moment").size() == 4 * n
    assert pid.num_continuous_states() == 3 * n
    out = pid.GetOutputPort("thrust_moment").get_index()
    for name in ("commands", "plant_state"):
        assert pid.HasDirectFeedthrough(pid.GetInputPort(name).get_index(), out), name


def test_level_quad_zero_commands_gives_zero_moment_and_passes_thrust():
    pid = AttitudePid(paper_triangle_system().quads)
    cmd = np.zeros((3, 4))
    cmd[:, 3] = [0.3, 0.5, 0.7]
    out, dI = _eval(pid, cmd.ravel(), _plant_state(3))
    np.testing.assert_array_equal(out[:, 0], [0.3, 0.5, 0.7])
    np.testing.assert_array_equal(out[:, 1:], 0.0)
    np.testing.assert_array_equal(dI, 0.0)


def test_moment_is_pid_of_angle_errors_and_yaw_wraps():
    quad = paper_rod_system().quads[0]
    g = quad.attitude_pid
    pid = AttitudePid([quad])
    measured = [0.02, -0.03, -np.pi + 0.1]
    Omega = [0.1, -0.2, 0.05]
    cmd = [0.05, 0.01, np.pi - 0.1, 0.4]
    x1 = _plant_state(1, rpys=[measured], Omegas=[Omega])
    integrals = np.array([0.1, -0.05, 0.02])
    out, dI = _eval(pid, cmd, x1, integrals)
    e = np.array([0.03, 0.04, -0.2])  # yaw: -0.2, not 2 pi - 0.2
    np.testing.assert_allclose(dI[0], e, atol=1e-12)
    expected = (np.array(g.kp) * e + np.array(g.ki) * integrals
                - np.array(g.kd) * np.array(Omega))
    assert np.all(np.abs(expected) < quad.max_moment)  # no clamp involved
    np.testing.assert_allclose(out[0, 1:], expected, rtol=1e-12, atol=1e-15)


def drake_rpy(quats):
    """Drake's RollPitchYaw (k, 3) of quaternions (k, 4) [w, x, y, z] of any norm."""
    return np.array([RollPitchYaw(Quaternion(q / np.linalg.norm(q))).vector() for q in quats])


def _angle_errors(quats, commands):
    """The PID law's angle errors e = commanded - measured (yaw wrapped), read off pid_kernel.pid
    as its moments with kp = 1, ki = kd = 0 and no clamp in reach."""
    k = len(quats)
    layout = StateLayout(k, True)
    x = np.zeros(layout.size)
    x[layout["quat"]] = np.ravel(quats)
    # kp, ki, kd, integral limit, moment limit, thrust limit, thrust scale (pid_kernel)
    pp = np.tile(np.r_[np.ones(3), np.zeros(6), np.full(3, 1e9), np.full(3, 1e9), 1.0, 1.0], k)
    tm, dinteg = np.empty(4 * k), np.empty(3 * k)
    cmd = np.column_stack([commands, np.zeros(k)]).ravel()
    pid_kernel.compiled_pid()(x, cmd, np.zeros(3 * k), pp, k, layout["quat"].start,
                          layout["Omega"].start, tm, dinteg)
    np.testing.assert_allclose(dinteg.reshape(k, 3), tm.reshape(k, 4)[:, 1:], atol=0)
    return tm.reshape(k, 4)[:, 1:]


def test_yaw_error_wraps_minus_pi_exclusive_to_pi_inclusive():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 2 * np.pi - 0.2, -2 * np.pi + 0.2, 0.0, 0.2])
    level = np.tile([1.0, 0.0, 0.0, 0.0], (len(a), 1))
    e = _angle_errors(level, np.column_stack([np.zeros((len(a), 2)), a]))
    np.testing.assert_allclose(e[:, 2], [np.pi, np.pi, np.pi, -0.2, 0.2, 0.0, 0.2], atol=1e-15)


def test_measured_angles_are_drakes_roll_pitch_yaw():
    rng = np.random.default_rng(3)
    rpys = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(20, 3))
    quats = np.array([quaternion_from_rotation(RotationMatrix(RollPitchYaw(r)).matrix())
                      for r in rpys]) * rng.uniform(0.5, 2.0, size=(20, 1))
    np.testing.assert_allclose(-_angle_errors(quats, np.zeros((20, 3))), rpys, atol=1e-12)


def test_clamps_thrust_and_moment():
    sysp = paper_rod_system()
    pid = AttitudePid(sysp.quads)
    q = sysp.quads[0]
    cmd = np.array([[1.0, -1.0, 1.5, 5.0], [-1.0, 1.0, -1.5, -2.0]])
    out, _ = _eval(pid, cmd.ravel(), _plant_state(2))
    np.testing.assert_array_equal(out[:, 0], [q.max_thrust, 0.0])
    mm = np.array(q.max_moment)
    np.testing.assert_array_equal(out[0, 1:], [mm[0], -mm[1], mm[2]])
    np.testing.assert_array_equal(out[1, 1:], [-mm[0], mm[1], -mm[2]])


def test_anti_windup_holds_integral_at_its_limit():
    sysp = paper_rod_system()
    pid = AttitudePid(sysp.quads)
    limit = np.array(sysp.quads[0].attitude_pid.integral_limit)
    x = _plant_state(2)
    cmd = np.array([0.1, -0.1, 0.1, 0.5, 0.1, -0.1, 0.1, 0.5])
    # At the limit, pushed outwards: held. Pushed back inwards: free.
    at_limit = np.concatenate([limit * [1, -1, 1], -limit * [1, -1, 1]])
    _, dI = _eval(pid, cmd, x, at_limit)
    np.testing.assert_array_equal(dI[0], 0.0)
    np.testing.assert_allclose(dI[1], [0.1, -0.1, 0.1])
    # A long saturating error, integrated by the simulator: the integral ends on
    # its limit (to the one step that reached it) and the moment uses exactly the limit.
    context = pid.CreateDefaultContext()
    pid.GetInputPort("commands").FixValue(context, cmd)
    pid.GetInputPort("plant_state").FixValue(context, x)
    Simulator(pid, context).AdvanceTo(6.0)  # the limit is reached at 3 s
    integral = context.get_continuous_state_vector().CopyToVector().reshape(2, 3)
    np.testing.assert_allclose(np.abs(integral), np.tile(limit, (2, 1)), rtol=1e-3)
    g = sysp.quads[0].attitude_pid
    e = np.array([0.1, -0.1, 0.1])
    M = pid.GetOutputPort("thrust_moment").Eval(context).reshape(2, 4)[:, 1:]
    expected = np.array(g.kp) * e + np.array(g.ki) * limit * np.sign(e)
    assert np.all(np.abs(expected) < sysp.quads[0].max_moment)
    np.testing.assert_allclose(M, np.tile(expected, (2, 1)), rtol=1e-14)


def _closed_loop(sysp, commands, disturbance=None, log_period=0.001):
    """PayloadQuadsPlant + AttitudePid (+ a constant moment added to the plant input)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(PayloadQuadsPlant(sysp))
    pid = builder.AddSystem(AttitudePid(sysp.quads))
    source = builder.AddSystem(ConstantVectorSource(np.ravel(commands)))
    builder.Connect(source.get_output_port(), pid.GetInputPort("commands"))
    builder.Connect(plant.GetOutputPort("state"), pid.GetInputPort("plant_state"))
    u = pid.GetOutputPort("thrust_moment")
    if disturbance is not None:
        adder = builder.AddSystem(Adder(2, u.size()))
        extra = builder.AddSystem(ConstantVectorSource(np.ravel(disturbance)))
        builder.Connect(u, adder.get_input_port(0))
        builder.Connect(extra.get_output_port(), adder.get_input_port(1))
        u = adder.get_output_port()
    builder.Connect(u, plant.GetInputPort("thrust_moment"))
    log = LogVectorOutput(plant.GetOutputPort("state"), builder, log_period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant.SetState(plant.GetMyContextFromRoot(simulator.get_mutable_context()),
                   plant.HoverState())
    return plant, simulator, log


def _quad_rpy(plant, simulator, log):
    data = log.FindLog(simulator.get_context())
    quats = data.data()[plant.layout["quat"]].T.reshape(-1, plant.n, 4)
    rpy = drake_rpy(quats.reshape(-1, 4)).reshape(-1, plant.n, 3)
    return data.sample_times(), rpy


def test_roll_step_settles_on_the_rod_system():
    sysp = paper_rod_system()
    plant = PayloadQuadsPlant(sysp)
    commands = np.zeros((2, 4))
    commands[:, 3] = plant.HoverInput().reshape(2, 4)[:, 0]
    commands[0, 0] = np.radians(5.0)
    plant, simulator, log = _closed_loop(sysp, commands)
    simulator.AdvanceTo(1.0)
    t, rpy = _quad_rpy(plant, simulator, log)
    roll = np.degrees(rpy[:, 0, 0])
    outside = np.nonzero(np.abs(roll - 5.0) > 0.2)[0]
    settling_time = t[outside[-1] + 1]
    overshoot = roll.max() - 5.0
    print(f"roll step 5 deg: settles (0.2 deg) at {settling_time:.3f} s, "
          f"overshoot {overshoot:.3f} deg at {t[roll.argmax()]:.3f} s")
    assert settling_time < 0.5
    assert 0.0 < overshoot < 0.5  # damping 0.8: a small, visible overshoot
    assert abs(roll[-1] - 5.0) < 0.2
    # The other axes and the other quad stay level: the PID is per axis, per quad.
    assert np.max(np.abs(rpy[:, 0, 1:])) < 1e-9
    assert np.max(np.abs(rpy[:, 1, :])) < 1e-9


def test_integral_removes_a_steady_yaw_disturbance():
    # A constant yaw moment (e.g. an unbalanced rotor drag) leaves a P(D) loop
    # with a steady error d / kp; the integral drives it to zero. Yaw keeps the
    # thrust vertical, so the payload stays at rest and the test stays fast.
    d = 3e-4  # N m; the integral needs d / ki = 0.17 rad s, inside the 0.3 limit
    results = {}
    for label, ki_scale in (("PD", 0.0), ("PID", 1.0)):
        sysp = paper_rod_system()
        for q in sysp.quads:
            q.attitude_pid.ki = [k * ki_scale for k in q.attitude_pid.ki]
        plant = PayloadQuadsPlant(sysp)
        commands = np.zeros((2, 4))
        commands[:, 3] = plant.HoverInput().reshape(2, 4)[:, 0]
        disturbance = np.zeros((2, 4))
        disturbance[0, 3] = d
        # Publishing every 1 ms would force 20000 steps; the final sample is enough.
        plant, simulator, log = _closed_loop(sysp, commands, disturbance, log_period=1.0)
        simulator.AdvanceTo(20.0)
        _, rpy = _quad_rpy(plant, simulator, log)
        results[label] = rpy[-1, 0, 2]
    kp_yaw = paper_rod_system().quads[0].attitude_pid.kp[2]
    np.testing.assert_allclose(results["PD"], d / kp_yaw, rtol=1e-3)
    assert abs(results["PID"]) < 0.02 * abs(results["PD"])


# --- scalar types ---------------------------------------------------------------


def test_autodiff_matches_float_and_central_differences():
    sysp = paper_triangle_system()
    n = 3
    pid = AttitudePid(sysp.quads)
    ad = pid.ToAutoDiffXd()
    assert isinstance(ad, AttitudePid_[AutoDiffXd])
    rng = np.random.default_rng(5)
    st = random_state(rng, n)
    x = PayloadQuadsPlant(sysp).layout.pack(st)
    rpy = drake_rpy(x[StateLayout(n, True)["quat"]].reshape(n, 4))
    # Commands near the measured attitude and moderate rates keep every clamp inactive.
    cmd = np.column_stack([rpy + rng.uniform(-0.05, 0.05, (n, 3)), rng.uniform(0.2, 0.8, n)])
    x[StateLayout(n, True)["Omega"]] = rng.normal(size=3 * n) * 0.3
    integrals = rng.uniform(-0.1, 0.1, 3 * n)
    z = np.concatenate([cmd.ravel(), x, integrals])
    k1, k2 = 4 * n, 4 * n + len(x)

    def outputs(system, zz):
        context = system.CreateDefaultContext()
        system.GetInputPort("commands").FixValue(context, zz[:k1])
        system.GetInputPort("plant_state").FixValue(context, zz[k1:k2])
        context.SetContinuousState(zz[k2:])
        return np.concatenate([system.GetOutputPort("thrust_moment").Eval(context),
                               system.EvalTimeDerivatives(context).CopyToVector()])

    f = outputs(pid, z)
    assert np.all(np.abs(f.reshape(-1)[:4 * n].reshape(n, 4)[:, 1:])
                  < np.array(sysp.quads[0].max_moment))
    z_ad = InitializeAutoDiff(z).ravel()
    y_ad = outputs(ad, z_ad)
    np.testing.assert_allclose(ExtractValue(y_ad).ravel(), f, rtol=1e-14, atol=1e-15)
    jac = ExtractGradient(y_ad)
    h = 1e-6
    fd = np.array([(outputs(pid, z + h * e) - outputs(pid, z - h * e)) / (2 * h)
                   for e in np.identity(len(z))]).T
    scale = np.max(np.abs(jac))
    assert scale > 0.01  # moments respond to quaternions, rates, commands and integrals
    np.testing.assert_allclose(jac, fd, atol=1e-6 * scale)
