"""hwsim's physics: the plant and each drone's onboard PID, integrated in realtime steps.

``HwsimPhysics`` holds the Drake Diagram (attitude PIDs -> ``MotorGate`` -> plant) and its
Simulator. It waits at the scenario's hover start until every firmware is ready (a hand
launch), then advances to the wall clock when asked, applies the firmwares' outputs, and
judges each frame: the payload down on the floor is a touchdown, anything the crash rules
(``model.crash.CrashRules``) refuse is a crash.
"""

import time

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from ..model import dynamics
from ..model.attitude_pid import AttitudePid
from ..model.crash import CrashRules
from ..model.plant import PayloadQuadsPlant


class MotorGate(LeafSystem):
    """Zeroes a disarmed drone's thrust and moment (inputs ``thrust_moment`` 4n, ``armed`` n)."""

    def __init__(self, n):
        super().__init__()
        self.n = n
        self.DeclareVectorInputPort("thrust_moment", 4 * n)
        self.DeclareVectorInputPort("armed", n)
        self.DeclareVectorOutputPort("thrust_moment", 4 * n, self._calc)

    def _calc(self, context, output):
        u = self.get_input_port(0).Eval(context).reshape(self.n, 4)
        armed = self.get_input_port(1).Eval(context) > 0.5
        output.SetFromVector((u * armed[:, None]).ravel())


class HwsimPhysics:
    """The plant, PIDs and motor gate of one hwsim run, from hand launch to touchdown or crash."""

    def __init__(self, scenario, params):
        self.scenario, self.n = scenario, params.n
        b = DiagramBuilder()
        plant = b.AddNamedSystem("plant", PayloadQuadsPlant(params))
        pid = b.AddNamedSystem("attitude_pid", AttitudePid(params.quads))
        gate = b.AddNamedSystem("motors", MotorGate(self.n))
        b.Connect(pid.GetOutputPort("thrust_moment"), gate.get_input_port(0))
        b.Connect(gate.get_output_port(), plant.get_input_port())
        b.Connect(plant.GetOutputPort("state"), pid.GetInputPort("plant_state"))
        b.ExportInput(pid.GetInputPort("commands"), "commands")
        b.ExportInput(gate.get_input_port(1), "armed")
        self.diagram = b.Build()
        self.plant = plant
        self.simulator = Simulator(self.diagram)
        ApplySimulatorConfig(scenario.simulation.simulator_config, self.simulator)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        start = scenario.target if not scenario.pilot.waypoints else \
            scenario.pilot.waypoints[0].position
        self.start_state = plant.HoverState(x0=start)
        plant.SetState(self.plant_context, self.start_state)
        self._cmd_port = self.diagram.get_input_port(0)
        self._armed_port = self.diagram.get_input_port(1)
        self._cmd_port.FixValue(self.context, np.zeros(4 * self.n))
        self._armed_port.FixValue(self.context, np.zeros(self.n))
        self.layout = plant.layout
        self.p = params.arrays()
        # The floor is a landing here, not a crash: touchdown is judged in check().
        self.rules = CrashRules(params, self.layout, floor_z=None,
                                tilt_margin_deg=scenario.simulation.tilt_margin_deg,
                                max_slack_s=scenario.simulation.max_slack_s)
        self.simulator.Initialize()
        self.released_at = None         # wall time the physics started
        self.flight_t = 0.0
        self.touchdown = None
        self.crash = None
        self.physics_s = 0.0            # wall time spent integrating, s
        self.physics_max_s = 0.0        # the longest single integration, s

    def state(self):
        return self.plant.GetState(self.plant_context)

    def sense(self, i):
        """Drone i's (roll, pitch, yaw, vertical speed) as its own sensors see them."""
        st = self.state()
        rpy = RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(st.R[i]))
        vz = dynamics.quad_velocities(self.p, st)[i][2]
        return rpy.roll_angle(), rpy.pitch_angle(), rpy.yaw_angle(), float(vz)

    def step(self, now, needed, firmware):
        """Advance to ``now`` if ``needed`` (new commands to apply, or a frame to measure):
        between those moments nothing outside the plant can change or see it."""
        if self.touchdown or self.crash:
            return
        if self.released_at is None:
            if all(f.ready() for f in firmware):
                self.released_at = now
                for f in firmware:
                    f.event(0.0, "released (hand launch)")
            else:
                return
        self.flight_t = now - self.released_at
        if not needed:
            return
        # Up to now under the commands in force; what arrived since acts from now on
        # (late by at most one physics step, never early).
        t0 = time.perf_counter()
        self.simulator.AdvanceTo(self.flight_t)
        spent = time.perf_counter() - t0
        self.physics_s += spent
        self.physics_max_s = max(self.physics_max_s, spent)
        commands = np.concatenate([f.output(now, self.flight_t) for f in firmware])
        self._cmd_port.FixValue(self.context, commands)
        self._armed_port.FixValue(self.context, np.array([float(f.armed) for f in firmware]))

    def check(self, t):
        """Judge the state at flight time ``t``: sets ``touchdown`` or ``crash``."""
        x = self.plant_context.get_continuous_state_vector().CopyToVector()
        if np.all(np.isfinite(x)):
            # On the floor: the payload's centre of mass as low as it sits when resting there
            # (the ground station uses the same height to decide it has touched down).
            st = self.layout.unpack(x)
            floor = self.scenario.simulation.floor_z + self.scenario.hardware.touchdown_height_m
            if st.x0[2] <= floor:
                self.touchdown = dict(time_s=t, sink_speed_mps=float(-st.v0[2]))
                return
        why = self.rules.check_state(x) or self.rules.check_tension(
            t, self.plant.GetOutputPort("cable_tensions").Eval(self.plant_context))
        if why:
            self.crash = (t, why)
