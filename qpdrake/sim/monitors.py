"""Simulator monitors that end a run at the first crash (model.crash's rules).

``CrashMonitor`` judges a whole flight (the Vehicles block's true state and tensions) at
the log rate; ``SlackCableMonitor`` watches a bare plant's cable tensions at every step;
``report_compilations`` says whether a kernel compiled while a flight ran.
"""

import sys

from pydrake.systems.framework import EventStatus

from ..common import jit
from ..model.crash import CrashRules


def report_compilations(before):
    """How many kernel versions were compiled (or loaded) since ``jit.compilations()`` was
    ``before``, at a flight's start: it should be 0 (common/jit.py). Any is said on stderr,
    because in a realtime flight each one is a stall of up to seconds."""
    count = jit.compilations() - before
    if count:
        print(f"qpdrake: {count} compiled kernel version(s) were made during the flight, each "
              "a stall of up to seconds in a realtime loop: a kernel's compiled() was first "
              "asked for in a frame, not in its system's constructor (common/jit.py)",
              file=sys.stderr)
    return count


class CrashMonitor:
    """Ends the simulation at the first crash and remembers why (Simulator monitor).

    flight: a FlightDiagram; settings: the scenario's SimulationSettings (floor_z,
    tilt_margin_deg, max_slack_s, log_period); progress: called with the time at each step.
    On hardware there is no tension sensor, so the slack rule is left out there, and so are
    the rules of the mechanism running into itself: the ground's state is built from mocap
    poses, in which every cable reads as taut and straight, so a drone landing beside the
    slack payload would read as its cable in its rotors. hwsim, which knows its cables'
    modes, judges those rules itself (hwsim/physics.py, the same rule set).
    """

    def __init__(self, flight, settings, progress=None):
        self.flight, self.settings, self.progress = flight, settings, progress
        contact = settings.floor_contact
        self.rules = CrashRules(flight.params, flight.layout, floor_z=settings.floor_z,
                                tilt_margin_deg=settings.tilt_margin_deg,
                                max_slack_s=settings.max_slack_s,
                                collisions=not flight.hardware,
                                cable_contact_m=None if flight.hardware
                                else settings.cable_contact_m,
                                cable_clearance_m=None if flight.hardware
                                else settings.cable_clearance_m,
                                # Real drones rest on a real floor, whatever the scenario's
                                # simulated contact says.
                                floor_depth=contact.crash_depth(settings.max_touchdown_speed)
                                if contact.enabled or flight.hardware else 0.0)
        # Hybrid cables model slack (take-off, landing): it is physics, not a crash.
        self._judge_slack = settings.cables != "hybrid"
        self._last_check = -float("inf")
        self.reason, self.time = None, None

    def __call__(self, root):
        t = root.get_time()
        if self.progress:
            self.progress(t)
        # Nothing changes between log samples that a crash rule could see sooner (on
        # hardware this also keeps the check's cost out of each realtime tick).
        if t - self._last_check < self.settings.log_period - 1e-12:
            return EventStatus.Succeeded()
        self._last_check = t
        vehicles = self.flight.vehicles
        vc = vehicles.GetMyContextFromRoot(root)
        why = self.rules.judge_state(vehicles.GetOutputPort("true_state").Eval(vc))
        if not self._judge_slack:
            pass
        elif why is None and "cable_slack_s" in vehicles.contract.extra_outputs:
            # The compiled vehicles time each slack spell at every RK4 step themselves.
            why = self.rules.judge_slack_durations(
                vehicles.GetOutputPort("cable_slack_s").Eval(vc))
        elif why is None and not self.flight.hardware:
            why = self.rules.judge_tension(t, vehicles.GetOutputPort("cable_tensions").Eval(vc))
        if why is None:
            return EventStatus.Succeeded()
        self.reason, self.time = why, t
        return EventStatus.ReachedTermination(self.flight.diagram, f"crash at t = {t:.3f} s: {why}")


class SlackCableMonitor:
    """Simulator monitor that stops (or warns) when a cable's tension goes negative.

    The taut-cable model is wrong once T_i < 0, so a simulation must not carry
    on silently. Use ``simulator.set_monitor(SlackCableMonitor(plant, ...))``;
    every detection is kept in ``events`` as (time_s, cable_index, tension_N).
    action: "stop" ends the simulation with a message naming time and cable;
    "warn" records and prints once per cable, then carries on.
    """

    def __init__(self, plant, action="stop", printer=print):
        if action not in ("stop", "warn"):
            raise ValueError(f"action: expected 'stop' or 'warn', got {action!r}")
        self._plant = plant
        self._rules = CrashRules(plant.params, plant.layout)
        self._port = plant.GetOutputPort("cable_tensions")
        self.action = action
        self.events = []
        self._warned = set()
        self._printer = printer

    def __call__(self, root_context):
        context = self._plant.GetMyContextFromRoot(root_context)
        tension = self._port.Eval(context)
        t = root_context.get_time()
        for i, Ti, _ in self._rules.slack(t, tension):
            self.events.append((t, i, Ti))
            message = (f"cable {i} went slack at t = {t:.4f} s (tension {Ti:.4g} N); "
                       "the taut-cable model is no longer valid")
            if self.action == "stop":
                return EventStatus.ReachedTermination(self._plant, message)
            if i not in self._warned:
                self._warned.add(i)
                self._printer("warning: " + message)
        return EventStatus.Succeeded()


