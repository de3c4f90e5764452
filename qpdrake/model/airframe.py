"""The vehicles' own physics wired together: the plant and each drone's onboard attitude PID.

Simulated flight (sim.vehicles), the loop assembly (control.loop) and the linear analysis
(design.full_loop) all fly this.
"""

from .attitude_pid import AttitudePid
from .plant import PayloadQuadsPlant
from .wind import Wind


def add_plant_and_pids(builder, params, wind=None, **physics):
    """Add the plant and the onboard attitude PIDs (reading their own IMU: the true state)
    to ``builder``, wired together; returns (plant, pid). The PID's ``commands`` input is
    left open. ``physics``: PayloadQuadsPlant's hybrid, floor and floor_z; wind: a
    model.wind.WindSettings (None or still: no wind system)."""
    windy = wind is not None and not wind.is_still()
    plant = builder.AddNamedSystem("plant", PayloadQuadsPlant(params, wind_input=windy,
                                                              **physics))
    pid = builder.AddNamedSystem("attitude_pid", AttitudePid(params.quads))
    builder.Connect(pid.GetOutputPort("thrust_moment"), plant.GetInputPort("thrust_moment"))
    if windy:
        source = builder.AddNamedSystem("wind", Wind(wind))
        builder.Connect(source.get_output_port(), plant.GetInputPort("wind_velocity"))
    builder.Connect(plant.GetOutputPort("state"), pid.GetInputPort("plant_state"))
    return plant, pid
