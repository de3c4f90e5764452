"""A person on the leader, live: gamepad sticks or terminal keys, recorded as they fly.

Same ports as ``human_input.make_human_input`` (input ``measured_state``, output
``commands`` [roll_d, pitch_d, yaw_d (rad), thrust_d (N)]), so the flight diagram
does not change.

- ``LiveSticks`` (gamepad): samples the device at the command rate and maps the
  sticks through the profile (sticks.py). Deadman released, or device lost: the
  leader holds level attitude and its yaw, and its thrust holds the payload's sink
  rate at ``release_sink_mps`` (read from ``measured_state``), a gentle descent.
  Pressing the deadman again (device present) gives the sticks back.
- ``KeyboardTarget`` (keys): w/s forward/back, a/d left/right, r/f up/down change
  the leader's target velocity in 0.1 m/s steps (0.5 m/s at most), c stops; the
  target moves at that velocity and the pilot model (the leader PD) flies to it.
  At 0.3 m/s the paper's 2 m square takes about 7 s a side.
- ``InputRecorder``: what the command link takes from the leader, at the link's
  own instants, in the recorded-input CSV format, so ``qpdrake simulate`` replays
  the flight exactly.
"""

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import PassThrough

from ..model.hover import hover_equilibrium
from .human_input import PilotContract, write_recorded_input
from ..model.state import StateLayout
from .sticks import sticks_to_command

KEY_STEP_MPS = 0.1
KEY_MAX_MPS = 0.5
_KEY_AXES = {"w": (0, 1), "s": (0, -1), "a": (1, 1), "d": (1, -1), "r": (2, 1), "f": (2, -1)}


class LiveSticks(LeafSystem):
    """Gamepad -> leader command (module docstring). ``source.read(flight_time)`` returns
    ``Sticks``."""

    def __init__(self, params, profile, source, period, start_yaw=0.0):
        super().__init__()
        self.profile, self.source, self.period = profile, source, period
        self.hover = float(hover_equilibrium(params, check_thrust_limits=False).thrusts[0])
        layout = StateLayout(params.n, quad_attitudes=True)
        self._vz = layout["v0"].start + 2
        self.events = []             # (flight time s, what)
        self._released = None
        self.DeclareVectorInputPort("measured_state", layout.size)
        # [roll, pitch, yaw, thrust] held between samples; starts at hover, level.
        self._state = self.DeclareDiscreteState(np.array([0.0, 0.0, start_yaw, self.hover]))
        # +1 while the take-off button is held, -1 the landing's, 0 neither (control.phases).
        self._request = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("commands", self._state)
        self.DeclareStateOutputPort("phase_request", self._request)

    def _update(self, context, discrete_state):
        roll, pitch, yaw, thrust = context.get_discrete_state(self._state).CopyToVector()
        s = self.source.read(context.get_time())
        request = 1.0 if s.connected and s.takeoff else -1.0 if s.connected and s.land else 0.0
        if request != context.get_discrete_state(self._request).GetAtIndex(0) and request:
            self.events.append((context.get_time(), "take-off button" if request > 0
                                else "landing button"))
        discrete_state.get_mutable_vector(self._request).SetFromVector([request])
        released = not s.connected or not s.deadman
        if released != self._released:
            why = ("device lost" if not s.connected else "deadman released") if released \
                else "deadman held: sticks live"
            self.events.append((context.get_time(), why))
            self._released = released
        if released:
            vz = self.get_input_port(0).Eval(context)[self._vz]
            factor = 1.0 + 3.0 * (-self.profile.release_sink_mps - vz) / 9.81
            cmd = (0.0, 0.0, yaw, self.hover * min(max(factor, 0.85), 1.1))
        else:
            cmd = sticks_to_command(s, self.profile, yaw, self.period, self.hover)
        discrete_state.get_mutable_vector(self._state).SetFromVector(np.array(cmd, dtype=float))


class KeyboardTarget(LeafSystem):
    """Keys -> the leader's target position (module docstring). ``keyboard.keys(reader)``.

    With take-off and landing, t asks for the take-off and l for the landing (output
    ``phase_request``: +1 / -1 for REQUEST_HOLD_S after the key, else 0)."""

    REQUEST_HOLD_S = 0.2

    def __init__(self, keyboard, start, period):
        super().__init__()
        self.keyboard, self.period = keyboard, period
        self.events = []
        # [target position (3, m), target velocity (3, m/s), request (+1, -1, 0),
        #  time the request was made (s)]
        self._state = self.DeclareDiscreteState(np.concatenate([np.asarray(start, float),
                                                                np.zeros(3), [0.0, -1.0]]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("target", 3, self._calc,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("phase_request", 1, self._calc_request,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        x = context.get_discrete_state_vector().CopyToVector()
        p, v = x[:3], x[3:6]
        t = context.get_time()
        if t - x[7] > self.REQUEST_HOLD_S:
            x[6] = 0.0
        for key in self.keyboard.keys("flight"):
            if key in "tl":
                x[6], x[7] = (1.0 if key == "t" else -1.0), t
                self.events.append((t, f"key {key!r}: " + ("take off" if key == "t" else "land")))
                continue
            if key in _KEY_AXES:
                axis, sign = _KEY_AXES[key]
                v[axis] = float(np.clip(v[axis] + sign * KEY_STEP_MPS, -KEY_MAX_MPS, KEY_MAX_MPS))
                v[axis] = round(v[axis], 6)
            elif key == "c":
                v[:] = 0.0
            else:
                continue
            self.events.append((context.get_time(), f"key {key!r}: target velocity "
                                f"{np.round(v, 2).tolist()} m/s"))
        p = p + v * self.period
        p[2] = max(p[2], 0.3)         # never ask the payload into the floor
        discrete_state.get_mutable_vector().SetFromVector(np.concatenate([p, v, x[6:]]))

    def _calc(self, context, output):
        output.SetFromVector(context.get_discrete_state_vector().CopyToVector()[:3])

    def _calc_request(self, context, output):
        output.SetFromVector([context.get_discrete_state_vector().GetAtIndex(6)])


class InputRecorder(LeafSystem):
    """Records its input (4) at the command link's instants (and at t = 0)."""

    def __init__(self, period, offset):
        super().__init__()
        self.times, self.samples = [], []
        self.DeclareVectorInputPort("commands", 4)
        self.DeclareInitializationPublishEvent(self._record)
        self.DeclarePeriodicPublishEvent(period, offset, self._record)

    def _record(self, context):
        t = context.get_time()
        if self.times and t <= self.times[-1]:
            return
        self.times.append(t)
        self.samples.append(self.get_input_port(0).Eval(context).copy())

    def write(self, path):
        write_recorded_input(path, self.times, self.samples)


def make_live_input(kind, scenario, params, source, profile=None):
    """The live person as a Diagram with make_human_input's ports; returns (diagram, system)
    where system is the LiveSticks or KeyboardTarget (its ``events`` log what happened)."""
    from ..control.leader import make_leader_pilot
    period = 1.0 / scenario.command_rate_hz
    builder = DiagramBuilder()
    size = StateLayout(params.n, quad_attitudes=True).size
    if kind == "gamepad":
        live = builder.AddNamedSystem("gamepad", LiveSticks(params, profile, source, period))
        split = builder.AddNamedSystem("measured_state", PassThrough(size))
        builder.Connect(split.get_output_port(), live.get_input_port(0))
        builder.ExportInput(split.get_input_port(), "measured_state")
        builder.ExportOutput(live.get_output_port(0), "commands")
        builder.ExportOutput(live.GetOutputPort("phase_request"), "phase_request")
    elif kind == "keyboard":
        start = scenario.target if not scenario.pilot.waypoints else \
            scenario.pilot.waypoints[0].position
        live = builder.AddNamedSystem("keyboard", KeyboardTarget(source, start, period))
        pilot = builder.AddNamedSystem("pilot_model", make_leader_pilot(
            params, scenario.leader, scenario.thrust_map))
        builder.Connect(live.get_output_port(0), pilot.GetInputPort("target"))
        builder.ExportInput(pilot.GetInputPort("measured_state"), "measured_state")
        builder.ExportOutput(pilot.GetOutputPort("commands"), "commands")
        builder.ExportOutput(live.GetOutputPort("phase_request"), "phase_request")
    else:
        raise ValueError(f"--input: expected gamepad, keyboard or replay, got {kind!r}")
    diagram = builder.Build()
    diagram.set_name("human_input")
    diagram.contract = PilotContract(requests_phases=True)
    return diagram, live

