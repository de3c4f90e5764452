"""The simulated Vehicles block on the compiled fast path (``simulation.engine: compiled``).

Same physics and same ports as sim.vehicles (plant + onboard attitude PIDs + motion
capture), built for speed: one Drake event per mocap frame advances the plant and the
PIDs, as one continuous system, through the frame period with fixed-step RK4 in compiled
code (model.stepper.step_vehicles, the very eom and pid the Drake engine integrates), then
measures the new frame (mocap_kernel). The command link's zero-order hold lives inside:
the command read at frame time t_k is applied from t_k + compute_delay_s, where the
ground station's answer reaches the drones.

Why: a Python callback into Drake costs ~10 us, and the Drake engine needs ~700 of them
per simulated second (plant and PIDs at every integrator stage, around two event streams
2 ms apart). Here it is one callback per frame; every output is a state output port, read
in C++ with no callback at all.

The world it flies is in the Context, as Drake numeric parameters (``SetWorld``): the
bodies (kernel.pack_params), the onboard gains and thrust map (pid_kernel.pack_pid_params),
the mocap's geometry, the link's faults, the wind and the hover thrusts. One built block
flies any world of its structure; what sizes its state (n, mocap latency, the link's
latency in frames) or picks its code (hybrid, floor) is fixed when it is built.

Ports (the Vehicles contract, plus what the flight logs):
- input  ``commands`` (4n): per quad [roll_d, pitch_d, yaw_d (rad), thrust_d (N)];
- output ``measured_state`` (plant layout): the estimate from the last mocap frames;
- output ``true_state`` (plant layout): ground truth at the last frame time;
- output ``cable_tensions`` (n, N): at the last frame time;
- output ``cable_slack_s`` (n, s): how long each cable has been slack, judged every step;
- output ``applied_commands`` (4n): the command the drones hold at the last frame time;
- output ``cable_stretch`` (n): |attachment - quad| / length from the mocap poses;
- outputs ``cable_taut`` (n) and ``cable_jerks`` (4n, switches.JERK_FIELDS per cable): the
  cable modes and their jerks.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..common.seeded import compiled_uniform
from ..model import kernel, pid_kernel, stepper
from ..model.hover import hover_equilibrium
from ..model.switches import JERK_FIELDS as JERKS
from ..model.plant import PayloadQuadsPlant
from ..model.truth import TruthSettings
from ..model.wind import WindSettings, velocity_at
from .mocap import MocapFrames, MocapSettings
from .vehicles import VehiclesContract


class CompiledVehicles(LeafSystem):
    """Plant + onboard PIDs + mocap advanced frame by frame in compiled code (module doc).

    params: SystemParams; mocap: MocapSettings; compute_delay_s: when the command read at a
    frame reaches the drones, s after the frame (0 <= delay < frame period); step_s: the
    largest RK4 step, s; hybrid: cables may go slack and jerk taut (model.stepper), else
    they stay taut; floor: a model.floor.FloorContact, or None for none; floor_z: its
    height, m; faults: a model.truth.TruthSettings whose command_loss, command_latency_frames,
    command_jitter_s fault the link (None: none; its thrust_scale is in the world's quads), chosen
    by (its seed, frame number) so a rerun is the same flight; wind: a
    model.wind.WindSettings (None: still air), held over each frame at its value at the
    frame's start (gusts are far slower than the 100 Hz frames); ground_thrust_scales: the
    thrust_scale the ground believes each quad has and divides its thrust by (the model's
    calibration; None: the world's own, the ground is right).
    """

    def __init__(self, params, mocap=None, compute_delay_s=0.002, step_s=0.001, hybrid=False,
                 floor=None, floor_z=0.0, faults=None, wind=None, ground_thrust_scales=None):
        super().__init__()
        self._ground_scales = None if ground_thrust_scales is None else \
            np.asarray(ground_thrust_scales, float)
        self.params = params
        self.n = n = params.n
        # The plant object serves its layout, hover state and parameters; it is not in the
        # Diagram, its equations run inside the compiled step.
        self._plant = PayloadQuadsPlant(params)
        self.layout = self._plant.layout
        self.frames = MocapFrames(params, mocap or MocapSettings())
        self.period = self.frames.period
        if not 0.0 <= compute_delay_s < self.period:
            raise ValueError(f"compute_delay_s: must be >= 0 and below the mocap period "
                             f"{self.period} s, got {compute_delay_s!r}")
        if not 0.0 < step_s <= self.period:
            raise ValueError(f"simulation.step_s: must be in (0, {self.period}] s, got "
                             f"{step_s!r}")
        self.compute_delay_s, self.step_s = float(compute_delay_s), float(step_s)
        faults = faults if faults is not None else TruthSettings()
        self.faults = faults
        self._k_stab = self._plant.stabilization_rate
        self._motors = np.ones(n)               # simulated drones fly armed throughout
        self.hybrid, self.floor = bool(hybrid), floor
        # The link delays the ground's commands by whole frames: the queue of commands on
        # their way is state, so its length is fixed here.
        self._latency = int(faults.command_latency_frames)
        self.commands_lost = 0
        self._env = floor.env(floor_z) if floor is not None else np.zeros(kernel.ENV_SIZE)
        self._step = stepper.compiled_step()     # compile or load now, never mid-flight
        # np.random.default_rng([...]).random() bit for bit, 40x cheaper (common/seeded.py).
        self._uniform = compiled_uniform()
        # The world, one numeric parameter each (module docstring); SetWorld sets them all.
        self._param = {name: self.DeclareNumericParameter(BasicVector(value)) for name, value
                       in self._world_vectors(params, faults, wind or WindSettings()).items()}
        size = self.layout.size
        self._commands = self.DeclareVectorInputPort("commands", 4 * n)
        groups = dict(true_state=size, pid_integrals=3 * n, applied_commands=4 * n,
                      frames=self.frames.size, measured_state=size, cable_tensions=n,
                      cable_slack_s=n, cable_taut=n, cable_jerks=JERKS * n, cable_stretch=n,
                      command_queue=4 * n * self._latency)
        self._group = {}
        for name, width in groups.items():
            self._group[name] = self.DeclareDiscreteState(BasicVector(np.zeros(width)))
        # cable_taut: 1 per taut cable, 0 per slack one; cable_jerks: per cable [jerks so far,
        # largest impulse (N s), time of the last (s), impulse of the last (N s)]; cable_stretch: |attachment - quad| /
        # length from the mocap poses (what the ground can tell: 1 taut, < 1 slack).
        for name in ("measured_state", "true_state", "cable_tensions", "cable_slack_s",
                     "applied_commands", "cable_taut", "cable_jerks", "cable_stretch"):
            self.DeclareStateOutputPort(name, self._group[name])
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._advance)
        # It holds each frame's command itself (its own command link) and holds the state.
        self.contract = VehiclesContract(holds_commands=True, extra_outputs=(
            "applied_commands", "cable_slack_s", "cable_taut", "cable_jerks"))
        self.physics = self

    # --- the world ------------------------------------------------------------------

    def _world_vectors(self, params, faults, wind):
        """The numeric parameters' values for a world: params (SystemParams), faults
        (TruthSettings: the link's loss, jitter and seed), wind
        (WindSettings)."""
        if params.n != self.n:
            raise ValueError(f"CompiledVehicles: built for {self.n} quads, the world has "
                             f"{params.n}")
        if int(faults.command_latency_frames) != self._latency:
            raise ValueError(f"truth.command_latency_frames: these vehicles were built for "
                             f"{self._latency} frames, the world has "
                             f"{faults.command_latency_frames}; build them for it")
        return dict(
            # kernel.pack_params: masses, inertias, cables, attachments, drag.
            bodies=kernel.pack_params(params.arrays()),
            # pid_kernel.pack_pid_params: the onboard gains, limits and thrust map.
            pids=pid_kernel.pack_pid_params(params.quads, self._ground_scales),
            # MocapFrames.geometry: attachment points and cable lengths, m.
            mocap=self.frames.geometry(params),
            # The link loses a fraction of the ground's command frames (drones hold the
            # last) and jitters their arrival (s); which and how much is a function of (seed,
            # frame number) only, so a rerun is the same flight.
            link=np.array([faults.command_loss, faults.command_jitter_s, faults.seed], float),
            # WindField.vector: the air's velocity over the flight.
            wind=wind.field().vector(),
            # Each quad's hover thrust (N): the command the drones hold before the first.
            hover_thrust=np.asarray(hover_equilibrium(params, check_thrust_limits=False)
                                    .thrusts, float))

    def SetWorld(self, context, params, truth=None):
        """Fly another world in ``context``: params (SystemParams: the bodies, cables and
        onboard gains) and truth (TruthSettings: the motors' thrust map, the link's faults,
        the wind; None: none). Raises ValueError naming what the block was built for when
        the world needs another structure (quads, truth.command_latency_frames)."""
        truth = truth if truth is not None else TruthSettings()
        for name, value in self._world_vectors(params, truth, truth.wind).items():
            context.get_mutable_numeric_parameter(self._param[name]).SetFromVector(value)

    def _world(self, context, name):
        return context.get_numeric_parameter(self._param[name]).get_value()

    # --- set-up -------------------------------------------------------------------------

    def HoverState(self, x0=(0.0, 0.0, 1.0)):
        """PlantState at rest at hover with the payload's centre of mass at x0 (m)."""
        return self._plant.HoverState(x0)

    def SetState(self, context, state, commands=None, taut=None):
        """Start from PlantState ``state`` at the context's time: PID integrals zero, every
        mocap frame a measurement of it, the drones holding ``commands`` (4n; default
        hover thrust, level); taut (n): the cable modes, all taut by default (a slack cable's
        slots then hold r_i and r_i', kernel.eom_hybrid)."""
        taut = np.ones(self.n) if taut is None else np.asarray(taut, float)
        if not self.hybrid and taut.min() < 1.0:
            raise ValueError("CompiledVehicles.SetState: slack cables need hybrid=True")
        x = self.layout.pack(state, taut=taut)
        t = context.get_time()
        # A flight starts here: its noise and its count of lost commands start afresh.
        self.frames.restart()
        self.commands_lost = 0
        # The wind is read frame by frame (_advance); the start's tensions are of still air.
        self._env[kernel._WIND:kernel._WIND + 3] = 0.0
        geometry = self._world(context, "mocap")
        frames = self.frames.initial(t, x, geometry)
        if commands is None:
            hover = np.zeros((self.n, 4))
            hover[:, 3] = self._world(context, "hover_thrust")
            commands = hover.ravel()
        stretch = np.empty(self.n)
        values = dict(true_state=x, pid_integrals=np.zeros(3 * self.n),
                      applied_commands=np.asarray(commands, float), frames=frames,
                      measured_state=self.frames.estimate_into(frames, np.empty(len(x)),
                                                               geometry, stretch),
                      cable_stretch=stretch,
                      cable_taut=taut, cable_tensions=self._tensions(context, x, commands,
                                                                     taut),
                      cable_slack_s=np.zeros(self.n), cable_jerks=np.zeros(JERKS * self.n),
                      # what is on its way through a slow link: the same command for now
                      command_queue=np.tile(np.asarray(commands, float), self._latency))
        for name, value in values.items():
            context.SetDiscreteState(self._group[name], value)

    def SetCommands(self, context, commands):
        """Set the command the drones hold now (4n), e.g. the ground's first answer."""
        commands = np.asarray(commands, float)
        context.SetDiscreteState(self._group["applied_commands"], commands)
        context.SetDiscreteState(self._group["command_queue"], np.tile(commands, self._latency))
        x = context.get_discrete_state(self._group["true_state"]).get_value()
        taut = context.get_discrete_state(self._group["cable_taut"]).get_value()
        context.SetDiscreteState(self._group["cable_tensions"],
                                 self._tensions(context, x, commands, taut))

    def GetState(self, context):
        """The true state at the last frame time as a PlantState."""
        get = context.get_discrete_state
        return self.layout.unpack(get(self._group["true_state"]).CopyToVector(),
                                  taut=get(self._group["cable_taut"]).CopyToVector())

    def _tensions(self, context, x, commands, taut):
        """Cable tensions (N) at state x with the PIDs (integrals zero) flying ``commands``,
        in the context's world."""
        xs, integ = np.array(x, float), np.zeros(3 * self.n)
        tension, slack, jerks = np.empty(self.n), np.zeros(self.n), np.zeros(JERKS * self.n)
        cmd = np.asarray(commands, float)
        # A zero-length period runs no step and evaluates the tensions at the state only.
        self._step(xs, integ, cmd, cmd, 0.0, 0.0, self.step_s, self._motors,
                   np.array(taut, float), self._env, self._world(context, "bodies"),
                   self._world(context, "pids"), self.n,
                   self._k_stab, self.hybrid, slack, jerks, 0.0, tension)
        return tension

    # --- the frame --------------------------------------------------------------------------

    def _advance(self, context, discrete_state):
        g = self._group
        get = context.get_discrete_state
        x = get(g["true_state"]).CopyToVector()
        integ = get(g["pid_integrals"]).CopyToVector()
        slack = get(g["cable_slack_s"]).CopyToVector()
        taut = get(g["cable_taut"]).CopyToVector()
        jerks = get(g["cable_jerks"]).CopyToVector()
        old = get(g["applied_commands"]).get_value()
        new = np.array(self._commands.Eval(context), float)
        frame = int(round(context.get_time() / self.period))
        queue = get(g["command_queue"]).CopyToVector()
        if self._latency:
            # The command read now arrives _latency frames later; the oldest arrives now.
            queue = np.concatenate([queue, new])
            new, queue = queue[:4 * self.n].copy(), queue[4 * self.n:]
        loss, jitter, seed = self._world(context, "link")
        seed = int(seed)
        # The draws of default_rng([seed, frame]) and default_rng([seed, 2, frame]).
        if loss > 0 and self._uniform(2, seed, frame, 0) < loss:
            new = np.array(old, float)
            self.commands_lost += 1
        arrive = self.compute_delay_s
        if jitter > 0:
            arrive += jitter * self._uniform(3, seed, 2, frame)
        tension = np.empty(self.n)
        # Written every frame (zeros in still air): the buffer outlives one flight.
        self._env[kernel._WIND:kernel._WIND + 3] = velocity_at(self._world(context, "wind"),
                                                               context.get_time())
        self._step(x, integ, old, new, arrive, self.period, self.step_s,
                   self._motors, taut, self._env, self._world(context, "bodies"),
                   self._world(context, "pids"), self.n, self._k_stab,
                   self.hybrid, slack, jerks, context.get_time(), tension)
        geometry = self._world(context, "mocap")
        row = self.frames.measure(context.get_time() + self.period, x, geometry)
        frames = self.frames.push(get(g["frames"]).get_value(), row)
        stretch = np.empty(self.n)
        measured = self.frames.estimate_into(frames, np.empty(len(x)), geometry, stretch)
        for name, value in ((g["true_state"], x), (g["pid_integrals"], integ),
                            (g["applied_commands"], new), (g["frames"], frames),
                            (g["measured_state"], measured), (g["cable_tensions"], tension),
                            (g["cable_slack_s"], slack), (g["cable_taut"], taut),
                            (g["cable_jerks"], jerks), (g["cable_stretch"], stretch),
                            (g["command_queue"], queue)):
            discrete_state.get_mutable_vector(name).SetFromVector(value)
