"""The compiled engine against the Drake engine and against physics.

stepper.step_vehicles (fixed-step RK4 of the plant and the onboard PIDs in compiled code)
is checked against Drake's own integrator on the Diagram of PayloadQuadsPlant and
AttitudePid at tight accuracy, across a command switch; against energy conservation with
the motors off and gravity the only force; and whole flights of the paper's scenarios on
both engines against each other. The ground laws' compiled and AutoDiff paths are tied
together, and the leader's law is checked against the plant's own kinematics.
"""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from pydrake.autodiffutils import AutoDiffXd, ExtractValue, InitializeAutoDiff
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from helpers import asymmetric_system, random_state
from qpdrake.control import ground_kernel
from qpdrake.control.leader import LeaderPd
from qpdrake.control.gains import LeaderModel
from qpdrake.design.analysis import gains_for
from qpdrake.flight import fly
from qpdrake.model import dynamics, kernel, pid_kernel, stepper
from qpdrake.model.airframe import add_plant_and_pids
from qpdrake.model.hover import hover_equilibrium
from qpdrake.model.presets import paper_triangle_system
from qpdrake.model.state import StateLayout
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario
from qpdrake.resolve import resolve

NO_FLOOR = np.zeros(kernel.ENV_SIZE)


def _drake_reference(params, x0, cmd_before, cmd_after, t_switch, duration):
    """Plant + PIDs on Drake's integrator (RK3, accuracy 1e-12), command switched at
    t_switch: (plant state, PID integrals) at ``duration``."""
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    source = builder.AddSystem(ConstantVectorSource(cmd_before))
    builder.Connect(source.get_output_port(), pid.GetInputPort("commands"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-12)
    context = simulator.get_mutable_context()
    plant.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
    simulator.AdvanceTo(t_switch)
    source.get_mutable_source_value(source.GetMyMutableContextFromRoot(context)).set_value(
        cmd_after)
    simulator.AdvanceTo(duration)
    return (plant.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector(),
            pid.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector())


@pytest.mark.parametrize("n", [1, 3, 4])
def test_step_matches_drakes_integrator_across_a_command_switch(n):
    params = asymmetric_system(n, seed=n)
    rng = np.random.default_rng(n)
    layout = StateLayout(n, quad_attitudes=True)
    st = random_state(rng, n, max_cable_angle_deg=20.0, rate_scale=0.3)
    # Quads within 0.15 rad of level, so no PID moment saturates: at a clamp the law has a
    # kink, where a fixed step is only first-order accurate (the error-controlled
    # reference shrinks its step there instead).
    st.R = Rotation.from_rotvec(rng.uniform(-0.15, 0.15, size=(n, 3))).as_matrix()
    st.Omega = rng.uniform(-0.2, 0.2, size=(n, 3))
    x0 = layout.pack(st)
    before = np.zeros((n, 4))
    before[:, 3] = rng.uniform(0.4, 0.8, size=n)     # N; no hover needed, only dynamics
    after = before.copy()
    after[:, :3] = rng.uniform(-0.1, 0.1, size=(n, 3))
    want_x, want_i = _drake_reference(params, x0, before.ravel(), after.ravel(), 0.002, 0.01)
    prm, pp = kernel.pack_params(params.arrays()), pid_kernel.pack_pid_params(params.quads)

    def run(h):
        x, integ = x0.copy(), np.zeros(3 * n)
        slack, tension = np.zeros(n), np.zeros(n)
        stepper.compiled_step()(x, integ, before.ravel(), after.ravel(), 0.002, 0.01, h,
                                np.ones(n), np.ones(n), NO_FLOOR, prm, pp, n, 10.0, False,
                                slack, np.zeros(3 * n), 0.0, tension)
        return x, integ, tension

    errors = []
    for h in (0.002, 0.001, 0.0005):
        x, integ, tension = run(h)
        errors.append(np.max(np.abs(x - want_x)))
    # Fourth order: halving the step divides the error by ~16 (these test quads are
    # stiffer than a PlutoX, so 2 ms leaves ~1e-7 here and ~1e-10 on the paper's drones).
    assert errors[0] / errors[1] > 10 and errors[1] / errors[2] > 8, errors
    np.testing.assert_allclose(x, want_x, rtol=0, atol=1e-8)   # at h = 0.5 ms
    np.testing.assert_allclose(integ, want_i, rtol=0, atol=1e-11)
    # The tensions it reports are the plant's at the final state under the new command.
    plant_t = kernel.evaluate(x, _pid_output(params, x, integ, after.ravel()), prm, n, True,
                              10.0)[1]
    np.testing.assert_allclose(tension, plant_t, rtol=1e-12, atol=1e-12)


def _pid_output(params, x, integ, cmd):
    n = params.n
    layout = StateLayout(n, quad_attitudes=True)
    tm, dinteg = np.empty(4 * n), np.empty(3 * n)
    pid_kernel.compiled_pid()(x, cmd, integ, pid_kernel.pack_pid_params(params.quads), n,
                          layout["quat"].start, layout["Omega"].start, tm, dinteg)
    return tm


def test_motors_off_conserve_energy_under_gravity_alone():
    """Disarmed drones: no thrust, no moment; the mechanism falls and tumbles freely, so
    its mechanical energy (dynamics.energy, written separately from the EOM) stays put."""
    n = 3
    params = asymmetric_system(n, seed=7)
    rng = np.random.default_rng(7)
    layout = StateLayout(n, quad_attitudes=True)
    st = random_state(rng, n, rate_scale=1.0)
    x = layout.pack(st)
    p = params.arrays()
    e0 = dynamics.energy(p, layout.unpack(x))
    integ, slack, tension = np.zeros(3 * n), np.zeros(n), np.zeros(n)
    cmd = np.tile([0.3, -0.2, 0.1, 1.0], n)       # ignored: the motors are off
    step = stepper.compiled_step()
    for _ in range(50):
        step(x, integ, cmd, cmd, 0.0, 0.01, 0.001, np.zeros(n), np.ones(n), NO_FLOOR,
             kernel.pack_params(p), pid_kernel.pack_pid_params(params.quads), n, 10.0, False,
             slack, np.zeros(3 * n), 0.0, tension)
    drift = abs(dynamics.energy(p, layout.unpack(x)) - e0)
    assert drift < 1e-7 * max(1.0, abs(e0)), drift
    assert np.max(np.abs(x[layout["v0"]])) > 1.0      # it did fall for 0.5 s


def _flown(name, engine, text="", gains_scale=1.0):
    """(payload positions (k, 3), cable directions (k, n, 3), payload rotations (k, 3, 3))
    of 12 s of ``name`` on ``engine`` with the default gains times ``gains_scale``."""
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, name, "{simulation: {duration: 12.0, "
                             f"engine: {engine}}}{', ' + text if text else ''}}}")
    gains, _ = gains_for(scenario, scenario.system.build())
    gains = dataclasses.replace(gains, **{k: (gains_scale * np.array(getattr(gains, k))).tolist()
                                          for k in ("K_eta0", "K_eta0dot", "K_xi", "K_xidot")})
    flight, logs, info = fly(resolve(scenario, gains=gains), progress=False)
    assert not info["crashed"], info["crash_reason"]
    states = [flight.layout.unpack(x) for x in logs["true_state"][1]]
    return (np.array([s.x0 for s in states]), np.array([s.q for s in states]),
            np.array([s.R0 for s in states]))


def _apart(a, b):
    """The largest differences between two flights over their common frames: payload
    position (mm), any cable's direction (deg), payload attitude (deg)."""
    k = min(len(a[0]), len(b[0]))
    position = 1e3 * np.max(np.linalg.norm(a[0][:k] - b[0][:k], axis=1))
    cable = np.degrees(np.max(np.arccos(np.clip(np.sum(a[1][:k] * b[1][:k], axis=2), -1, 1))))
    turn = np.einsum("kji,kji->k", a[2][:k], b[2][:k])           # trace(R_a^T R_b)
    payload = np.degrees(np.max(np.arccos(np.clip((turn - 1) / 2, -1, 1))))
    return dict(position_mm=position, cable_deg=cable, payload_deg=payload)


# How far apart the engines fly the paper's two scenarios (12 s of the square, the same
# frames), measured: payload position 0.65 mm (rod and triangle), cables 0.011 / 0.014 deg,
# payload attitude 0.021 / 0.016 deg. The Drake engine at accuracy 1e-6 lands on the compiled
# engine's trajectory to these same figures, so they are the Drake engine's own error control
# at its default 1e-4 (plus its link sampling the pilot 2 ms later). Bounds: 3x the larger.
# What a real difference looks like (negative_control below): the payload 10 % heavier moves
# the flight 26-48 mm, 0.32-0.40 deg of cable, 1.3-1.8 deg of payload; the gains 20 % off,
# 4.9-8.4 mm, 0.23-0.68 deg, 0.8-1.3 deg.
ENGINES_AGREE = dict(position_mm=2.0, cable_deg=0.05, payload_deg=0.065)


@pytest.mark.parametrize("name", ["two_quad_rod_airborne", "three_quad_triangle_airborne"])
def test_paper_scenarios_fly_alike_on_both_engines(name):
    """Same scenario, both engines, frame by frame: within ENGINES_AGREE; the same bounds
    fail for a payload 10 % heavier than designed or gains 20 % off, so they are tight
    enough to see a wrong model."""
    compiled = _flown(name, "compiled")
    apart = _apart(_flown(name, "drake"), compiled)
    print(name, {k: round(v, 4) for k, v in apart.items()})
    for what, bound in ENGINES_AGREE.items():
        assert apart[what] < bound, (what, apart, ENGINES_AGREE)
    for wrong in (_flown(name, "compiled", "truth: {payload_mass_scale: 1.1}"),
                  _flown(name, "compiled", gains_scale=0.8)):
        off = _apart(wrong, compiled)
        for what, bound in ENGINES_AGREE.items():
            assert off[what] > 2 * bound, (what, off, ENGINES_AGREE)


def _autodiff(values):
    return InitializeAutoDiff(np.asarray(values, float)).ravel()


@pytest.mark.parametrize("small_angle", [True, False])
def test_ground_laws_autodiff_path_matches_the_compiled_values(small_angle):
    n = 4
    rng = np.random.default_rng(3)
    layout = StateLayout(n, quad_attitudes=True)
    x = layout.pack(random_state(rng, n))
    fast, slow = ground_kernel.compiled(), ground_kernel.python()
    # The plain errors (no axis) and the spin-invariant ones about a random axis.
    axis = rng.normal(size=3)
    for a in (np.zeros(3), axis / np.linalg.norm(axis)):
        e_f, e_s = np.empty(6 + 4 * (n - 1)), np.empty(6 + 4 * (n - 1), dtype=object)
        fast["follower_errors"](x, n, a, e_f, np.empty(15))
        slow["follower_errors"](_autodiff(x), n, a, e_s, np.empty(15, dtype=object))
        np.testing.assert_allclose(ExtractValue(e_s).ravel(), e_f, rtol=0, atol=1e-12)
    # Thrust vectors from level to past the tilt limit, and one with no direction.
    u = np.concatenate([rng.normal(scale=0.5, size=9), [0.0, 0.0, 0.0]])
    m = 4
    args = (np.full(m, 0.6), rng.uniform(-1, 1, m), np.full(m, np.cos(0.5)),
            np.full(m, np.sin(0.5)), np.full(m, 1.2), small_angle)
    c_f, c_s = np.empty(4 * m), np.empty(4 * m, dtype=object)
    fast["attitude_commands"](u, m, *args, c_f)
    slow["attitude_commands"](_autodiff(u), m, *args, c_s)
    np.testing.assert_allclose(ExtractValue(c_s).ravel(), c_f, rtol=0, atol=1e-12)


def test_leader_law_is_the_plants_own_kinematics():
    """LeaderPd's thrust against u_1e - kp (p - p*) - kd p' with p, p' from
    dynamics.quad_positions / quad_velocities (the plant's own kinematics)."""
    params = paper_triangle_system()
    leader = LeaderModel()
    pd = LeaderPd(params, leader)
    rng = np.random.default_rng(5)
    layout = StateLayout(3, quad_attitudes=True)
    st = random_state(rng, 3)
    target = np.array([0.3, -0.2, 1.1])
    context = pd.CreateDefaultContext()
    pd.get_input_port(0).FixValue(context, layout.pack(st))
    pd.get_input_port(1).FixValue(context, target)
    got = pd.GetOutputPort("thrust_vector").Eval(context)
    p = params.arrays()
    m_total = p["m0"] + p["m"].sum()
    w = np.asarray(leader.natural_frequency, float)
    kp, kd = m_total * w**2, 2 * np.asarray(leader.damping) * w * m_total
    goal = target + p["rho"][0] + p["l"][0] * np.array([0.0, 0.0, 1.0])
    u_hover = hover_equilibrium(params, check_thrust_limits=False).thrust_vectors[0]
    st_n = layout.unpack(layout.pack(st))
    want = (u_hover - kp * (dynamics.quad_positions(p, st_n)[0] - goal)
            - kd * dynamics.quad_velocities(p, st_n)[0])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # And it converts to AutoDiffXd with the same value.
    ad = pd.ToAutoDiffXd()
    ctx = ad.CreateDefaultContext()
    ad.get_input_port(0).FixValue(ctx, _autodiff(layout.pack(st)))
    ad.get_input_port(1).FixValue(ctx, np.array([AutoDiffXd(v) for v in target]))
    assert isinstance(ad.GetOutputPort("thrust_vector").Eval(ctx)[0], AutoDiffXd)
    np.testing.assert_allclose(ExtractValue(ad.GetOutputPort("thrust_vector").Eval(ctx))
                               .ravel(), want, atol=1e-12)


@pytest.mark.parametrize("text, message", [
    ("{simulation: {engine: fast}}", r"simulation\.engine: expected one of compiled, drake"),
    ("{simulation: {step_s: 0.05}}", r"simulation\.step_s: must be in \(0, 0\.01\]"),
    ("{command_rate_hz: 50}", r"command_rate_hz \(50\.0\) differs from mocap\.rate_hz"),
])
def test_engine_fields_are_checked(text, message):
    with pytest.raises(ScenarioError, match=message):
        resolve(load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text))
    # The Drake engine takes a command rate of its own.
    if "command_rate" in text:
        load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne",
                      "{command_rate_hz: 50, simulation: {engine: drake}}")
