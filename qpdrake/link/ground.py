"""Flying the ground diagram against real drones (or ``qpdrake hwsim``), start to finish.

    open the link -> wait for every heartbeat and pose -> two-step arming
    -> the diagram in realtime (target_realtime_rate 1) -> controlled descent at the
    end of the plan -> disarm -> close

Stops: the e-stop is latched by SIGINT (Ctrl-C), SIGUSR1, or the key ``x`` / space on
the terminal, and disarms every drone at once; SIGTERM asks for a controlled descent
(land now) instead. Everything the safety layer did is in the returned info's
``safety_events``, with times and reasons.
"""

import math
import os
import select
import signal
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from ..control.phases import LANDED
from ..pilot.keyboard import Keyboard
from ..model import jit
from ..sim.monitors import CrashMonitor
from ..sim.progress import Progress
from ..sim.realtime import RealtimePriority
from ..sim.run_tail import run_tail, watched
from .link_client import LinkError
from .safety import Mode

_ESTOP_KEYS = ("x", "X", " ")


def _prompt(text, idle=None, period=0.01, stdin=None, stdout=None):
    """Ask ``text`` and return the line typed, without its newline ("" at the end of input).

    While nobody has answered, ``idle()`` runs every ``period`` s: the ground reads its link
    and keeps its heartbeat going while a person reads the prompt. Before, nothing read the
    socket then; its buffer filled in 0.6 s and the rest of the wait was dropped there. The
    line is read a byte at a time from the file descriptor, so nothing after it is taken
    from the keys the flight reads (the e-stop)."""
    stdin, stdout = stdin or sys.stdin, stdout or sys.stdout
    stdout.write(text)
    stdout.flush()
    try:
        fd = stdin.fileno()
    except (AttributeError, OSError, ValueError):
        fd = None
    if fd is None or idle is None:
        return stdin.readline().rstrip("\n")
    line = bytearray()
    while True:
        if not select.select([fd], [], [], period)[0]:
            idle()
            continue
        c = os.read(fd, 1)
        if c in (b"", b"\n"):
            return line.decode(errors="replace").rstrip("\r")
        line += c


def wait_for_link(link, timeout_s, period):
    """Pump the link (a GroundLink) until every drone's heartbeat and every body's pose has
    arrived."""
    end = time.monotonic() + timeout_s
    while True:
        now = time.monotonic()
        link.pump()
        link.heartbeat(now)
        missing = link.missing()
        if not missing:
            return
        if now > end:
            raise LinkError(f"after {timeout_s:g} s nothing from: " + "; ".join(missing)
                            + " (is `qpdrake hwsim` or the drones' bridge running, with the "
                            "same key and addresses?)")
        time.sleep(period)


def arm(link, commands_now, period, confirm=None, timeout_s=3.0):
    """Two-step arming, then ARM to every drone until its heartbeat says armed.

    link: the GroundLink; commands_now(): the controllers' commands (n, 4) now; period:
    the command period, s (how often the link is read and the commands sent meanwhile)."""
    sup, hw = link.supervisor, link.settings
    if hw.arming == "prompt" and confirm is None:
        def idle():
            link.pump()
            link.heartbeat(time.monotonic())

        def confirm(step):
            answer = _prompt(f"arming step {step} of 2: type 'arm' and Enter (anything else "
                             "aborts): ", idle, period)
            return answer.strip().lower() == "arm"
    elif confirm is None:
        def confirm(step):
            return True
    if not confirm(1) or not sup.request_arm():
        raise LinkError("arming aborted at step 1")
    if not confirm(2) or not sup.confirm_arm():
        raise LinkError("arming aborted at step 2")
    end = time.monotonic() + timeout_s
    last_arm = -math.inf
    while not all(m == Mode.FLYING for m in sup.modes):
        now = time.monotonic()
        if now > end:
            waiting = [i for i, m in enumerate(sup.modes) if m != Mode.FLYING]
            sup.emergency_stop(f"drones {waiting} did not confirm arming within {timeout_s:g} s")
            link.send_commands(commands_now(), 0.0, True)
            raise LinkError(f"drones {waiting} did not confirm arming within {timeout_s:g} s; "
                            "all disarmed")
        if now - last_arm > 0.2:
            link.send_arm(True)
            last_arm = now
        link.pump()
        link.send_commands(commands_now(), 0.0, True)
        link.heartbeat(now)
        time.sleep(period)


def fly_hardware(flight, scenario, progress=True, confirm=None, keyboard=None, monitor_hook=None):
    """Fly ``flight`` (built with vehicles: hardware); returns (flight, logs, info) as fly()."""
    hv = flight.vehicles
    link, sup = hv.link, hv.supervisor
    phases = flight.phases
    simulator = Simulator(flight.diagram)
    simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    hv_context = hv.GetMyMutableContextFromRoot(context)
    mux_context = flight.mux.GetMyContextFromRoot(context)

    def commands_now():
        link.pump()
        hv.InitializeFromLink(hv_context)
        return flight.mux.get_output_port(0).Eval(mux_context).reshape(hv.n, 4)

    handlers = {}

    flying = [False]

    def on_signal(signum, _frame):
        name = signal.Signals(signum).name
        if signum == signal.SIGTERM and flying[0]:
            sup.start_descent("SIGTERM: land now")
            return
        sup.emergency_stop(f"signal {name}")
        if not flying[0]:
            # Before the flight, abort the wait or the arming prompt where it stands (during
            # it the monitor ends the run: an exception must not cross Drake's C++ frames).
            raise LinkError(f"stopped by {name} before take-off; every drone disarmed")

    link.open()
    # Wall time before the flight (link up, a person arming) is reported on its own, so the
    # flight's realtime factor is the flight's.
    wall = time.perf_counter()
    preflight_s = None
    # The link wait, the arming and the flight are the realtime part; the outputs after it
    # are written at ordinary priority.
    with RealtimePriority(hv.settings.realtime_priority, "qpdrake ground") as priority:
        try:
            for sig in (signal.SIGINT, signal.SIGUSR1, signal.SIGTERM):
                handlers[sig] = signal.signal(sig, on_signal)
            wait_for_link(link, hv.settings.connect_timeout_s, hv.period)
            arm(link, commands_now, hv.period, confirm)
            duration = scenario.simulation.duration
            bar = Progress(duration) if progress else None
            crash = CrashMonitor(flight, scenario.simulation, bar)
            keyboard = keyboard or Keyboard()

            def stops(root):
                keys = keyboard.keys("e-stop")
                if any(k in keys for k in _ESTOP_KEYS):
                    sup.emergency_stop(f"key {keys!r} pressed")
                if sup.estop:
                    return EventStatus.ReachedTermination(flight.diagram, "emergency stop")
                if phases is not None and not sup.all_down() and \
                        round(phases.GetOutputPort("phase").Eval(
                            phases.GetMyContextFromRoot(root))[0]) == LANDED:
                    # Take-off and landing put every quad on the floor: disarm them there.
                    sup.land_now("landed: every quad down (take-off and landing phases)")
                if sup.all_down():
                    return EventStatus.ReachedTermination(flight.diagram, "all drones disarmed")
                return None

            def judge(root):
                status = crash(root)
                if crash.reason:          # mocap shows a crash: cut the motors at once
                    sup.emergency_stop(f"crash seen by the mocap: {crash.reason}")
                return status

            simulator.set_monitor(watched(judge, monitor_hook, stops))
            flying[0] = True
            link.mark_flight_start()
            hv.InitializeFromLink(hv_context)
            preflight_s = time.perf_counter() - wall
            wall = time.perf_counter()
            hv.start_clock()        # Drake's realtime pacing takes its reference in Initialize
            compiled_before = jit.compilations()
            simulator.Initialize()
            with keyboard:
                simulator.AdvanceTo(duration)
                if bar:
                    bar.close()
                    bar = None
                if not sup.estop and not sup.all_down():
                    sup.start_descent("end of the flight plan")
                    now, longest = context.get_time(), hv.settings.max_descent_s + 1.0
                    # The descent is its own phase: it ends at touchdown, usually early.
                    bar = Progress(longest, label="descent", start=now) if progress else None
                    crash.progress = bar
                    simulator.AdvanceTo(now + longest)
            if bar:
                bar.close()
        finally:
            # Whatever happened, leave every drone disarmed and say so on the wire a few times
            # (UDP may drop one).
            if link.is_open:
                if not sup.all_down():
                    sup.record(-1, "disarm on exit", "the run ended with drones still armed",
                               once=False)
                for _ in range(5):
                    link.send_arm(False, force=sup.estop)
                    time.sleep(0.01)
            for sig, old in handlers.items():
                signal.signal(sig, old)
            link.close()
    logs, info = run_tail(flight, context, crash, compiled_before, time.perf_counter() - wall)
    lat = np.array(hv.latencies)
    info.update(
        preflight_wall_s=preflight_s,
        safety_events=[e.line() for e in sup.events],
        safety_log=[dict(unix_s=e.unix_s, flight_s=e.flight_s, drone=e.drone, action=e.action,
                         reason=e.reason) for e in sup.events],
        link=dict(
            realtime_scheduling=priority.granted,        # SCHED_FIFO granted (sim/realtime.py)
            # ticks, deadline_misses (overruns among them: the ground's own work took longer
            # than a period; the rest, the machine's), max_lateness_s, lateness_p99_s and
            # the worst ticks (sim/realtime.py DeadlineAccount)
            **hv.deadlines.summary(),
            latency_p50_s=float(np.percentile(lat, 50)) if lat.size else None,
            latency_p99_s=float(np.percentile(lat, 99)) if lat.size else None,
            latency_max_s=float(lat.max()) if lat.size else None,
            **link.report()))
    return flight, logs, info
