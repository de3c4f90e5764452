"""What every run of a flight Diagram shares, simulated (sim.simulate.run_simulation) or
on hardware (link.ground.fly_hardware): the monitor that chains the caller's checks
before the CrashMonitor, and the run's tail, its logs and the info every run reports
(docs/outputs.md).
"""

import time

from .monitors import report_compilations


def watched(crash, *checks):
    """One Simulator monitor: each of ``checks`` in turn, then ``crash`` (a CrashMonitor).

    A check (``None``: left out, as a caller's hook that is not given) returns None to go
    on, or an EventStatus, which is the step's (a person quitting, an emergency stop);
    otherwise the step's status is ``crash``'s."""
    checks = [c for c in checks if c is not None]

    def monitor(root):
        for check in checks:
            status = check(root)
            if status is not None:
                return status
        return crash(root)

    return monitor


def run_tail(flight, context, crash, compiled_before, wall_s):
    """(logs, info) of a finished run of ``flight`` (a FlightDiagram) in ``context`` (the
    simulator's root context): each logger's (times s, data samples x size), and
    duration_s (the Diagram's time reached), wall_s (as the caller timed it, s), crashed,
    crash_reason, crash_time_s (``crash``: its CrashMonitor), start_unix_s (when the run
    began, unix s: wall_s before now), kernels_compiled_in_flight
    (since ``compiled_before``, jit.compilations() at the start) and, with take-off and
    landing, phase_events."""
    logs = {}
    for name, logger in flight.loggers.items():
        log = logger.FindLog(context)
        logs[name] = (log.sample_times().copy(), log.data().T.copy())
    info = dict(duration_s=float(context.get_time()), wall_s=wall_s,
                start_unix_s=time.time() - wall_s,      # flight time 0 on the unix clock
                crashed=crash.reason is not None, crash_reason=crash.reason,
                crash_time_s=crash.time,
                kernels_compiled_in_flight=report_compilations(compiled_before))
    if flight.phases is not None:
        info["phase_events"] = [dict(t=t, phase=name, why=why)
                                for t, name, why in flight.phases.events]
    return logs, info
