"""Slack cables, the inelastic jerk and the floor (kernel.eom_hybrid, slacken, retension),
checked against physics computed here from the bodies' positions and velocities:
free flight against the closed-form ballistic motion, the jerk against momentum
conservation and the closed-form inelastic loss, the floor against a resting weight."""

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractValue, InitializeAutoDiff
from scipy.integrate import solve_ivp

from helpers import asymmetric_system, random_state, without_drag
from qpdrake.model.presets import paper_triangle_system
from qpdrake.model import kernel, switches
from qpdrake.model.switches import JERK_FIELDS
from qpdrake.model.linalg import rotations_from_quaternions
from qpdrake.model.state import StateLayout

K_STAB = 10.0
NO_FLOOR = np.zeros(kernel.ENV_SIZE)


def floor(z=0.0, sink=1e-4, damping=1.0, mu=0.5, slip=1e-3):
    """An env vector with the floor on."""
    return np.array([1.0, z, sink, damping, mu, slip])


def bodies(p, layout, x, taut):
    """(positions (n+1, 3), velocities (n+1, 3), R0, Omega0) of payload and quads, from the
    slots as each cable's mode defines them (written here, not taken from the kernel)."""
    n = layout.n
    R0 = rotations_from_quaternions(x[layout["quat0"]][None])[0]
    x0, v0, W0 = x[layout["x0"]], x[layout["v0"]], x[layout["Omega0"]]
    s = x[layout["q"]].reshape(n, 3)
    o = x[layout["omega"]].reshape(n, 3)
    pos, vel = [x0], [v0]
    for i in range(n):
        attach = x0 + R0 @ p["rho"][i]
        v_attach = v0 + R0 @ np.cross(W0, p["rho"][i])
        if taut[i]:
            e = s[i] / np.linalg.norm(s[i])
            w = o[i] - (o[i] @ e) * e
            pos.append(attach - p["l"][i] * e)
            vel.append(v_attach - p["l"][i] * np.cross(w, e))
        else:
            pos.append(attach - p["l"][i] * s[i])
            vel.append(v_attach - p["l"][i] * o[i])
    return np.array(pos), np.array(vel), R0, W0


def momenta(p, layout, x, taut):
    """Linear momentum (kg m/s) and angular momentum about the origin (kg m^2/s) of the
    payload and the quads (quad spin left out: no cable acts on it)."""
    pos, vel, R0, W0 = bodies(p, layout, x, taut)
    m = np.concatenate([[p["m0"]], p["m"]])
    linear = (m[:, None] * vel).sum(axis=0)
    angular = (m[:, None] * np.cross(pos, vel)).sum(axis=0) + R0 @ (p["J0"] @ W0)
    return linear, angular


def kinetic(p, layout, x, taut):
    pos, vel, R0, W0 = bodies(p, layout, x, taut)
    m = np.concatenate([[p["m0"]], p["m"]])
    return 0.5 * (m * (vel * vel).sum(axis=1)).sum() + 0.5 * W0 @ p["J0"] @ W0


def rates(prm, n, taut, env, u):
    """The thrust-vector plant's d/dt (compiled eom_hybrid) as a solve_ivp right-hand side."""
    f = kernel.compiled_hybrid()
    layout = StateLayout(n, quad_attitudes=False)
    out, tension, work = np.empty(layout.size), np.empty(n), np.empty(kernel.work_size(n))

    def rhs(_, y):
        f(y, u, taut, env, prm, n, False, K_STAB, out, tension, work)
        return out.copy()
    return rhs


def test_all_taut_without_floor_is_exactly_eom():
    rng = np.random.default_rng(0)
    for n in (1, 3, 4):
        layout = StateLayout(n, quad_attitudes=True)
        prm = kernel.pack_params(asymmetric_system(n, seed=n).arrays())
        x, u = layout.pack(random_state(rng, n)), rng.normal(size=4 * n)
        a, ta = np.empty(layout.size), np.empty(n)
        b, tb = np.empty(layout.size), np.empty(n)
        kernel.compiled()(x, u, prm, n, True, K_STAB, a, ta, np.empty(kernel.work_size(n)))
        kernel.compiled_hybrid()(x, u, np.ones(n), NO_FLOOR, prm, n, True,
                                               K_STAB, b, tb, np.empty(kernel.work_size(n)))
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ta, tb)


def test_every_cable_slack_is_ballistic_flight():
    """Payload and quads fly free: x(t) = x0 + v t + (u/m - g e3) t^2 / 2 for each, the
    payload spinning steadily about a principal axis."""
    n = 3
    params = asymmetric_system(n, seed=4)
    p = params.arrays()
    p["J0"] = np.diag(np.diag(p["J0"]))         # principal axes, so the spin is steady
    prm = kernel.pack_params(p)
    layout = StateLayout(n, quad_attitudes=False)
    rng = np.random.default_rng(4)
    st = random_state(rng, n, quad_attitudes=False)
    st.Omega0 = np.array([0.0, 0.0, 1.3])
    x = layout.pack(st)
    taut = np.zeros(n)
    for i in range(n):
        switches.slacken(x, i, n, False)
    x[layout["q"]] *= 0.9                         # quads 10 % inside their cable lengths
    pos0, vel0, _, _ = bodies(p, layout, x, taut)
    u = rng.normal(scale=0.3, size=3 * n)
    t = 0.4
    sol = solve_ivp(rates(prm, n, taut, NO_FLOOR, u), (0, t), x, rtol=1e-12, atol=1e-12,
                    method="DOP853")
    pos, vel, R0, W0 = bodies(p, layout, sol.y[:, -1], taut)
    g = np.array([0.0, 0.0, -p["g"]])
    acc = np.vstack([g, u.reshape(n, 3) / p["m"][:, None] + g])
    np.testing.assert_allclose(pos, pos0 + vel0 * t + 0.5 * acc * t**2, atol=1e-9)
    np.testing.assert_allclose(vel, vel0 + acc * t, atol=1e-9)
    np.testing.assert_allclose(W0, st.Omega0, atol=1e-9)


@pytest.mark.parametrize("others_taut", [True, False])
def test_jerk_conserves_momentum_and_loses_the_closed_form_energy(others_taut):
    n = 3
    params = asymmetric_system(n, seed=9)
    p = params.arrays()
    prm = kernel.pack_params(p)
    layout = StateLayout(n, quad_attitudes=False)
    rng = np.random.default_rng(9)
    x = layout.pack(random_state(rng, n, quad_attitudes=False))
    taut = np.ones(n) if others_taut else np.zeros(n)
    for i in (range(1) if others_taut else range(n)):
        switches.slacken(x, i, n, False)
    taut[0] = 0.0
    # Cable 0 at its length with its ends separating at 0.7 m/s.
    e = x[layout["q"]][:3] / np.linalg.norm(x[layout["q"]][:3])
    x[layout["q"].start:layout["q"].start + 3] = e
    iom = layout["omega"].start
    x[iom:iom + 3] += (0.7 / p["l"][0]) * e
    lin0, ang0 = momenta(p, layout, x, taut)
    ke0 = kinetic(p, layout, x, taut)
    closing = p["l"][0] * e @ x[iom:iom + 3]
    impulses = np.zeros(n)
    switches.compiled()["retension"](x, taut, prm, n, False, np.arange(n) == 0,
                                     switches.SWEEPS, impulses)
    P = impulses[0]
    assert taut[0] == 1.0
    lin1, ang1 = momenta(p, layout, x, taut)
    ke1 = kinetic(p, layout, x, taut)
    assert P > 0
    np.testing.assert_allclose(lin1, lin0, atol=1e-12)
    np.testing.assert_allclose(ang1, ang0, atol=1e-12)
    # The loss of a perfectly inelastic collision: v_c P / 2.
    assert ke1 < ke0
    assert ke0 - ke1 == pytest.approx(0.5 * closing * P, rel=1e-10)
    # Afterwards the cable's ends no longer separate.
    pos, vel, _, _ = bodies(p, layout, x, taut)
    attach_v = vel[0] + rotations_from_quaternions(x[layout["quat0"]][None])[0] @ np.cross(
        x[layout["Omega0"]], p["rho"][0])
    assert abs(e @ (attach_v - vel[1])) < 1e-12


def test_slackening_keeps_positions_velocities_and_energy():
    n = 2
    p = asymmetric_system(n, seed=3).arrays()
    layout = StateLayout(n, quad_attitudes=True)
    x = layout.pack(random_state(np.random.default_rng(3), n))
    taut = np.ones(n)
    before = bodies(p, layout, x, taut)
    ke = kinetic(p, layout, x, taut)
    switches.slacken(x, 1, n, True)
    taut[1] = 0.0
    after = bodies(p, layout, x, taut)
    for a, b in zip(before[:2], after[:2]):
        np.testing.assert_allclose(a, b, atol=1e-8)     # the quad moved in by l INSIDE
    assert kinetic(p, layout, x, taut) == pytest.approx(ke, rel=1e-12)


def test_hybrid_autodiff_path_matches_the_compiled_values():
    n = 3
    rng = np.random.default_rng(12)
    layout = StateLayout(n, quad_attitudes=True)
    prm = kernel.pack_params(asymmetric_system(n, seed=2).arrays())
    x = layout.pack(random_state(rng, n))
    switches.slacken(x, 1, n, True)
    x[layout["q"].start + 3:layout["q"].start + 6] *= 0.95
    x[2] = 0.01                                  # the payload touching a floor at 0.02 m
    taut, u, env = np.array([1.0, 0.0, 1.0]), rng.normal(size=4 * n), floor(z=0.02)
    fast, ft = np.empty(layout.size), np.empty(n)
    kernel.compiled_hybrid()(x, u, taut, env, prm, n, True, K_STAB, fast, ft,
                                           np.empty(kernel.work_size(n)))
    slow = np.empty(layout.size, dtype=object)
    st = np.empty(n, dtype=object)
    kernel.python_hybrid()(InitializeAutoDiff(x).ravel(), u, taut, env, prm,
                                         n, True, K_STAB, slow, st,
                                         np.empty(kernel.work_size(n), dtype=object))
    np.testing.assert_allclose(ExtractValue(slow).ravel(), fast, rtol=0, atol=1e-12)
    assert ft[1] == 0.0


def test_payload_dropped_on_the_floor_comes_to_rest_on_it():
    """Every cable slack, the quads held up (thrust = weight): the paper's triangle falls
    5 cm onto the floor (1 m/s, a firm set-down), slides to a stop and rests with its three
    corners sunk by the static sink (m0 g / 3 each on a spring of that sink). During the
    impact the floor gives at most about v / w, w = sqrt(g / sink) its natural frequency."""
    n = 3
    p = without_drag(paper_triangle_system()).arrays()
    prm = kernel.pack_params(p)
    layout = StateLayout(n, quad_attitudes=False)
    st = random_state(np.random.default_rng(1), n, quad_attitudes=False, rate_scale=0.0)
    st.R0, st.q = np.identity(3), np.tile([0.0, 0.0, -1.0], (n, 1))
    st.v0, st.Omega0, st.omega = np.array([0.4, 0.0, 0.0]), np.zeros(3), np.zeros((n, 3))
    x = layout.pack(st)
    drop = 0.05
    x[2] = drop - p["rho"][:, 2].min()           # lowest corner 5 cm up
    taut = np.zeros(n)
    for i in range(n):
        switches.slacken(x, i, n, False)
    u = (p["m"][:, None] * np.array([0.0, 0.0, p["g"]])).ravel()
    env = floor(z=0.0)
    sol = solve_ivp(rates(prm, n, taut, env, u), (0, 2.0), x, rtol=1e-9, atol=1e-10,
                    method="LSODA", max_step=1e-3)
    corners = np.array([sol.y[2] + (rotations_from_quaternions(sol.y[layout["quat0"]].T)
                                    @ p["rho"][i])[:, 2] for i in range(n)])
    v_impact = np.sqrt(2 * p["g"] * drop)
    give = v_impact / np.sqrt(p["g"] / env[2])
    assert corners.min() > -1.5 * give and give < 5e-3
    end = sol.y[:, -1]
    assert np.linalg.norm(end[layout["v0"]]) < 1e-3          # at rest
    assert end[0] - x[0] > 0.01                               # after sliding
    np.testing.assert_allclose(corners[:, -1], -env[2], rtol=0.05)


def _plant_run(hybrid, u_scale, duration, accuracy=1e-10, samples=200):
    """Thrust-vector PayloadQuadsPlant of the paper's triangle from hover, quad 0's thrust
    scaled by u_scale; returns (plant, times, states, modes, jerk counts) sampled along."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource
    from qpdrake.model.plant import PayloadQuadsPlant
    params = without_drag(paper_triangle_system())   # the mechanics alone, in a vacuum
    builder = DiagramBuilder()
    plant = builder.AddSystem(PayloadQuadsPlant(params, input_mode="thrust_vector",
                                                hybrid=hybrid))
    u = plant.HoverInput().reshape(params.n, 3).copy()
    u[0] *= u_scale
    u[1, 0] += 0.02                              # a sideways push, so the swing is 3-D
    source = builder.AddSystem(ConstantVectorSource(u.ravel()))
    builder.Connect(source.get_output_port(), plant.get_input_port())
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    context.SetAccuracy(accuracy)
    simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    pc = plant.GetMyMutableContextFromRoot(context)
    plant.SetState(pc, plant.HoverState())
    times, states, modes, jerks = [], [], [], []
    for t in np.linspace(0, duration, samples + 1)[1:]:
        simulator.AdvanceTo(t)
        times.append(t)
        states.append(pc.get_continuous_state_vector().CopyToVector())
        modes.append(plant.taut(pc).copy())
        jerks.append(plant.GetOutputPort("cable_jerks").Eval(pc)[0::JERK_FIELDS].sum() if hybrid else 0)
    return plant, u, np.array(times), np.array(states), np.array(modes), np.array(jerks)


def test_hybrid_plant_with_taut_cables_flies_as_todays_plant():
    _, _, _, A, _, _ = _plant_run(False, 1.0, 1.0, samples=10)
    _, _, _, B, modes, _ = _plant_run(True, 1.0, 1.0, samples=10)
    assert modes.min() == 1.0                      # nothing went slack
    np.testing.assert_allclose(B, A, rtol=0, atol=1e-12)


def test_work_energy_is_kept_between_switches_and_only_jerks_lose_it():
    """Constant thrust vectors: H = E - sum_i u_i . x_i is conserved by the smooth motion
    (taut or slack), kept by a cable going slack, and lowered only by a jerk."""
    plant, u, t, X, modes, jerks = _plant_run(True, 0.3, 1.0)
    p = plant.params.arrays()
    layout = plant.layout
    m = np.concatenate([[p["m0"]], p["m"]])
    H = []
    for x, taut in zip(X, modes):
        pos, vel, R0, W0 = bodies(p, layout, x, taut > 0.5)
        E = (0.5 * (m * (vel * vel).sum(axis=1)).sum() + 0.5 * W0 @ p["J0"] @ W0
             + p["g"] * (m * pos[:, 2]).sum())
        H.append(E - (u * pos[1:]).sum())
    H = np.array(H)
    dH = np.diff(H)
    jerked = np.diff(jerks) > 0
    assert jerked.any() and (modes < 0.5).any()     # it did go slack and jerk taut
    scale = abs(H).max()
    # Kept to the integrator's accuracy between switches: measured |dH| <= 1.5e-10 J, 3e-9
    # of the energy's scale; the bound is 5e-9 of it.
    assert np.all(dH[~jerked] == pytest.approx(0.0, abs=5e-9 * scale)), dH[~jerked]
    assert np.all(dH[jerked] < 0)


def test_compiled_stepper_switches_where_drakes_witnesses_do():
    """Plant + PIDs with quad 0's thrust cut to 30 %: its cable goes slack, jerks taut,
    and so on. The compiled stepper (bisected switches, RK4 at 1 ms) and Drake's
    integrator with witness functions (accuracy 1e-10) agree on the jerks and the state."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource
    from qpdrake.model import pid_kernel, stepper
    from qpdrake.model.attitude_pid import AttitudePid
    from qpdrake.model.plant import PayloadQuadsPlant
    params = without_drag(paper_triangle_system())   # the mechanics alone, in a vacuum
    n = params.n
    builder = DiagramBuilder()
    plant = builder.AddSystem(PayloadQuadsPlant(params, hybrid=True))
    pid = builder.AddSystem(AttitudePid(params.quads))
    builder.Connect(pid.GetOutputPort("thrust_moment"), plant.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), pid.GetInputPort("plant_state"))
    cmd = np.zeros((n, 4))
    cmd[:, 3] = plant.HoverInput().reshape(n, 4)[:, 0]
    cmd[0, 3] *= 0.3
    cmd[1, 0] = 0.05
    source = builder.AddSystem(ConstantVectorSource(cmd.ravel()))
    builder.Connect(source.get_output_port(), pid.GetInputPort("commands"))
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    context.SetAccuracy(1e-10)
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    pc = plant.GetMyMutableContextFromRoot(context)
    plant.SetState(pc, plant.HoverState())
    x = pc.get_continuous_state_vector().CopyToVector()
    duration = 0.6
    simulator.AdvanceTo(duration)
    want_x = pc.get_continuous_state_vector().CopyToVector()
    want_jerks = plant.GetOutputPort("cable_jerks").Eval(pc)
    want_taut = plant.taut(pc).copy()

    integ, taut = np.zeros(3 * n), np.ones(n)
    slack, jerks, tension = np.zeros(n), np.zeros(JERK_FIELDS * n), np.zeros(n)
    step = stepper.compiled_step()
    for k in range(60):
        step(x, integ, cmd.ravel(), cmd.ravel(), 0.0, 0.01, 0.001, np.ones(n), taut,
             NO_FLOOR, kernel.pack_params(params.arrays()),
             pid_kernel.pack_pid_params(params.quads), n, 10.0, True, slack, jerks,
             0.01 * k, tension)
    assert want_jerks[0::JERK_FIELDS].sum() >= 1                      # something did jerk
    np.testing.assert_array_equal(taut, want_taut)
    f = JERK_FIELDS
    np.testing.assert_array_equal(jerks[0::f], want_jerks[0::f])
    # Measured: jerk times 6.8e-9 s apart, impulses 1.2e-7 and 3.3e-7 relative, the state
    # 2.2e-8: the bounds are about ten times those.
    np.testing.assert_allclose(jerks[2::f], want_jerks[2::f], atol=1e-7)   # when, s
    np.testing.assert_allclose(jerks[1::f], want_jerks[1::f], rtol=3e-6)   # impulse
    np.testing.assert_allclose(jerks[3::f], want_jerks[3::f], rtol=3e-6)   # the last one's
    np.testing.assert_allclose(x, want_x, atol=2e-7)


def test_stiff_spring_cables_converge_to_the_hybrid_model():
    """The independent maximal-coordinate model with tension-only spring-damper cables
    (tests/spring_reference.py) approaches the hybrid trajectory as the stiffness grows,
    through a slack phase and its jerks (quad 0 at 30 % thrust for 0.6 s)."""
    from spring_reference import SpringCables
    from qpdrake.model.hover import hover_equilibrium
    plant, u, t, X, modes, jerks = _plant_run(True, 0.3, 0.6, samples=1)
    assert jerks[-1] >= 1
    p = plant.params.arrays()
    layout = plant.layout
    want, _, _, _ = bodies(p, layout, X[-1], modes[-1] > 0.5)
    hover = hover_equilibrium(plant.params, check_thrust_limits=False)
    start = plant.HoverState()
    errors = []
    stiffness = (1e3, 1e4, 1e5)
    for k in stiffness:
        model = SpringCables(p, u, k)
        attach = start.x0 + p["rho"] @ start.R0.T
        xq = attach + (p["l"] + hover.tensions / k)[:, None] * np.array([0.0, 0.0, 1.0])
        y = model.fly(model.pack(start.x0, start.R0, start.v0, start.Omega0, xq,
                                 np.zeros((3, 3))), 0.6)
        got = np.vstack([y[:3], y[13:22].reshape(3, 3)])
        errors.append(np.max(np.linalg.norm(got - want, axis=1)))
    # Order: decades of error per decade of stiffness.
    rates = np.log10(np.array(errors[:-1]) / errors[1:]) / np.diff(np.log10(stiffness))
    print("spring model: stiffness", stiffness, "max position error (m)", errors,
          "order", rates)
    # First order in 1/k (measured: 1.29e-4, 1.21e-5 and 1.19e-6 m at 1e3, 1e4 and 1e5 N/m,
    # x10 per decade of stiffness: orders 1.03 and 1.01).
    assert np.all(np.diff(errors) < 0)
    assert errors[-1] < 2e-6
    assert 0.9 < rates.min() and rates.max() < 1.1
