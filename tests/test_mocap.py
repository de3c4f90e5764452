"""The motion-capture model and the state the ground station rebuilds from poses."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from qpdrake import PayloadQuadsPlant, paper_triangle_system
from qpdrake.sim.demo import swinging_state
from qpdrake.sim.mocap import MocapEstimator, MocapSettings


def _swinging_run(settings, duration=1.0):
    params = paper_triangle_system()
    builder = DiagramBuilder()
    plant = builder.AddSystem(PayloadQuadsPlant(params))
    source = builder.AddSystem(ConstantVectorSource(plant.HoverInput()))
    mocap = builder.AddSystem(MocapEstimator(params, settings))
    builder.Connect(source.get_output_port(), plant.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), mocap.GetInputPort("true_state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-7)
    context = simulator.get_mutable_context()
    st = swinging_state(plant, swing_deg=15, twist_rate=0.5)
    plant.SetState(plant.GetMyMutableContextFromRoot(context), st)
    # Drake handles the frame due at `duration` at the start of the next step, so step
    # just past it: the newest frame is then stamped `duration`.
    simulator.AdvanceTo(duration + 1e-9)
    measured = mocap.layout.unpack(mocap.GetOutputPort("measured_state").Eval(
        mocap.GetMyContextFromRoot(context)))
    frame_time = mocap.GetOutputPort("frame_time").Eval(mocap.GetMyContextFromRoot(context))[0]
    truth = plant.GetState(plant.GetMyContextFromRoot(context))
    return measured, truth, frame_time


def test_estimate_follows_truth_at_100_hz():
    measured, truth, frame_time = _swinging_run(MocapSettings(rate_hz=100.0))
    assert frame_time == pytest.approx(1.0)
    np.testing.assert_allclose(measured.x0, truth.x0, atol=1e-8)
    np.testing.assert_allclose(measured.q, truth.q, atol=1e-8)
    # Rates come from differencing frames 10 ms apart: first-order accurate, so the
    # error is about half a frame of the acceleration, well under 10 % of the rate.
    swing_rate = np.max(np.linalg.norm(truth.omega, axis=1))
    assert swing_rate > 0.1
    assert np.max(np.abs(measured.omega - truth.omega)) < 0.1 * swing_rate
    assert np.max(np.abs(measured.Omega0 - truth.Omega0)) < 0.1 * np.linalg.norm(truth.Omega0)


def test_latency_and_noise():
    _, _, frame_time = _swinging_run(MocapSettings(rate_hz=50.0, latency_frames=3))
    assert frame_time == pytest.approx(1.0 - 3 / 50.0)
    noisy, truth, _ = _swinging_run(MocapSettings(position_noise_m=1e-3,
                                                  orientation_noise_rad=1e-3, seed=4))
    err = np.linalg.norm(noisy.x0 - truth.x0)
    assert 1e-5 < err < 1e-2
    assert np.allclose(np.linalg.norm(noisy.q, axis=1), 1.0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="rate_hz"):
        MocapEstimator(paper_triangle_system(), MocapSettings(rate_hz=0.0))
