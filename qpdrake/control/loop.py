"""The loop that flies, assembled from its parts: plant, onboard PIDs, leader pilot model,
FollowerController (true state fed back, no sensor model).

    plant (thrust-moment) --state--> leader pilot ---commands(4)------+
          ^                     \\--> follower controller --cmd(4(n-1))-+--> AttitudePid
          +----------------------------- thrust_moment ------------------------+

The gains are an argument: this layer never designs them (design/ linearizes and
tunes exactly this loop).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, Multiplexer

from ..model.airframe import add_plant_and_pids
from .follower import make_follower_controller
from .leader import make_leader_pilot


@dataclass
class ClosedLoop:
    """The built Diagram and handles on its parts."""

    diagram: object
    plant: object
    attitude_pid: object
    leader: object
    follower: object
    params: object
    gains: object        # the FollowerGains the loop flies (control.gains)


def connect_followers(builder, params, gains, measured_state, mux, thrust_map="small_angle",
                      enabled=True):
    """Add the FollowerController fed by ``measured_state`` (an output port) and route its
    commands to inputs 1..n-1 of ``mux``; returns the controller (None for n = 1).

    thrust_map: "small_angle" or "exact" (ThrustToAttitude); enabled False holds hover
    thrust and level attitude (PAC/CAC off)."""
    n = params.n
    if n < 2:
        return None
    follower = builder.AddSystem(make_follower_controller(params, gains, thrust_map,
                                                          enabled=enabled))
    builder.Connect(measured_state, follower.GetInputPort("measured_state"))
    split = builder.AddNamedSystem("follower_commands", Demultiplexer(4 * (n - 1), 4))
    builder.Connect(follower.GetOutputPort("commands"), split.get_input_port())
    for j in range(n - 1):
        builder.Connect(split.get_output_port(j), mux.get_input_port(j + 1))
    return follower


def build_closed_loop(scenario, params, gains):
    """The full nonlinear closed loop of a scenario with the given FollowerGains (true state
    fed back, no sensor model). Gains come from the caller (qpdrake.resolve.design_gains)."""
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    leader = builder.AddSystem(make_leader_pilot(params, scenario.leader, scenario.thrust_map))
    target = builder.AddNamedSystem("target", ConstantVectorSource(np.asarray(scenario.target,
                                                                              float)))
    mux = builder.AddNamedSystem("commands", Multiplexer([4] * params.n))
    builder.Connect(plant.GetOutputPort("state"), leader.GetInputPort("measured_state"))
    builder.Connect(target.get_output_port(), leader.GetInputPort("target"))
    builder.Connect(leader.GetOutputPort("commands"), mux.get_input_port(0))
    follower = connect_followers(builder, params, gains, plant.GetOutputPort("state"), mux,
                                 scenario.thrust_map, scenario.pac_cac)
    builder.Connect(mux.get_output_port(), pid.GetInputPort("commands"))
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    return ClosedLoop(diagram=diagram, plant=plant, attitude_pid=pid, leader=leader,
                      follower=follower, params=params, gains=gains)
