"""Run the ground diagram against `qpdrake hwsim` in two processes, on loopback, for tests."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np

# The realtime processes must not share the two cores with idle-spinning BLAS threads.
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def _free_ports(k, kind):
    """k distinct loopback ports of socket ``kind`` free right now (held until all are found)."""
    socks = [socket.socket(socket.AF_INET, kind) for _ in range(k)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def free_udp_ports(k):
    """k distinct loopback UDP ports free right now."""
    return _free_ports(k, socket.SOCK_DGRAM)


def free_tcp_ports(k):
    """k distinct loopback TCP ports free right now."""
    return _free_ports(k, socket.SOCK_STREAM)


def link_text(folder, duration, n=2, extra="", hwsim="", top="", pluto=False, arming="auto",
              crazyflie=False):
    """--scenario_text for vehicles: hardware on fresh ports with a fresh key (mode 600),
    flying ``duration`` s; ``extra`` adds hardware fields, ``hwsim`` hwsim fields, ``top``
    other top-level fields (each "name: value, ..."); ``arming`` the hardware.arming mode
    ("prompt": the ground asks on its stdin). With ``pluto`` the drones are
    PlutoX behind ``qpdrake pluto-bridge`` and the poses go through ``qpdrake
    mocap-bridge``: hwsim serves MSP/TCP and the mock feed, and ``folder/mocap.yaml`` is
    the mocap bridge's config. With ``crazyflie`` the drones are Crazyflies behind
    ``qpdrake crazyflie-bridge``: hwsim answers CRTP over UDP at each drone's
    crazyflie_uri, and the ground forwards each drone its pose (hardware.forward_poses)."""
    key = os.path.join(folder, "key")
    with open(key, "w") as f:
        f.write(os.urandom(32).hex())
    os.chmod(key, 0o600)
    ports = free_udp_ports(n + 3)
    tcp = free_tcp_ports(n) if pluto else []
    crtp = free_udp_ports(n) if crazyflie else []
    drones = ", ".join(f"{{address: '127.0.0.1:{p}', system_id: {i + 1}"
                       + (f", pluto_address: '127.0.0.1:{tcp[i]}'" if pluto else "")
                       + (f", crazyflie_uri: 'udp://127.0.0.1:{crtp[i]}'" if crazyflie else "")
                       + "}" for i, p in enumerate(ports[3:]))
    if crazyflie:
        extra = f"forward_poses: true, {extra}"
        hwsim = f"firmware: crazyflie, {hwsim}"
    if pluto:
        feed = f"127.0.0.1:{ports[2]}"
        hwsim = f"firmware: pluto, mocap_output: feed, mocap_feed_address: '{feed}', {hwsim}"
        with open(os.path.join(folder, "mocap.yaml"), "w") as f:
            f.write(f"mocap: {{backend: mock, feed_address: '{feed}', rate_hz: 100}}\n"
                    f"rigid_bodies: {{payload: payload, quads: "
                    f"[{', '.join(f'quad{i}' for i in range(n))}]}}\n")
    return (f"{{vehicles: hardware, hardware: {{key_file: '{key}', arming: {arming}, "
            f"ground_address: '127.0.0.1:{ports[0]}', mocap_address: '127.0.0.1:{ports[1]}', "
            f"drones: [{drones}], {extra}}}, hwsim: {{{hwsim}}}, "
            f"simulation: {{duration: {duration}}}, {top}}}")


class Flight:
    """Results of one two-process flight."""

    def __init__(self, folder):
        self.folder = folder
        # A ground killed mid-flight (a watchdog test) writes nothing: metrics and log None.
        self.metrics = self.ground_log = None
        if os.path.exists(os.path.join(folder, "ground", "metrics.json")):
            with open(os.path.join(folder, "ground", "metrics.json")) as f:
                self.metrics = json.load(f)
            self.ground_log = np.load(os.path.join(folder, "ground", "trajectory.npz"))
        with open(os.path.join(folder, "sim", "hwsim.json")) as f:
            self.hwsim = json.load(f)
        self.sim_log = np.load(os.path.join(folder, "sim", "hwsim_trajectory.npz"))
        self.bridge = self.mocap = None         # the bridges' summaries, when they ran
        for name, attr in (("pluto_bridge", "bridge"), ("crazyflie_bridge", "bridge"),
                           ("mocap_bridge", "mocap")):
            path = os.path.join(folder, name, f"{name}.json")
            if os.path.exists(path):
                with open(path) as f:
                    setattr(self, attr, json.load(f))

    def health(self, name):
        """The logged link_health entry ``name`` over time."""
        names = list(self.ground_log["link_health_names"])
        return self.ground_log["link_health"][:, names.index(name)]

    def events(self, action):
        return [e for e in self.metrics["safety_log"] if e["action"] == action]


def wait_for_arming(log_path, n, timeout=60.0):
    """Block until the ground's log (its stderr) says all ``n`` drones are armed: a test
    acts a few seconds into the flight by the flight's own news, not after a wall-clock
    sleep that a slow start-up (gain design, a fresh install's first kernels) shifts."""
    end = time.monotonic() + timeout
    while True:
        text = open(log_path).read() if os.path.exists(log_path) else ""
        if all(f"drone {i}: armed" in text for i in range(n)):
            return
        assert time.monotonic() < end, f"not armed after {timeout} s: {text[-2000:]}"
        time.sleep(0.05)


def _start(folder, name, args):
    """`qpdrake ARGS` with stderr to folder/NAME.log; waits for its "ready" line."""
    log = open(os.path.join(folder, f"{name}.log"), "w")
    p = subprocess.Popen([sys.executable, "-u", "-m", "qpdrake.cli", *args],
                         stdout=subprocess.PIPE, stderr=log, text=True, env=ENV)
    line = p.stdout.readline()
    log.flush()
    assert "ready" in line, (line, open(log.name).read())
    return p, log


# A loop this late means the machine stopped the process (seen: the ground and hwsim both
# 150-190 ms late in the same instant, ~1 flight in 10 with four processes on two cores
# before the loops ran under realtime scheduling), longer than half the 100 ms pose
# watchdog: that flight says little about the code, so it is flown once more. Nothing
# else is retried: lost frames, missed deadlines, a crash or an error are the flight's own.
MACHINE_STALL_S = 0.05


def _loops(flight):
    """Each realtime loop's deadline account (sim/realtime.py DeadlineAccount), by name."""
    loops = dict(hwsim=flight.hwsim)
    if flight.metrics is not None:
        loops["ground"] = flight.metrics["link"]
    if flight.bridge is not None:
        loops["bridge"] = flight.bridge
    return loops


def machine_stall(flight):
    """Why ``flight`` met a machine stall (a loop of the ground, hwsim or a bridge more
    than MACHINE_STALL_S late, measured by that loop's own deadline account), or None."""
    late = [f"{name} loop {1e3 * a['max_lateness_s']:.0f} ms late"
            for name, a in _loops(flight).items()
            if a["max_lateness_s"] is not None and a["max_lateness_s"] > MACHINE_STALL_S]
    return ", ".join(late) or None


def _account(flight):
    """What the report keeps of each loop: worst lateness (ms), misses, overruns."""
    return {name: dict(max_ms=round(1e3 * a["max_lateness_s"], 1), misses=a["deadline_misses"],
                       overruns=a["overruns"], ticks=a["ticks"])
            for name, a in _loops(flight).items()}


def _report(entry):
    """One line of the suite's flight report (conftest.py summarises it at the end)."""
    path = os.environ.get("QPDRAKE_FLIGHT_REPORT")
    if path:
        entry = dict(entry, test=os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" ", 1)[0])
        with open(path, "a") as f:          # one short append per line: whole lines
            f.write(json.dumps(entry) + "\n")


def assert_flew(flight, crash_ok=False):
    """What every two-process flight must show, stalled or not: nothing compiled in a
    frame (common/jit.py), and, unless ``crash_ok``, no crash on either side."""
    assert flight.metrics is None or flight.metrics["kernels_compiled_in_flight"] == 0, \
        flight.metrics
    assert flight.hwsim["kernels_compiled_in_flight"] == 0, flight.hwsim
    if not crash_ok:
        assert flight.metrics is None or not flight.metrics["crashed"], \
            flight.metrics["crash_reason"]
        assert not flight.hwsim["crashed"], flight.hwsim["crash_reason"]


def fly(folder, scenario_name, text, hwsim_args=(), during=None, stdin=None, timeout=120,
        bridges=False, check=None, crash_ok=False, ground=("simulate", "--no_replay")):
    """hwsim in one process, `qpdrake simulate` (the ground) in another; returns a Flight.

    With ``bridges`` (a ``link_text(..., pluto=True)`` scenario) `qpdrake pluto-bridge`
    and `qpdrake mocap-bridge` run between them, each in its own process; with
    ``bridges="crazyflie"`` (``link_text(..., crazyflie=True)``) `qpdrake crazyflie-bridge`
    does, its cflib TOC cache in ``folder/cflib_cache``.
    ``during(ground_process)`` runs while the ground flies (to send it a signal, say);
    ``ground``: the ground's command and its own arguments (``qpdrake calibrate --step ...``
    flies a calibration flight instead).

    Every flight must end with the ground's exit status 0 (no controller error) and pass
    ``assert_flew`` and ``check(flight)`` (the test's checks of the outcome, such as the
    phase sequence), the first one included. Only a flight in which the machine stalled
    a loop (``machine_stall``) is flown once more; the test's further assertions are on
    the flight returned. Each flight and each retry goes to the suite's flight report."""
    f = _fly_once(folder, scenario_name, text, hwsim_args, during, stdin, timeout, bridges,
                  ground)
    stall = machine_stall(f)
    _report(dict(retried=stall is not None, why=stall, folder=folder, loops=_account(f)))
    assert_flew(f, crash_ok)
    if check:
        check(f)
    if stall is None:
        return f
    aside = os.path.join(folder, "stalled")
    os.makedirs(aside)
    for name in os.listdir(folder):
        if name not in ("stalled", "key", "mocap.yaml", "cflib_cache"):
            os.rename(os.path.join(folder, name), os.path.join(aside, name))
    print(f"link_helpers.fly: machine stall ({stall}); the first flight passed its outcome "
          f"checks and is in {aside}; flying again", file=sys.stderr)
    f = _fly_once(folder, scenario_name, text, hwsim_args, during, stdin, timeout, bridges,
                  ground)
    _report(dict(retried=False, why=None, folder=folder, second_of=aside, loops=_account(f)))
    assert_flew(f, crash_ok)
    if check:
        check(f)
    return f


# The processes of the flight under way, by name ("ground", "crazyflie_bridge", ...): what a
# ``during`` may signal besides the ground it is given.
PROCESSES = {}


def _fly_once(folder, scenario_name, text, hwsim_args, during, stdin, timeout, bridges,
              ground_command):
    PROCESSES.clear()
    scenario = ["--scenario_name", scenario_name, "--scenario_text", text]
    sim, sim_out = _start(folder, "hwsim", ["hwsim", *scenario, "--duration", "120",
                                            "--output_dir", os.path.join(folder, "sim"),
                                            *hwsim_args])
    ground, helpers, logs = None, [], [sim_out]
    try:
        if bridges == "crazyflie":
            started = [("crazyflie_bridge", ["--cache_dir", os.path.join(folder, "cflib_cache")])]
        elif bridges:
            started = [("pluto_bridge", []),
                       ("mocap_bridge", ["--config", os.path.join(folder, "mocap.yaml")])]
        else:
            started = []
        if started:
            for name, extra in started:
                p, log = _start(folder, name, [name.replace("_", "-"), *scenario, *extra,
                                               "--output_dir", os.path.join(folder, name)])
                helpers.append(p)
                logs.append(log)
                PROCESSES[name] = p
        ground_out = open(os.path.join(folder, "ground.log"), "w")
        ground = subprocess.Popen(
            [sys.executable, "-u", "-m", "qpdrake.cli", ground_command[0], *scenario,
             *ground_command[1:], "--output_dir", os.path.join(folder, "ground"), "--quiet"],
            stdout=ground_out, stderr=subprocess.STDOUT, env=ENV,
            stdin=stdin if stdin is not None else subprocess.DEVNULL)
        PROCESSES["ground"] = ground
        if during:
            during(ground)
        ground.wait(timeout=timeout)
        sim.wait(timeout=30)
        for p in helpers:             # asked to stop, the bridges write their summaries
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=15)
    finally:
        for p in (ground, sim, *helpers):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        for log in logs:
            log.close()
    # A ``during`` that kills the ground on purpose says so (``during.kills_ground``).
    killed = getattr(during, "kills_ground", False) and ground.returncode == -signal.SIGKILL
    assert ground.returncode == 0 or killed, \
        open(os.path.join(folder, "ground.log")).read()[-3000:]
    return Flight(folder)



def pure_flight(plan_s, scenario_name="two_quad_rod_airborne"):
    """The scenario simulated without any link: (plan s, times, true states, layout, params)."""
    from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
    from qpdrake.flight import fly as simulate
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, scenario_name,
                             f"{{simulation: {{duration: {plan_s}}}}}")
    flight, logs, _ = simulate(scenario, progress=False)
    t, X = logs["true_state"]
    return plan_s, t, X, flight.layout, flight.params


def compare_with_pure(flight, pure):
    """(payload path RMS difference m, ground peak cable error, pure peak cable error) over
    the plan, at the ground's times."""
    from qpdrake.sim.metrics import performance
    plan_s, t_p, X_p, layout, params = pure
    log = flight.ground_log
    keep = log["t"] <= plan_s + 1e-9
    t_g, X_g = log["t"][keep], log["true_state"][keep]
    idx = np.clip(np.searchsorted(t_p, t_g), 0, len(t_p) - 1)
    rms = float(np.sqrt(np.mean(np.sum((X_g[:, :3] - X_p[idx, :3]) ** 2, axis=1))))
    psi_g = performance(layout, params, X_g)[0].max()
    psi_p = performance(layout, params, X_p)[0].max()
    return rms, psi_g, psi_p


# How far a flight through the real wire (hwsim, and the bridges) strays from the pure
# simulation of the same scenario over the 10 s plan, measured in 13 flights (MAVLink and
# PlutoX, idle and beside two CPU hogs): payload path 0.18-0.36 cm RMS, peak cable angle
# 0.013-0.073 deg from the pure one's 3.39 deg. A payload 10 % heavier than designed
# strays 4.3 cm RMS and 0.18 deg; one more frame of mocap latency 0.24 cm and 0.03 deg.
LIKE_PURE_RMS_M = 0.01
LIKE_PURE_PEAK_DEG = 0.15


def assert_like_pure(flight, pure):
    """The payload path within LIKE_PURE_RMS_M RMS, the peak cable angle within
    LIKE_PURE_PEAK_DEG of the pure simulation's (docs/hardware.md)."""
    rms, psi_g, psi_p = compare_with_pure(flight, pure)
    angle_g, angle_p = np.degrees(np.arccos(1 - psi_g)), np.degrees(np.arccos(1 - psi_p))
    print(f"like pure: {100 * rms:.3f} cm RMS, peak cable {angle_g:.3f} deg against "
          f"{angle_p:.3f} deg")
    assert rms < LIKE_PURE_RMS_M, rms
    assert abs(angle_g - angle_p) < LIKE_PURE_PEAK_DEG, (angle_g, angle_p,
                                                          flight.hwsim["lateness_p99_s"])
    return rms, angle_g, angle_p
