"""The simulated Vehicles block: plant + onboard attitude PIDs + motion capture.

Its ports are the contract the hardware replacement (link.hardware_vehicles) keeps:

- input  ``commands`` (4n): per quad [roll_d (rad), pitch_d (rad), yaw_d (rad), thrust_d (N)],
  what a ground station sends a drone;
- output ``measured_state`` (PayloadQuadsPlant layout): the ground station's estimate,
  rebuilt from mocap poses (mocap.py);
- output ``true_state`` (same layout): ground truth, for logs and metrics only;
- output ``cable_tensions`` (n, N): ground truth, for logs and metrics only;
- output ``cable_stretch`` (n): each cable's |attachment - quad| / length from the mocap
  poses, what the ground station can tell of a cable being taut (1) or slack (< 1).
"""

from pydrake.systems.framework import DiagramBuilder

from ..model.airframe import add_plant_and_pids
from .mocap import MocapEstimator, MocapSettings


def make_simulated_vehicles(params, mocap=None, hybrid=False, floor=None, floor_z=0.0,
                            wind=None):
    """Build the simulated Vehicles Diagram (ports in the module docstring); hybrid, floor
    and floor_z as PayloadQuadsPlant takes them, wind a model.wind.WindSettings (None:
    still air). A hybrid plant adds the outputs ``cable_taut`` and ``cable_jerks``
    (model/hybrid.py)."""
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params, hybrid=hybrid, floor=floor,
                                    floor_z=floor_z, wind=wind)
    estimator = builder.AddNamedSystem("mocap", MocapEstimator(params, mocap or MocapSettings()))
    builder.Connect(plant.GetOutputPort("state"), estimator.GetInputPort("true_state"))
    builder.ExportInput(pid.GetInputPort("commands"), "commands")
    builder.ExportOutput(estimator.GetOutputPort("measured_state"), "measured_state")
    builder.ExportOutput(plant.GetOutputPort("state"), "true_state")
    builder.ExportOutput(plant.GetOutputPort("cable_tensions"), "cable_tensions")
    builder.ExportOutput(estimator.GetOutputPort("cable_stretch"), "cable_stretch")
    if hybrid:
        for name in ("cable_taut", "cable_jerks"):
            builder.ExportOutput(plant.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("vehicles")
    return diagram
