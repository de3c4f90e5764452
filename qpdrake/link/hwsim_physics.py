"""hwsim's physics: the plant and each drone's onboard PID, integrated in realtime steps.

``HwsimPhysics`` holds the state of the plant and the PIDs and advances it with the
compiled stepper (model.stepper.step_vehicles), motors gated by each drone's arming. It
waits at the scenario's hover start until every firmware is ready (a hand launch), then advances to the wall clock when asked, applies the firmwares' outputs, and
judges each frame: the payload down on the floor is a touchdown, anything the crash rules
(``model.crash.CrashRules``) refuse is a crash.
"""

import time

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from ..model import dynamics, kernel, pid_kernel, stepper
from ..model.crash import CrashRules
from ..model.plant import PayloadQuadsPlant


class HwsimPhysics:
    """The plant, PIDs and motor gate of one hwsim run, from hand launch to touchdown or crash.

    The physics is model.stepper.step_vehicles (the compiled eom and PID the simulated
    flights fly, fixed-step RK4 of at most ``simulation.step_s``), called only when
    something outside must see or change the plant.
    """

    def __init__(self, scenario, params):
        self.scenario, self.n = scenario, params.n
        plant = PayloadQuadsPlant(params)       # layout, hover state and parameters
        self.plant = plant
        self.layout = plant.layout
        self.p = params.arrays()
        start = scenario.target if not scenario.pilot.waypoints else \
            scenario.pilot.waypoints[0].position
        self.start_state = plant.HoverState(x0=start)
        self.x = self.layout.pack(self.start_state)
        self.integ = np.zeros(3 * self.n)
        self.commands = np.zeros(4 * self.n)
        self.motors = np.zeros(self.n)          # 1 where a drone is armed
        self.slack = np.zeros(self.n)           # s each cable has been slack
        self.tension = np.zeros(self.n)
        self.taut = np.ones(self.n)             # cable modes (stay taut: no floor here yet)
        self.jerks = np.zeros(3 * self.n)
        self._env = np.zeros(kernel.ENV_SIZE)
        self._args = (kernel.pack_params(self.p), pid_kernel.pack_pid_params(params.quads),
                      self.n,
                      plant.stabilization_rate)
        self._step_s = scenario.simulation.step_s
        self._step = stepper.compiled_step()
        self.t = 0.0                            # flight time the state is at, s
        # The floor is a landing here, not a crash: touchdown is judged in check().
        self.rules = CrashRules(params, self.layout, floor_z=None,
                                tilt_margin_deg=scenario.simulation.tilt_margin_deg,
                                max_slack_s=scenario.simulation.max_slack_s)
        self.released_at = None         # wall time the physics started
        self.flight_t = 0.0
        self.touchdown = None
        self.crash = None
        self.physics_s = 0.0            # wall time spent integrating, s
        self.physics_max_s = 0.0        # the longest single integration, s

    def state(self):
        """The plant's state now, as a PlantState."""
        return self.layout.unpack(self.x)

    def sense(self, i):
        """Drone i's (roll, pitch, yaw, vertical speed) as its own sensors see them."""
        st = self.state()
        rpy = RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(st.R[i]))
        vz = dynamics.quad_velocities(self.p, st)[i][2]
        return rpy.roll_angle(), rpy.pitch_angle(), rpy.yaw_angle(), float(vz)

    def step(self, now, needed, firmware, grid=None):
        """Advance to ``grid`` if ``needed`` (new commands to apply, or a frame to measure):
        between those moments nothing outside the plant can change or see it.

        ``now``: the wall clock (s), for the firmware's timers; ``grid``: the tick's scheduled
        time (s, same clock, default ``now``), which the plant's time follows, so a loop
        starved of CPU delivers frames late instead of capturing them off the mocap's grid."""
        grid = now if grid is None else grid
        if self.touchdown or self.crash:
            return
        if self.released_at is None:
            if all(f.ready() for f in firmware):
                self.released_at = grid
                for f in firmware:
                    f.event(0.0, "released (hand launch)")
            else:
                return
        self.flight_t = max(self.flight_t, grid - self.released_at)
        if not needed:
            return
        # Up to the tick's time under the commands in force; what arrived since acts from
        # then on (late by at most one physics step; early, by the loop's lateness, only
        # when the loop was starved and the datagram may have waited that long anyway).
        t0 = time.perf_counter()
        span = self.flight_t - self.t
        if span > 0:
            self._step(self.x, self.integ, self.commands, self.commands, 0.0, span,
                       self._step_s, self.motors, self.taut, self._env, *self._args,
                       False, self.slack, self.jerks, self.t, self.tension)
            self.t = self.flight_t
        spent = time.perf_counter() - t0
        self.physics_s += spent
        self.physics_max_s = max(self.physics_max_s, spent)
        self.commands = np.concatenate([f.output(now, self.flight_t) for f in firmware])
        self.motors = np.array([float(f.armed) for f in firmware])

    def check(self, t):
        """Judge the state at flight time ``t``: sets ``touchdown`` or ``crash``."""
        x = self.x
        if np.all(np.isfinite(x)):
            # On the floor: the payload's centre of mass as low as it sits when resting there
            # (the ground station uses the same height to decide it has touched down).
            st = self.layout.unpack(x)
            floor = self.scenario.simulation.floor_z + self.scenario.hardware.touchdown_height_m
            if st.x0[2] <= floor:
                self.touchdown = dict(time_s=t, sink_speed_mps=float(-st.v0[2]))
                return
        why = self.rules.check_state(x) or self.rules.check_slack_durations(self.slack)
        if why:
            self.crash = (t, why)
