"""The plant against an independent MultibodyPlant model of the same mechanism.

mbp_reference.py builds the mechanism from Drake's rigid-body machinery
(universal joints, massless links, ball joints, Propeller forces); agreement
of accelerations and trajectories checks our reduced equations of motion.
"""

import numpy as np
import pytest

from helpers import asymmetric_system, random_state, with_random_drag
from mbp_reference import MultibodyReference
from qpdrake import PayloadQuadsPlant


def reference_for(sysp, wind=(0.0, 0.0, 0.0)):
    a = sysp.arrays()
    return MultibodyReference(a["m0"], a["J0"], a["rho"], a["m"], a["J"], a["l"], g=a["g"],
                              drag0=a["drag0"], drags=a["drag"], wind=wind)


def our_accelerations(plant, context, st):
    """Accelerations in the reference's terms from our plant's state derivative."""
    xdot = plant.EvalTimeDerivatives(context).CopyToVector()
    L = plant.layout
    n = plant.n
    return dict(a0=xdot[L["v0"]], dOmega0=xdot[L["Omega0"]],
                domega=xdot[L["omega"]].reshape(n, 3), dOmega=xdot[L["Omega"]].reshape(n, 3),
                tension=plant.GetOutputPort("cable_tensions").Eval(context))


def weight_share(sysp):
    """Each quad's weight plus an n-th of the payload's, N (no hover needed)."""
    a = sysp.arrays()
    return (a["m"] + a["m0"] / sysp.n) * a["g"]


def rel_err(ours, ref):
    return np.linalg.norm(np.ravel(ours) - np.ravel(ref)) / max(np.linalg.norm(ref), 1e-12)


@pytest.mark.parametrize("n, air", [(1, False), (2, False), (3, False), (4, False),
                                    (6, False), (2, True), (3, True)])
def test_accelerations_match_multibody_plant(n, air):
    """air: random drag on every body and a steady wind, as MultibodyPlant applies them
    (mbp_reference.AirDragForces) and our kernel does."""
    rng = np.random.default_rng(100 + n)
    sysp = asymmetric_system(n, seed=10 + n)
    wind = np.zeros(3)
    if air:
        sysp, wind = with_random_drag(sysp, rng, scale=5.0), rng.normal(size=3)
    plant = PayloadQuadsPlant(sysp, wind_input=air)
    context = plant.CreateDefaultContext()
    if air:
        plant.GetInputPort("wind_velocity").FixValue(context, wind)
    ref = reference_for(sysp, wind)
    worst = {}
    for trial in range(20):
        st = random_state(rng, n, max_cable_angle_deg=40, max_payload_angle=0.5)
        f = weight_share(sysp) * rng.uniform(0.6, 1.4, n)
        M = rng.normal(size=(n, 3)) * 1e-3
        plant.SetState(context, st)
        plant.GetInputPort("thrust_moment").FixValue(context, np.c_[f, M].ravel())
        ref.set_state(st.x0, st.R0, st.v0, st.Omega0, st.q, st.omega, st.R, st.Omega)
        ref.set_inputs(f, M)
        expected = ref.accelerations()
        got = our_accelerations(plant, context, st)
        for key in ("a0", "dOmega0", "domega", "dOmega", "tension"):
            worst[key] = max(worst.get(key, 0.0), rel_err(got[key], expected[key]))
    assert max(worst.values()) < 1e-8, worst


def test_trajectories_match_multibody_plant():
    """2 s from a swinging, spinning state under constant thrust and moments (3 quads)."""
    from pydrake.systems.analysis import Simulator, ResetIntegratorFromFlags
    n = 3
    sysp = asymmetric_system(n, seed=7)
    plant = PayloadQuadsPlant(sysp)
    rng = np.random.default_rng(3)
    st = random_state(rng, n, max_cable_angle_deg=25, max_payload_angle=0.3, rate_scale=0.5)
    f = weight_share(sysp) * 1.05
    M = rng.normal(size=(n, 3)) * 2e-5
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    plant.SetState(context, st)
    plant.get_input_port().FixValue(context, np.c_[f, M].ravel())
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.01)
    simulator.get_mutable_integrator().set_target_accuracy(1e-12)
    ref = reference_for(sysp)
    ref.set_state(st.x0, st.R0, st.v0, st.Omega0, st.q, st.omega, st.R, st.Omega)
    ref.set_inputs(f, M)
    times = [0.5, 1.0, 1.5, 2.0]
    expected = ref.simulate(2.0, times)
    errors = []
    for t, exp in zip(times, expected):
        simulator.AdvanceTo(t)
        got = plant.GetState(context)
        errors.append(max(np.max(np.abs(got.x0 - exp["x0"])),
                          np.max(np.abs(got.R0 - exp["R0"])),
                          np.max(np.abs(got.q - exp["q"])),
                          np.max(np.abs(got.omega - exp["omega"])) * 0.1,
                          np.max(np.abs(got.R - exp["R"]))))
    # The run must actually move: the payload travels and the cables swing.
    assert np.linalg.norm(expected[-1]["x0"] - st.x0) > 0.05
    assert max(errors) < 1e-6, errors
