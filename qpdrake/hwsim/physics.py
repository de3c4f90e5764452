"""hwsim's physics: the plant and each drone's onboard PID, integrated in realtime steps.

``HwsimPhysics`` holds the state of the plant and the PIDs and advances it with the
compiled stepper (model.stepper.step_vehicles), motors gated by each drone's arming,
always with slack cables and the floor (the scenario's ``simulation.floor_contact``
parameters, on whatever its ``enabled`` says: a lab has a floor). It starts

- on the floor, cables slack, when the scenario takes off (``phases.enabled``): the
  physics runs from the first tick, the drones resting until their motors lift them;
- else by a hand launch: held at the scenario's hover start until every firmware is
  ready, then let go.

It advances to the wall clock when asked, applies the firmwares' outputs, and judges each
frame: every body coming down onto the floor is a touchdown (time and sink speed), anything
the crash rules (``model.crash.CrashRules``, the floor's included) refuse is a crash.
"""

import time

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

import dataclasses

from ..control.phases import floor_start_state
from ..model import dynamics, kernel, pid_kernel, stepper, switches
from ..model.crash import CrashRules
from ..model.plant import PayloadQuadsPlant

# A body this close above the floor (m) is on it; one higher than CLEAR_M has left it
# (the same thresholds as sim.metrics' touchdowns).
CONTACT_M = 0.002
CLEAR_M = 0.02


class HwsimPhysics:
    """The plant, PIDs and motor gate of one hwsim run, from hand launch to touchdown or crash.

    The physics is model.stepper.step_vehicles (the compiled eom and PID the simulated
    flights fly, fixed-step RK4 of at most ``simulation.step_s``), called only when
    something outside must see or change the plant.
    """

    def __init__(self, scenario, params):
        """params: the designed SystemParams; the physics flies the scenario's true world,
        ``truth.apply(params)`` (masses, inertias, cables, attachments, drag, onboard PIDs),
        as a simulated flight's vehicles do, and its wind."""
        self.params = params = scenario.truth.apply(params)
        self.scenario, self.n = scenario, params.n
        plant = PayloadQuadsPlant(params)       # layout, hover state and parameters
        self.plant = plant
        self.layout = plant.layout
        self.p = params.arrays()
        start = scenario.target if not scenario.pilot.waypoints else \
            scenario.pilot.waypoints[0].position
        sim = scenario.simulation
        self.floor = dataclasses.replace(sim.floor_contact, enabled=True)
        self.floor_z = sim.floor_z
        self.on_floor = scenario.phases.enabled      # else a hand launch
        if self.on_floor:
            self.start_state = floor_start_state(params, scenario.phases, self.floor_z,
                                                 start[:2], self.floor.sink_m)
        else:
            self.start_state = plant.HoverState(x0=start)
        self.taut = np.asarray(self.start_state.taut if self.start_state.taut is not None
                               else np.ones(self.n), float)   # cable modes, 1 taut
        self.x = self.layout.pack(self.start_state, taut=self.taut)
        self.integ = np.zeros(3 * self.n)
        self.commands = np.zeros(4 * self.n)
        self.motors = np.zeros(self.n)          # 1 where a drone is armed
        self.slack = np.zeros(self.n)           # s each cable has been slack
        self.tension = np.zeros(self.n)
        self.jerks = np.zeros(switches.JERK_FIELDS * self.n)
        self._env = self.floor.env(self.floor_z)
        # The scenario's wind (truth.wind), held over each physics span at its start value.
        wind = scenario.truth.wind
        self._wind = None if wind.is_still() else wind.field()
        # The firmware here turns a setpoint into newtons by the map (the ground divided by
        # its own calibrated thrust_scale already); the motors give the true world's
        # thrust_scale of that.
        self._args = (kernel.pack_params(self.p),
                      pid_kernel.pack_pid_params(params.quads, np.ones(params.n)),
                      self.n,
                      plant.stabilization_rate)
        self._step_s = scenario.simulation.step_s
        self._step = stepper.compiled_step()
        self.t = 0.0                            # flight time the state is at, s
        # Resting on the floor is no crash; hitting it too fast is (as in simulation), and
        # a slack cable is physics here, not a crash.
        self.rules = CrashRules(params, self.layout, floor_z=self.floor_z,
                                tilt_margin_deg=sim.tilt_margin_deg, collisions=True,
                                cable_contact_m=sim.cable_contact_m,
                                cable_clearance_m=sim.cable_clearance_m,
                                floor_depth=self.floor.crash_depth(sim.max_touchdown_speed))
        self.released_at = None         # wall time the physics started
        self.flight_t = 0.0
        self.touchdown = None           # the payload's first touchdown: time_s, sink_speed_mps
        self.touchdowns = []            # every body's: body, time_s, speed_mps
        self._airborne = np.zeros(self.n + 1, bool)     # payload, quads: left the floor
        self._last_sinks = np.zeros(self.n + 1)         # their sink speeds a frame ago, m/s
        self.crash = None
        self.physics_s = 0.0            # wall time spent integrating, s
        self.physics_max_s = 0.0        # the longest single integration, s

    def state(self):
        """The plant's state now, as a PlantState (cable modes included)."""
        return self.layout.unpack(self.x, taut=self.taut)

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
        if self.crash:
            return
        if self.released_at is None:
            if self.on_floor:
                self.released_at = grid          # resting on the floor from the first tick
            elif all(f.ready() for f in firmware):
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
            if self._wind is not None:
                self._env[kernel._WIND:kernel._WIND + 3] = self._wind.velocity(self.t)
            self._step(self.x, self.integ, self.commands, self.commands, 0.0, span,
                       self._step_s, self.motors, self.taut, self._env, *self._args,
                       True, self.slack, self.jerks, self.t, self.tension)
            self.t = self.flight_t
        spent = time.perf_counter() - t0
        self.physics_s += spent
        self.physics_max_s = max(self.physics_max_s, spent)
        self.commands = np.concatenate([f.output(now, self.flight_t) for f in firmware])
        self.motors = np.array([float(f.armed) for f in firmware])

    def judge(self, t):
        """Judge the state at flight time ``t``: records touchdowns, sets ``crash``."""
        x = self.x
        if np.all(np.isfinite(x)):
            st = self.state()
            attach = st.x0 + self.p["rho"] @ st.R0.T
            heights = np.concatenate([[attach[:, 2].min()],
                                      dynamics.quad_positions(self.p, st)[:, 2]]) - self.floor_z
            sinks = -np.concatenate([[st.v0[2]], dynamics.quad_velocities(self.p, st)[:, 2]])
            self._airborne |= heights > CLEAR_M
            for b in np.flatnonzero(self._airborne & (heights <= CONTACT_M)):
                name = "payload" if b == 0 else f"quad {b - 1}"
                self.touchdowns.append(dict(body=name, time_s=t,
                                            speed_mps=float(max(self._last_sinks[b], 0.0))))
                self._airborne[b] = False
                if b == 0 and self.touchdown is None:
                    self.touchdown = dict(time_s=t, sink_speed_mps=self.touchdowns[-1]["speed_mps"])
            # the speed it comes down at is the frame's before contact stops it
            self._last_sinks = sinks
        why = self.rules.judge_state(x)
        if why:
            self.crash = (t, why)
