"""The simulated Vehicles block: plant + onboard attitude PIDs + motion capture.

Its ports are the contract a hardware replacement must keep (issue #5):

- input  ``commands`` (4n): per quad [roll_d (rad), pitch_d (rad), yaw_d (rad), thrust_d (N)],
  what a ground station sends a drone;
- output ``measured_state`` (PayloadQuadsPlant layout): the ground station's estimate,
  rebuilt from mocap poses (mocap.py);
- output ``true_state`` (same layout): ground truth, for logs and metrics only;
- output ``cable_tensions`` (n, N): ground truth, for logs and metrics only.
"""

from pydrake.systems.framework import DiagramBuilder

from .attitude_pid import AttitudePid
from .mocap import MocapEstimator, MocapSettings
from .plant import PayloadQuadsPlant


def add_plant_and_pids(builder, params):
    """Add the plant and the onboard attitude PIDs (reading their own IMU: the true state)
    to ``builder``, wired together; returns (plant, pid). The PID's ``commands`` input is
    left open."""
    plant = builder.AddNamedSystem("plant", PayloadQuadsPlant(params))
    pid = builder.AddNamedSystem("attitude_pid", AttitudePid(params.quads))
    builder.Connect(pid.GetOutputPort("thrust_moment"), plant.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), pid.GetInputPort("plant_state"))
    return plant, pid


def make_simulated_vehicles(params, mocap=None):
    """Build the simulated Vehicles Diagram (ports in the module docstring)."""
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    estimator = builder.AddNamedSystem("mocap", MocapEstimator(params, mocap or MocapSettings()))
    builder.Connect(plant.GetOutputPort("state"), estimator.GetInputPort("true_state"))
    builder.ExportInput(pid.GetInputPort("commands"), "commands")
    builder.ExportOutput(estimator.GetOutputPort("measured_state"), "measured_state")
    builder.ExportOutput(plant.GetOutputPort("state"), "true_state")
    builder.ExportOutput(plant.GetOutputPort("cable_tensions"), "cable_tensions")
    diagram = builder.Build()
    diagram.set_name("vehicles")
    return diagram
