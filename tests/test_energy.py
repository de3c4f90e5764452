"""Energy: the equations of motion do exactly the work the thrusts and moments put in.

E (docs/dynamics.md) is computed from positions and velocities alone
(dynamics.energy), independently of the accelerations; these tests tie the two.
"""

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from helpers import asymmetric_system, random_state, with_random_drag, without_drag
from qpdrake import PayloadQuadsPlant, paper_triangle_system
from qpdrake.model import dynamics


def _directional_derivatives(plant, x, xdot, u, ports):
    """d/dt of output ports along the motion xdot, by forward-mode AutoDiff of the outputs."""
    ad = plant.ToAutoDiffXd()
    context = ad.CreateDefaultContext()
    context.SetContinuousState(InitializeAutoDiff(x, xdot[:, None]).ravel())
    ad.get_input_port().FixValue(context, InitializeAutoDiff(u, np.zeros((len(u), 1))).ravel())
    out = {}
    for name in ports:
        value = ad.GetOutputPort(name).Eval(context)
        out[name] = (ExtractValue(value).ravel(), ExtractGradient(value)[:, 0])
    return out


def _random_input(rng, sysp, mode):
    """Thrust about each quad's weight share (any direction in thrust-vector mode)."""
    a, n = sysp.arrays(), sysp.n
    share = (a["m"] + a["m0"] / n) * a["g"]
    if mode == "thrust_moment":
        return np.c_[share * rng.uniform(0.5, 1.5, n), rng.normal(size=(n, 3)) * 1e-3].ravel()
    return (share[:, None] * (np.array([0, 0, 1.0]) + 0.5 * rng.normal(size=(n, 3)))).ravel()


@pytest.mark.parametrize("n, mode", [(2, "thrust_moment"), (3, "thrust_vector"),
                                     (4, "thrust_moment"), (6, "thrust_vector")])
def test_power_balance_at_random_states(n, mode):
    """dE/dt = sum u_i . x_i' + sum Omega_i . M_i at random states and inputs."""
    sysp = asymmetric_system(n, seed=n) if n != 3 else without_drag(paper_triangle_system())
    plant = PayloadQuadsPlant(sysp, input_mode=mode)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(20 + n)
    for _ in range(10):
        st = random_state(rng, n, quad_attitudes=(mode == "thrust_moment"))
        plant.SetState(context, st)
        u = _random_input(rng, sysp, mode)
        plant.get_input_port().FixValue(context, u)
        x = context.get_continuous_state_vector().CopyToVector()
        xdot = plant.EvalTimeDerivatives(context).CopyToVector()
        d = _directional_derivatives(plant, x, xdot, u, ["energy", "quad_positions"])
        dE = d["energy"][1][0]
        xq_dot = d["quad_positions"][1].reshape(n, 3)
        if mode == "thrust_moment":
            f, M = u.reshape(n, 4)[:, 0], u.reshape(n, 4)[:, 1:]
            thrust = f[:, None] * st.R[:, :, 2]
            terms = np.concatenate([np.sum(thrust * xq_dot, 1), np.sum(st.Omega * M, 1)])
        else:
            terms = np.sum(u.reshape(n, 3) * xq_dot, 1)
        scale = np.sum(np.abs(terms))
        assert abs(dE - np.sum(terms)) < 1e-9 * scale, (dE, np.sum(terms))


def _law(drag, v, W):
    """The drag law of docs/dynamics.md, written out in numpy: (force, moment) in the body
    axes of a body moving at v (its axes, relative to the air) and turning at W."""
    c = np.asarray(drag.vector()).reshape(4, 3)
    return -(c[0] + c[1] * np.abs(v)) * v, -(c[2] + c[3] * np.abs(W)) * W


@pytest.mark.parametrize("n, mode", [(2, "thrust_moment"), (3, "thrust_vector"),
                                     (3, "thrust_moment"), (4, "thrust_moment")])
def test_power_balance_with_drag_and_wind(n, mode):
    """dE/dt = thrust and moment power + the drag's power on every body, at random states,
    inputs, drag coefficients and winds: the drag force really acts where the law says,
    through the reduced equations. Drag power is computed here from the law and the bodies'
    velocities (by AutoDiff of the position outputs), the EOM from the kernel."""
    rng = np.random.default_rng(40 + n)
    base = asymmetric_system(n, seed=n) if n != 3 else paper_triangle_system()
    for trial in range(6):
        sysp = with_random_drag(base, rng, scale=5.0)
        plant = PayloadQuadsPlant(sysp, input_mode=mode, wind_input=True)
        context = plant.CreateDefaultContext()
        st = random_state(rng, n, quad_attitudes=(mode == "thrust_moment"))
        plant.SetState(context, st)
        u = _random_input(rng, sysp, mode)
        wind = rng.normal(size=3) * 2.0
        plant.GetInputPort(mode).FixValue(context, u)
        plant.GetInputPort("wind_velocity").FixValue(context, wind)
        x = context.get_continuous_state_vector().CopyToVector()
        xdot = plant.EvalTimeDerivatives(context).CopyToVector()
        ad = plant.ToAutoDiffXd()
        adc = ad.CreateDefaultContext()
        adc.SetContinuousState(InitializeAutoDiff(x, xdot[:, None]).ravel())
        ad.GetInputPort(mode).FixValue(adc, InitializeAutoDiff(u, np.zeros((len(u), 1))).ravel())
        ad.GetInputPort("wind_velocity").FixValue(adc, InitializeAutoDiff(wind, np.zeros((3, 1))).ravel())
        E = ad.GetOutputPort("energy").Eval(adc)
        dE = ExtractGradient(E)[0, 0]
        xq_dot = ExtractGradient(ad.GetOutputPort("quad_positions").Eval(adc))[:, 0].reshape(n, 3)
        power = []
        F, M = _law(sysp.payload.drag, st.R0.T @ (st.v0 - wind), st.Omega0)
        power.append((st.R0 @ F) @ st.v0 + M @ st.Omega0)
        for i in range(n):
            if mode == "thrust_moment":
                Ri, Wi = st.R[i], st.Omega[i]
                f, Mi = u.reshape(n, 4)[i, 0], u.reshape(n, 4)[i, 1:]
                power += [f * Ri[:, 2] @ xq_dot[i], Wi @ Mi]
            else:
                Ri, Wi = np.eye(3), np.zeros(3)     # the design model: world axes, no spin
                power.append(u.reshape(n, 3)[i] @ xq_dot[i])
            F, M = _law(sysp.quads[i].drag, Ri.T @ (xq_dot[i] - wind), Wi)
            power.append((Ri @ F) @ xq_dot[i] + M @ Wi)
        drag_power = power[0] + sum(power[3::3] if mode == "thrust_moment" else power[2::2])
        # The drag must matter for the check to mean anything.
        assert abs(drag_power) > 0.02 * np.sum(np.abs(power))
        assert abs(dE - sum(power)) < 1e-9 * np.sum(np.abs(power)), (dE, sum(power))


def _conservation_run(sysp, st, u, duration, accuracy):
    plant = PayloadQuadsPlant(sysp, input_mode="thrust_vector")
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    plant.SetState(context, st)
    plant.get_input_port().FixValue(context, u)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.01)
    simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    p = sysp.arrays()
    U = u.reshape(-1, 3)

    def conserved_and_kinetic():
        s = plant.GetState(context)
        E = dynamics.energy(p, s)
        potential = p["g"] * (p["m0"] * s.x0[2] + np.sum(p["m"] * dynamics.quad_positions(p, s)[:, 2]))
        return E - np.sum(U * dynamics.quad_positions(p, s)), E - potential

    C0, _ = conserved_and_kinetic()
    drift, kinetic = [], []
    for t in np.linspace(0.5, duration, int(duration * 2)):
        simulator.AdvanceTo(t)
        C, K = conserved_and_kinetic()
        drift.append(C - C0)
        kinetic.append(K)
    return np.array(drift), np.array(kinetic), plant.GetState(context)


def test_energy_conserved_under_constant_thrust():
    """E - sum u_i . x_i stays put over 10 s (swinging triangle under constant thrust
    vectors, in a vacuum)."""
    sysp = without_drag(paper_triangle_system())
    plant = PayloadQuadsPlant(sysp, input_mode="thrust_vector")
    rng = np.random.default_rng(5)
    st = random_state(rng, 3, quad_attitudes=False, max_cable_angle_deg=30, rate_scale=0.5)
    u = plant.HoverInput() + rng.normal(size=9) * 0.01
    drift, kinetic, end = _conservation_run(sysp, st, u, 10.0, 1e-12)
    # The run exchanges real energy: kinetic energy varies by a lot over the run.
    assert kinetic.max() > 2 * kinetic.min()
    assert np.max(np.abs(drift)) < 1e-9 * kinetic.max(), (np.max(np.abs(drift)), kinetic.max())
