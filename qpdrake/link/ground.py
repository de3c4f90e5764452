"""Flying the ground diagram against real drones (or ``qpdrake hwsim``), start to finish.

    armed_link:   open the link -> wait for every heartbeat and pose -> two-step arming
    fly_hardware: the diagram in realtime (target_realtime_rate 1) -> controlled descent
                  at the end of the plan
    armed_link:   disarm -> close (however the flight ended)

Stops: the e-stop is latched by SIGINT (Ctrl-C), SIGUSR1, or the key ``x`` / space on
the terminal, and disarms every drone at once; SIGTERM asks for a controlled descent
(land now) instead. Everything the safety layer did is in the returned info's
``safety_events``, with times and reasons.
"""

import contextlib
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
from ..common import jit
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


class LinkSession:
    """The stops a person has over one armed flight: the signals and the e-stop keys.

    Before take-off a stop signal latches the e-stop and raises LinkError where the link
    wait or the arming prompt stands; from ``take_off()`` on the Simulator monitor ends
    the run instead (an exception must not cross Drake's C++ frames), and SIGTERM lands."""

    def __init__(self, flight, keyboard):
        self.diagram, self.supervisor = flight.diagram, flight.vehicles.supervisor
        self.keyboard = keyboard      # pilot.keyboard.Keyboard; the flight reads it raw
        self.flying = False

    def take_off(self):
        """From now on a signal stops or lands the flight through the monitor."""
        self.flying = True

    def on_signal(self, signum, _frame):
        """SIGINT, SIGUSR1: e-stop; SIGTERM: land now in flight, e-stop before it."""
        name = signal.Signals(signum).name
        if signum == signal.SIGTERM and self.flying:
            self.supervisor.start_descent("SIGTERM: land now")
            return
        self.supervisor.emergency_stop(f"signal {name}")
        if not self.flying:
            raise LinkError(f"stopped by {name} before take-off; every drone disarmed")

    def stops(self, root):
        """Monitor check: an e-stop key latches the e-stop, and a latched e-stop ends the run
        (None: go on)."""
        keys = self.keyboard.keys("e-stop")
        if any(k in keys for k in _ESTOP_KEYS):
            self.supervisor.emergency_stop(f"key {keys!r} pressed")
        if self.supervisor.estop:
            return EventStatus.ReachedTermination(self.diagram, "emergency stop")
        return None


@contextlib.contextmanager
def armed_link(flight, commands_now, confirm=None, keyboard=None):
    """The link of ``flight`` (vehicles: hardware) open and every drone armed, for a ``with``
    block; yields its LinkSession.

    On the way in: the link opened, the stop signals' handlers installed, every drone's
    heartbeat and every body's pose awaited, two-step arming (``arm``). On the way out,
    however the block is left, an exception included: every drone disarmed, said a few
    times (UDP may drop one), the old handlers back, the link closed.

    commands_now(): the controllers' commands (n, 4) now, sent while arming; confirm(step)
    -> bool: the answer at each arming step (default: hardware.arming's prompt, or yes);
    keyboard: the Keyboard the e-stop keys are read from (default: this terminal)."""
    hv = flight.vehicles
    link, sup = hv.ground_link, hv.supervisor
    session = LinkSession(flight, keyboard or Keyboard())
    handlers = {}
    link.open()
    try:
        for sig in (signal.SIGINT, signal.SIGUSR1, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, session.on_signal)
        wait_for_link(link, hv.settings.connect_timeout_s, hv.period)
        arm(link, commands_now, hv.period, confirm)
        yield session
    finally:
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


def _landed(flight):
    """Monitor check: take-off and landing (phases) put every quad on the floor, so disarm
    them there; end the run once every drone is disarmed (None: go on)."""
    phases, sup = flight.phases, flight.vehicles.supervisor

    def check(root):
        if phases is not None and not sup.all_down() and \
                round(phases.GetOutputPort("phase").Eval(
                    phases.GetMyContextFromRoot(root))[0]) == LANDED:
            sup.land_now("landed: every quad down (take-off and landing phases)")
        if sup.all_down():
            return EventStatus.ReachedTermination(flight.diagram, "all drones disarmed")
        return None

    return check


def _cutting_motors(crash, sup):
    """The CrashMonitor ``crash``, with an e-stop at the crash: the mocap shows one, so cut
    the motors at once."""

    def judge(root):
        status = crash(root)
        if crash.reason:
            sup.emergency_stop(f"crash seen by the mocap: {crash.reason}")
        return status

    return judge


def hardware_records(frames, telemetry, wall0, unix0):
    """The link's records (GroundLink.records) as flight.mcap takes them (sim/flight_log.py),
    on the flight's clock: ``wall0`` the link's clock (s) and ``unix0`` the unix time at
    flight time 0.

    mocap_frames: t (arrival, flight s), body (0 payload, 1 + i quad i), capture_s (the
    mocap's clock), arrival_unix_s, gap (frames missing before it), stale (k,), position
    (k, 3) m, quaternion (k, 4) [w, x, y, z]; telemetry: t, drone, kind, armed, failsafe
    (heartbeats; nan otherwise), battery_v (nan otherwise), text (k,)."""
    from scipy.spatial.transform import Rotation
    k = len(frames)
    arrival = np.array([f[4] for f in frames], float) - wall0
    R = np.array([f[3] for f in frames], float).reshape(k, 3, 3)
    quat = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]] if k else np.zeros((0, 4))
    quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)          # w >= 0, as model/linalg's
    mocap = dict(t=arrival, body=np.array([f[0] for f in frames], int),
                 capture_s=np.array([f[1] for f in frames], float),
                 arrival_unix_s=unix0 + arrival,
                 gap=np.array([f[5] for f in frames], int),
                 stale=np.array([f[6] for f in frames], bool),
                 position=np.array([f[2] for f in frames], float).reshape(k, 3), quaternion=quat)
    hb = [e[3] if e[2] == "heartbeat" else (math.nan, math.nan) for e in telemetry]
    tele = dict(t=np.array([e[0] for e in telemetry], float) - wall0,
                drone=np.array([e[1] for e in telemetry], int),
                kind=np.array([e[2] for e in telemetry], str),
                armed=np.array([h[0] for h in hb], float),
                failsafe=np.array([h[1] for h in hb], float),
                battery_v=np.array([e[3] if e[2] == "battery" else math.nan
                                    for e in telemetry], float),
                text=np.array([e[4] for e in telemetry], str))
    return dict(mocap_frames=mocap, telemetry=tele)


def _hardware_info(hv, preflight_s, realtime_scheduling):
    """What a hardware run reports beyond every run's info (sim/run_tail.py): the wall time
    before take-off, the safety layer's actions, the link's numbers, and its records of
    what came in (hardware_records) with the unix time of flight time 0 they are on."""
    sup = hv.supervisor
    lat = np.array(hv.latencies)
    # hv's clock at flight time 0 (HardwareVehicles.start_clock): the logs' time origin.
    wall0 = hv._wall0
    unix0 = time.time() - (hv.clock() - wall0)
    return dict(
        start_unix_s=unix0,
        **hardware_records(*hv.ground_link.records(), wall0, unix0),
        preflight_wall_s=preflight_s,
        safety_events=[e.line() for e in sup.events],
        safety_log=[dict(unix_s=e.unix_s, flight_s=e.flight_s, drone=e.drone, action=e.action,
                         reason=e.reason) for e in sup.events],
        link=dict(
            realtime_scheduling=realtime_scheduling,   # SCHED_FIFO granted (sim/realtime.py)
            # ticks, deadline_misses (overruns among them: the ground's own work took longer
            # than a period; the rest, the machine's), max_lateness_s, lateness_p99_s and
            # the worst ticks (sim/realtime.py DeadlineAccount)
            **hv.deadlines.summary(),
            latency_p50_s=float(np.percentile(lat, 50)) if lat.size else None,
            latency_p99_s=float(np.percentile(lat, 99)) if lat.size else None,
            latency_max_s=float(lat.max()) if lat.size else None,
            **hv.ground_link.report()))


def fly_hardware(flight, scenario, progress=True, confirm=None, keyboard=None, monitor_hook=None):
    """Fly ``flight`` (built with vehicles: hardware); returns (flight, logs, info) as fly()."""
    hv = flight.vehicles
    sup = hv.supervisor
    simulator = Simulator(flight.diagram)
    simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    hv_context = hv.GetMyMutableContextFromRoot(context)
    commands_context = flight.commands.GetMyContextFromRoot(context)

    def commands_now():
        hv.ground_link.pump()
        hv.InitializeFromLink(hv_context)
        return flight.commands.get_output_port(0).Eval(commands_context).reshape(hv.n, 4)

    # Wall time before the flight (link up, a person arming) is reported on its own, so the
    # flight's realtime factor is the flight's.
    wall = time.perf_counter()
    # The link wait, the arming and the flight are the realtime part; the outputs after it
    # are written at ordinary priority.
    with RealtimePriority(hv.settings.realtime_priority, "qpdrake ground") as priority, \
            armed_link(flight, commands_now, confirm, keyboard) as session:
        duration = scenario.simulation.duration
        bar = Progress(duration) if progress else None
        crash = CrashMonitor(flight, scenario.simulation, bar)
        simulator.set_monitor(watched(_cutting_motors(crash, sup), monitor_hook, session.stops,
                                      _landed(flight)))
        session.take_off()
        hv.ground_link.mark_flight_start()
        hv.InitializeFromLink(hv_context)
        preflight_s = time.perf_counter() - wall
        wall = time.perf_counter()
        hv.start_clock()        # Drake's realtime pacing takes its reference in Initialize
        compiled_before = jit.compilations()
        simulator.Initialize()
        with session.keyboard:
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
    logs, info = run_tail(flight, context, crash, compiled_before, time.perf_counter() - wall)
    info.update(_hardware_info(hv, preflight_s, priority.granted))
    return flight, logs, info
