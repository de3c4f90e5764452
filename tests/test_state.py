"""Named state access and the constraint manifolds over a long run."""

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import EventStatus

from helpers import random_state
from qpdrake import PayloadQuadsPlant, paper_triangle_system
from qpdrake.model.linalg import rotations_from_quaternions
from qpdrake.sim.demo import swinging_state


@pytest.mark.parametrize("mode", ["thrust_moment", "thrust_vector"])
def test_set_and_get_state_round_trip(mode):
    plant = PayloadQuadsPlant(paper_triangle_system(), input_mode=mode)
    context = plant.CreateDefaultContext()
    st = random_state(np.random.default_rng(2), 3, quad_attitudes=(mode == "thrust_moment"))
    plant.SetState(context, st)
    back = plant.GetState(context)
    for name in ["x0", "R0", "v0", "Omega0", "q", "omega"] + (
            ["R", "Omega"] if mode == "thrust_moment" else []):
        np.testing.assert_allclose(getattr(back, name), getattr(st, name), atol=1e-14, err_msg=name)
    names = plant.layout.names()
    assert len(names) == plant.layout.size and len(set(names)) == len(names)
    x = context.get_continuous_state_vector().CopyToVector()
    assert x[names.index("omega[2].y")] == pytest.approx(st.omega[2, 1], abs=1e-15)
    assert x[names.index("v0.z")] == st.v0[2]


def test_bad_states_are_refused():
    plant = PayloadQuadsPlant(paper_triangle_system())
    context = plant.CreateDefaultContext()
    st = plant.HoverState()
    st.q[1] = [0.0, 0.0, -2.0]
    with pytest.raises(ValueError, match=r"PlantState\.q"):
        plant.SetState(context, st)
    st = plant.HoverState()
    st.omega[0] = [0.0, 0.0, 1.0]  # along the cable: a spin the model does not have
    with pytest.raises(ValueError, match=r"PlantState\.omega"):
        plant.SetState(context, st)
    design = PayloadQuadsPlant(paper_triangle_system(), input_mode="thrust_vector")
    with pytest.raises(ValueError, match=r"PlantState\.R"):
        design.SetState(design.CreateDefaultContext(), plant.HoverState())


def _drift_run(stabilization_rate, duration=60.0, accuracy=1e-4):
    plant = PayloadQuadsPlant(paper_triangle_system(), stabilization_rate=stabilization_rate)
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    st = swinging_state(plant, swing_deg=20, twist_rate=0.5)
    st.Omega[:] = [[0, 0, 1.0], [0, 0, -2.0], [0, 0, 0.5]]  # yaw spins keep thrust vertical
    plant.SetState(context, st)
    plant.get_input_port().FixValue(context, plant.HoverInput())
    ResetIntegratorFromFlags(simulator, "runge_kutta3", 0.01)
    simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    L = plant.layout
    worst = dict(q_out=0.0, R_out=0.0, s_stored=0.0, quat_stored=0.0)

    def monitor(root):
        x = root.get_continuous_state_vector().CopyToVector()
        q = plant.GetOutputPort("cable_directions").Eval(root).reshape(-1, 3)
        R = rotations_from_quaternions(x[L.all_quaternions].reshape(-1, 4))
        worst["q_out"] = max(worst["q_out"], np.max(np.abs(np.linalg.norm(q, axis=1) - 1)))
        RtR = np.einsum("kji,kjl->kil", R, R)
        worst["R_out"] = max(worst["R_out"], np.max(np.abs(RtR - np.identity(3))))
        s = np.linalg.norm(x[L["q"]].reshape(-1, 3), axis=1)
        quat = np.linalg.norm(x[L.all_quaternions].reshape(-1, 4), axis=1)
        worst["s_stored"] = max(worst["s_stored"], np.max(np.abs(s - 1)))
        worst["quat_stored"] = max(worst["quat_stored"], np.max(np.abs(quat - 1)))
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    simulator.AdvanceTo(duration)
    return worst


def test_constraints_hold_over_60_s():
    """|q_i| = 1 and R^T R = I as the dynamics and outputs see them, at a loose accuracy."""
    stabilised = _drift_run(10.0)
    assert stabilised["q_out"] < 1e-8 and stabilised["R_out"] < 1e-8, stabilised
    # The stored coordinates drift by integrator error only; the stabilising term
    # keeps that drift several times smaller than with no stabilisation at all.
    free = _drift_run(0.0)
    assert free["q_out"] < 1e-8 and free["R_out"] < 1e-8
    assert stabilised["s_stored"] * 5 < free["s_stored"], (stabilised, free)
    assert stabilised["quat_stored"] * 5 < free["quat_stored"], (stabilised, free)
    assert stabilised["s_stored"] < 1e-4


def test_stored_coordinates_stay_close_at_tight_accuracy():
    """Long-horizon: at accuracy 1e-6 the stored quaternions and cable vectors stay within 1e-7."""
    worst = _drift_run(10.0, duration=60.0, accuracy=1e-6)
    assert worst["q_out"] < 1e-12 and worst["R_out"] < 1e-12, worst
    assert worst["s_stored"] < 1e-7 and worst["quat_stored"] < 1e-7, worst


def test_a_whole_log_unpacks_as_each_of_its_rows_does():
    # unpack_all (the metrics' batch read) against unpack row by row, slack cables
    # included, and the batch kinematics against the single-state ones: exactly.
    from qpdrake.model import dynamics
    from qpdrake.model.state import StateLayout
    rng = np.random.default_rng(7)
    params = paper_triangle_system()
    n, p = params.n, params.arrays()
    layout = StateLayout(n, quad_attitudes=True)
    X = np.array([layout.pack(random_state(rng, n)) for _ in range(40)])
    X[:, layout["quat0"]] *= rng.uniform(0.5, 2.0, size=(40, 1))   # off the unit sphere
    modes = (rng.random((40, n)) > 0.3).astype(float)
    # a slack cable's slot holds r_i, |r_i| < 1, and r_i'
    X[:, layout["q"]] *= np.repeat(np.where(modes > 0.5, 1.0, 0.7), 3, axis=1)
    batch = layout.unpack_all(X, modes)
    assert batch.q.shape == (40, n, 3) and batch.R.shape == (40, n, 3, 3)
    for k, x in enumerate(X):
        st = layout.unpack(x, modes[k])
        for name in ("x0", "R0", "v0", "Omega0", "q", "omega", "R", "Omega"):
            np.testing.assert_array_equal(getattr(batch, name)[k], getattr(st, name), name)
        for f in (dynamics.attachment_points, dynamics.quad_positions,
                  dynamics.quad_velocities, dynamics.com_velocity):
            np.testing.assert_array_equal(f(p, batch)[k], f(p, st), f.__name__)
    assert not np.allclose(np.linalg.norm(batch.q, axis=-1), 1.0)   # the slack rows kept r_i
    # no rows (a flight that never reached phase flight): empty, shaped arrays
    empty = layout.unpack_all(X[:0])
    assert empty.R.shape == (0, n, 3, 3) and dynamics.com_velocity(p, empty).shape == (0, 3)
