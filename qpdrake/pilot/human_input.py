"""What the person on the leader does: a pilot model through waypoints, or a recorded flight.

Both end in the leader's attitude command [roll_d (rad), pitch_d (rad), yaw_d (rad),
thrust_d (N)], the format the live gamepad and keyboard (live_input.py) produce too.

Recorded flights are CSV files with a header ``t,roll,pitch,yaw,thrust`` (s, rad,
rad, rad, N), one row per stick sample; between samples the command is held
(zero-order hold), as a radio link does.
"""

import csv
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import PassThrough, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ..control.leader import make_leader_pilot
from ..model.hover import hover_equilibrium
from ..model.state import StateLayout

RECORDED_COLUMNS = ("t", "roll", "pitch", "yaw", "thrust")


class RecordedInputError(ValueError):
    """A recorded-input file is unreadable; the message names the file, row and column."""


@dataclass
class Waypoint:
    """Where the pilot wants the payload, and when it should be there."""

    # Time the payload should reach this position, s (the first must be 0).
    time: float = 0.0
    # Payload target position, m, world.
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])


def waypoint_trajectory(waypoints, hold=(0.0, 0.0, 1.0)):
    """Payload target (3,) moving at constant speed from waypoint to waypoint.

    A person flies point to point smoothly, not by jumping the target: stepping a
    2 m target into a PD saturates the tilt and drops the payload. Corners keep the
    abrupt change of direction where the paper sees its error peaks.
    """
    if not waypoints:
        waypoints = [Waypoint(time=0.0, position=list(hold))]
    times = [float(w.time) for w in waypoints]
    for k, w in enumerate(waypoints):
        if len(w.position) != 3:
            raise ValueError(f"pilot.waypoints[{k}].position: expected 3 numbers (m), "
                             f"got {w.position!r}")
        if k and not times[k] > times[k - 1]:
            raise ValueError(f"pilot.waypoints[{k}].time: must increase, got {times[k]} after "
                             f"{times[k - 1]}")
    if times[0] != 0.0:
        raise ValueError(f"pilot.waypoints[0].time: must be 0, got {times[0]}")
    points = np.array([w.position for w in waypoints], float).T
    # Hold the last point afterwards (and a single point for ever).
    times.append(times[-1] + 1e6)
    points = np.hstack([points, points[:, -1:]])
    return PiecewisePolynomial.FirstOrderHold(times, points)


def read_recorded_input(path):
    """(times (k,), commands (k, 4)) from a recorded-input CSV; errors name row and column."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise RecordedInputError(f"{path}: cannot read ({e.strerror})") from None
    if not rows or tuple(c.strip() for c in rows[0]) != RECORDED_COLUMNS:
        raise RecordedInputError(f"{path}: first line must be the header "
                                 f"{','.join(RECORDED_COLUMNS)}")
    data = []
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(RECORDED_COLUMNS):
            raise RecordedInputError(f"{path}:{r}: expected {len(RECORDED_COLUMNS)} values, "
                                     f"got {len(row)}")
        values = []
        for name, cell in zip(RECORDED_COLUMNS, row):
            try:
                v = float(cell)
            except ValueError:
                raise RecordedInputError(f"{path}:{r}: column {name}: not a number: "
                                         f"{cell!r}") from None
            if not np.isfinite(v):
                raise RecordedInputError(f"{path}:{r}: column {name}: not finite")
            values.append(v)
        data.append(values)
    if not data:
        raise RecordedInputError(f"{path}: no samples after the header")
    data = np.array(data)
    if np.any(np.diff(data[:, 0]) <= 0):
        r = int(np.argmax(np.diff(data[:, 0]) <= 0)) + 3
        raise RecordedInputError(f"{path}:{r}: column t: times must increase")
    return data[:, 0], data[:, 1:]


def write_recorded_input(path, times, commands):
    """Write a recorded-input CSV (the format read_recorded_input reads)."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(RECORDED_COLUMNS)
        for t, c in zip(times, commands):
            writer.writerow([repr(float(t))] + [repr(float(v)) for v in c])


def recorded_trajectory(path):
    """Zero-order-hold trajectory (4,) of a recorded flight, held after its last sample."""
    times, commands = read_recorded_input(path)
    times = np.append(times, times[-1] + 1e6)
    commands = np.vstack([commands, commands[-1:]])
    return PiecewisePolynomial.ZeroOrderHold(times, commands.T)


class ClockedTarget(LeafSystem):
    """A trajectory on the flight's pilot clock rather than the simulation's time: with
    take-off (control.phases) the pilot model's waypoints (and a random pilot's sticks)
    count from the moment PAC/CAC engage, however long the take-off took.

    Input ``pilot_clock`` (1, s); output ``name`` (the trajectory's rows; ``target``, 3, m,
    world, for the waypoints)."""

    def __init__(self, trajectory, name="target"):
        super().__init__()
        self.trajectory = trajectory
        self._clock = self.DeclareVectorInputPort("pilot_clock", 1)
        self.DeclareVectorOutputPort(name, trajectory.rows(), self._calc,
                                     prerequisites_of_calc={self._clock.ticket()})

    def _calc(self, context, output):
        t = max(0.0, float(self._clock.Eval(context)[0]))
        output.SetFromVector(self.trajectory.value(t).ravel())


def pilot_land_time(scenario):
    """Pilot-clock time (s) the timeline lands at: ``phases.land_after_s`` after the pilot
    model's last waypoint or the random pilot's last hold; None for a recorded pilot (its
    own sticks decide)."""
    if scenario.pilot.kind == "random_sticks":
        return scenario.pilot.random_sticks.duration_s + scenario.phases.land_after_s
    if scenario.pilot.kind != "pilot_model":
        return None
    last = scenario.pilot.waypoints[-1].time if scenario.pilot.waypoints else 0.0
    return last + scenario.phases.land_after_s


@dataclass(frozen=True)
class PilotContract:
    """What a pilot block declares beyond its ports ``measured_state`` (in) and ``commands``
    (out, 4): the flight wires these from the declaration, never by asking for a port."""

    # It has the input ``pilot_clock`` (1, s since PAC/CAC engaged) its script follows.
    follows_pilot_clock: bool = False
    # It has the output ``phase_request`` (1): +1 take off, -1 land, 0 nothing (a person).
    requests_phases: bool = False


def make_human_input(scenario, params):
    """The person on the leader as one Diagram, whatever the source.

    Ports (the same for every source, so a gamepad or keyboard source slots in):
    input ``measured_state`` (plant layout; the pilot model looks at it, a recording
    does not), output ``commands`` (4): [roll_d, pitch_d, yaw_d (rad), thrust_d (N)].
    With take-off and landing (``phases.enabled``) the pilot model also has the input
    ``pilot_clock`` (1, s since PAC/CAC engaged) its waypoints follow.
    """
    builder = DiagramBuilder()
    size = StateLayout(params.n, quad_attitudes=True).size
    if scenario.pilot.kind == "random_sticks":
        hover = float(hover_equilibrium(params, check_thrust_limits=False).thrusts[0])
        path = scenario.pilot.random_sticks.trajectory(hover)
        if scenario.phases.enabled:
            sticks = builder.AddNamedSystem("random_sticks", ClockedTarget(path, "commands"))
            builder.ExportInput(sticks.get_input_port(), "pilot_clock")
        else:
            sticks = builder.AddNamedSystem("random_sticks", TrajectorySource(path))
        sink = builder.AddNamedSystem("measured_state", PassThrough(size))
        builder.ExportInput(sink.get_input_port(), "measured_state")
        builder.ExportOutput(sticks.get_output_port(), "commands")
    elif scenario.pilot.kind == "recorded":
        sticks = builder.AddNamedSystem(
            "recorded_input", TrajectorySource(recorded_trajectory(scenario.pilot.recorded_file)))
        # A recording ignores the vehicles; the port is kept so the wiring never changes.
        sink = builder.AddNamedSystem("measured_state", PassThrough(size))
        builder.ExportInput(sink.get_input_port(), "measured_state")
        builder.ExportOutput(sticks.get_output_port(), "commands")
    else:
        path = waypoint_trajectory(scenario.pilot.waypoints, scenario.target)
        if scenario.phases.enabled:
            target = builder.AddNamedSystem("waypoints", ClockedTarget(path))
            builder.ExportInput(target.get_input_port(), "pilot_clock")
        else:
            target = builder.AddNamedSystem("waypoints", TrajectorySource(path))
        pilot = builder.AddNamedSystem("pilot_model", make_leader_pilot(
            params, scenario.leader, scenario.thrust_map))
        builder.Connect(target.get_output_port(), pilot.GetInputPort("target"))
        builder.ExportInput(pilot.GetInputPort("measured_state"), "measured_state")
        builder.ExportOutput(pilot.GetOutputPort("commands"), "commands")
    diagram = builder.Build()
    diagram.set_name("human_input")
    diagram.contract = PilotContract(
        follows_pilot_clock=scenario.phases.enabled and scenario.pilot.kind != "recorded")
    return diagram
