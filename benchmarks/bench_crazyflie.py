"""The Crazyflie bridge's numbers: cflib connect time, send cost, command latency, tick lateness.

For K drones (1, 2, 3 by default) in one `qpdrake crazyflie-bridge` process (the real
CLI, a subprocess) it runs, each in its own process, on loopback:

- K simulated Crazyflies (``crazyflie_firmware.CrazyflieFirmware``, the quad of
  three_crazyflie_triangle, the crazyflie21_upgrade profile), polled at 1 kHz (each 1 ms
  tick also wakes on a datagram's arrival, so an arrival is stamped when it lands, not at
  the next tick), which record every commander setpoint with its arrival time
  (time.monotonic: one clock for every process on the machine) and the thrust units the
  firmware applies;
- the bridge (`qpdrake crazyflie-bridge --drone 0 [1 2]`, a scenario with
  hardware.forward_poses, each drone's crazyflie_uri at its firmware, a key of mode 600);
- a stand-in ground station here: it sends each drone its pose as ATT_POS_MOCAP at 100 Hz
  (what hardware.forward_poses does on the real ground: the simulated Crazyflie refuses
  arming without an extpose in the last second), arms every drone (the first second), and
  sends setpoints at 100 Hz (a random 0-9 ms phase, as bench_pluto does) whose thrust
  fraction changes at every setpoint, cycling through 40 values that map to 40 distinct
  thrust units through the profile's ``thrust_units(fraction * max_thrust)``; at the end
  it disarms them.

What is measured, per K:

1. cflib connect time to the simulated Crazyflie, cold (an empty --cache_dir) and with the
   TOC cache (a second bridge run on the same dir): the bridge summary's ``connects``
   (the slowest drone of each round; all K connect at once). The cold run connects, runs
   0.3 s unarmed and is ended (SIGTERM) once its summary is written; its K Crazyflies are
   in the same firmware process as the flight's, closed before the second bridge starts;
2. the cost of one ``send_setpoint`` call at 100 Hz, p50 and p99 (the summary's
   ``send_cost_p50_s`` / ``send_cost_p99_s``; the worst drone of each round);
3. command latency ground -> simulated motor through the bridge: the ground's send of a
   SET_ATTITUDE_TARGET -> the first arrival at the firmware of its thrust units, p50 /
   p99 / max over every drone's setpoints from 1.5 s on (0-10 ms of it is the bridge's
   100 Hz sampling; a setpoint replaced by the next before the bridge sent it counts as
   not delivered, and the fraction delivered is printed), and, from the bridge summary,
   the part from the bridge's read of the setpoint at its tick to the cflib send
   (``command_latency_p50_s`` / ``_p99_s``: the hand-over to the drone's sender thread);
4. the bridge loop's tick lateness p99 (summary ``lateness_p99_s``) against the baseline,
   in the same conditions: a bare Python loop on absolute deadlines at 100 Hz
   (bench_link._BARE) beside the same firmware process; the ratio is bridge p99 / bare
   p99 within each round.

A second reference: the same stand-in ground sending the same bytes (poses, arming,
setpoints) straight to a process that only timestamps them (K UDP sockets, the firmware's
1 kHz wake-up loop, no cflib, no bridge): ground send -> arrival, p50 / p99 / max, the
floor of what loopback UDP and a Python receiver cost.

How (benchmarks/repeat.py): one untimed warm-up of each (1 s runs), then ``--repeats``
rounds (3 by default), each running, per K, (bridge cold + cached, bare loop, direct
echo); ratios are taken within each round. Every figure is printed as median (min-max)
over the rounds. The bridge runs under SCHED_FIFO when the OS grants it (the scenario's
hardware.realtime_priority, as on the lab's machines); the bare loop, the firmware and the
ground at ordinary priority. Every process started here is ended by its pid on exit.

The default run (5 s runs, K = 1, 2, 3, 3 rounds) takes about 5 minutes: per K a round
costs about 3 x duration + 14 s (three runs, plus process start-ups: drake and cflib
imports, connects, the bridge's closing of its links), the warm-up about 50 s.

    python benchmarks/bench_crazyflie.py [--duration 5] [--drones 1 2 3] [--repeats N]
                                         [--json out.json]
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, os.pardir, "tests"))
sys.path.insert(0, HERE)

from bench_link import _BARE  # noqa: E402  (the same bare loop as the ground-loop benchmark)
from link_helpers import ENV, link_text  # noqa: E402
from repeat import (add_repeats, column, interleave, machine, machine_line,  # noqa: E402
                    ratio, stats, summary)

SCENARIO = "three_crazyflie_triangle"
PROFILE = "crazyflie21_upgrade"
WARMUP_S = 1.0        # the warm-up runs (thrown away), s
RATE_HZ = 100.0
ARM_S = 1.0           # the ground repeats ARM every 0.1 s this long
MEASURE_FROM_S = 1.5  # setpoints sent from here on are measured
MATCH_S = 0.15        # a setpoint's units must reach the firmware within this (the cycle: 0.4 s)
# 40 thrust fractions, one per setpoint in turn: 40 distinct thrust units.
FRACTIONS = [round(0.30 + 0.01 * i, 2) for i in range(40)]
# Longest any helper process may live, s beyond the run (its own guard).
GUARD_S = 90.0

# Simulated Crazyflies on the given ports: every commander setpoint's arrival (monotonic s)
# and the units applied. Ports come in groups (lists); SIGUSR1 closes the first group (the
# cold connect's, so the measured flight gets this process without a bridge start-up of
# its own), SIGTERM writes the logs and ends it.
_FIRMWARE = r"""
import json, select, signal, sys, time
from qpdrake.hwsim.crazyflie_firmware import CrazyflieFirmware
from qpdrake.model.crazyflie import load_crazyflie_profile
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
groups, out, limit = json.loads(sys.argv[1]), sys.argv[2], float(sys.argv[3])
quad = load_scenario(DEFAULT_SCENARIO_FILE, "three_crazyflie_triangle").system.build().quads[0]
profile = load_crazyflie_profile("crazyflie21_upgrade")
made = [[CrazyflieFirmware(i, quad, profile, ("127.0.0.1", p), lambda: (0.0, 0.0, 0.0, 0.0))
         for i, p in enumerate(ports)] for ports in groups]
logs = [[[] for _ in g] for g in made]
live = [(fw, log) for g, lg in zip(made, logs) for fw, log in zip(g, lg)]
socks = [fw.sock for fw, _ in live]
stop, drop = [], []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
signal.signal(signal.SIGUSR1, lambda *a: drop.append(1))
def take(now, t):
    for fw, log in live:
        for data, addr in fw.receive():
            n = fw.counts["setpoints"]
            fw.handle(data, addr, now, t)
            if fw.counts["setpoints"] != n:
                log.append((now, fw.units))
print("ready", flush=True)
start = time.monotonic(); k = 0
while not stop and time.monotonic() - start < limit:
    if drop and made[0]:
        for fw in made[0]:
            fw.close()
        live = [(fw, log) for fw, log in live if fw not in made[0]]
        socks = [fw.sock for fw, _ in live]
        made[0] = []
    k += 1
    deadline = start + k * 0.001
    while True:                      # wake on an arrival, else at the 1 ms tick
        wait = deadline - time.monotonic()
        if wait <= 0 or not select.select(socks, [], [], wait)[0]:
            break
        now = time.monotonic()
        take(now, now - start)
    now = time.monotonic()
    take(now, now - start)
    for fw, _ in live:
        fw.stream(now, now - start)
json.dump(dict(setpoints=logs[-1], firmware=[fw.summary() for fw in made[-1]]), open(out, "w"))
"""

# K UDP sockets that only timestamp what arrives (the same wake-up loop as _FIRMWARE);
# at the end the SET_ATTITUDE_TARGETs' time_boot_ms, per socket.
_ECHO = r"""
import json, select, signal, socket, sys, time
ports, out, limit = json.loads(sys.argv[1]), sys.argv[2], float(sys.argv[3])
socks = []
for p in ports:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", p)); s.setblocking(False); socks.append(s)
got = [[] for _ in socks]
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
def take(now):
    for i, s in enumerate(socks):
        while True:
            try:
                got[i].append((now, s.recv(2048)))
            except OSError:
                break
print("ready", flush=True)
start = time.monotonic(); k = 0
while not stop and time.monotonic() - start < limit:
    k += 1
    deadline = start + k * 0.001
    while True:
        wait = deadline - time.monotonic()
        if wait <= 0 or not select.select(socks, [], [], wait)[0]:
            break
        take(time.monotonic())
    take(time.monotonic())
from qpdrake.link.mavwire import mavlink
out_log = []
for frames in got:
    mav = mavlink.MAVLink(None); mav.robust_parsing = True
    rows = []
    for t, data in frames:
        for m in mav.parse_buffer(data) or []:
            if m.get_type() == "SET_ATTITUDE_TARGET":
                rows.append((t, m.time_boot_ms))
    out_log.append(rows)
json.dump(dict(setpoints=out_log, datagrams=[len(f) for f in got]), open(out, "w"))
"""

# Every process this benchmark started, ended by its own pid on the way out.
_PROCS = []


def _spawn(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL):
    p = subprocess.Popen(args, stdout=stdout, stderr=stderr, text=True, env=ENV)
    _PROCS.append(p)
    return p


def _start(code, *args):
    """A helper process (_FIRMWARE, _ECHO), once it says it is ready."""
    p = _spawn([sys.executable, "-c", code, *args])
    line = p.stdout.readline().strip()
    if line != "ready":
        _end(p)
        raise RuntimeError(f"helper did not start: {line!r}")
    return p


def _end(p, timeout=15.0):
    """Ask ``p`` to stop (SIGTERM: the helpers write their logs), kill it if it does not."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)
    if p in _PROCS:
        _PROCS.remove(p)
    if p.stdout:
        p.stdout.close()


def _kill(p):
    """Kill ``p`` by its pid if it still runs (an error's way out: an armed bridge asked to
    stop would descend for seconds first)."""
    if p.poll() is None:
        p.kill()
        p.wait(timeout=5)
    if p in _PROCS:
        _PROCS.remove(p)


def _reap():
    """Kill whatever is still running of ours (an exception, Ctrl-C, SIGTERM)."""
    for p in list(_PROCS):
        _kill(p)


class Setup:
    """One run's scenario: fresh ports and key (link_text), what the ground needs of it."""

    def __init__(self, folder, duration):
        os.makedirs(folder, exist_ok=True)
        from qpdrake.link.mavwire import load_key, parse_address
        from qpdrake.model.crazyflie import load_crazyflie_profile
        from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
        from urllib.parse import urlsplit
        self.text = link_text(folder, duration, n=3, crazyflie=True)
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, SCENARIO, self.text)
        hw = scenario.hardware
        assert hw.forward_poses and hw.signing
        self.links = hw.drone_links(3)                       # [(address, system id)]
        self.ground = parse_address(hw.ground_address, "")
        self.key = load_key(hw.key_file)
        self.crtp = [urlsplit(d.uri(i)).port for i, d in enumerate(hw.drones)]
        self.priority = hw.realtime_priority
        max_thrust = scenario.system.build().quads[0].max_thrust
        profile = load_crazyflie_profile(PROFILE)
        # The units the bridge sends for each fraction (as the wire's float32 carries it).
        self.units = [profile.thrust_units(float(np.float32(f)) * max_thrust) for f in FRACTIONS]
        assert len(set(self.units)) == len(FRACTIONS), self.units


def _bridge(setup, k, folder, name, cache, duration):
    """`qpdrake crazyflie-bridge` for drones 0..k-1, once it has connected (its "ready")."""
    log = open(os.path.join(folder, f"{name}.log"), "w")
    drones = [a for i in range(k) for a in ("--drone", str(i))]
    p = _spawn([sys.executable, "-u", "-m", "qpdrake.cli", "crazyflie-bridge",
                "--scenario_name", SCENARIO, "--scenario_text", setup.text, *drones,
                "--cache_dir", cache, "--output_dir", os.path.join(folder, name),
                "--duration", str(duration)], stderr=log)
    while True:
        line = p.stdout.readline()
        if not line or "ready" in line:
            break
    log.flush()
    if not line:
        p.wait(timeout=30)
        log.close()
        raise RuntimeError(f"crazyflie-bridge did not start (exit {p.returncode}): "
                           f"{open(log.name).read()[-2000:]}")
    return p, log


def _summary(folder, name, bridge=None):
    """crazyflie_bridge.json of run ``name``; with ``bridge`` (its process) as soon as it is
    written whole (the bridge writes it before closing its links)."""
    path = os.path.join(folder, name, "crazyflie_bridge.json")
    end = time.monotonic() + 30
    while bridge is not None and time.monotonic() < end:
        try:
            with open(path) as f:
                return json.load(f)
        except (OSError, ValueError):
            if bridge.poll() is not None:
                break
            time.sleep(0.02)
    with open(path) as f:
        return json.load(f)


def fly_ground(setup, k, duration, seed, bridge=None):
    """The stand-in ground: poses and setpoints at 100 Hz to drones 0..k-1, arming them in
    the first ARM_S; then (with ``bridge``) disarm until the bridge process has exited.
    Returns per drone [(send time monotonic s, time_boot_ms, expected units)]."""
    from qpdrake.link import messages as msgs
    from qpdrake.link.mavwire import MavEndpoint
    links = setup.links[:k]
    ground = MavEndpoint(setup.ground, {a: {s} for a, s in links}, system_id=255,
                         component_id=190, key=setup.key)
    rng = np.random.default_rng(seed)
    R = np.eye(3)
    sent = [[] for _ in links]
    try:
        start = time.monotonic()
        j = 0
        while True:
            j += 1
            deadline = start + j / RATE_HZ + rng.uniform(0, 0.009)
            now = time.monotonic()
            if deadline > now:
                time.sleep(deadline - now)
            now = time.monotonic()
            t = now - start
            if t >= duration:
                break
            c = j % len(FRACTIONS)
            for i, (addr, sid) in enumerate(links):
                ground.send(msgs.pose(int(now * 1e6), (0.6 * i, 0.0, 0.0), R), addr)
                if t < ARM_S and j % 10 == 1:
                    ground.send(msgs.arm_command(sid, True), addr)
                sp = msgs.setpoint(sid, 0.0, 0.0, 0.0, FRACTIONS[c], time_boot_ms=j * 10)
                sent[i].append((time.monotonic(), j * 10, setup.units[c]))
                ground.send(sp, addr)
            ground.poll()
        if bridge is not None:            # disarm (not forced: no e-stop latch) until it exits
            end = time.monotonic() + 30
            while bridge.poll() is None and time.monotonic() < end:
                for addr, sid in links:
                    ground.send(msgs.arm_command(sid, False), addr)
                ground.poll()
                time.sleep(0.05)
    finally:
        ground.close()
    start_at = sent[0][0][0] if sent[0] else 0.0
    return [[s for s in rows if MEASURE_FROM_S <= s[0] - start_at <= duration - 0.3]
            for rows in sent]


def _latencies(sent, arrivals, key):
    """Ground send -> first arrival of the same ``key`` (units, time_boot_ms) within MATCH_S,
    s; and how many setpoints never arrived so."""
    lat, missing = [], 0
    for rows, log in zip(sent, arrivals):
        times = np.array([a for a, _ in log])
        keys = np.array([u for _, u in log])
        for t_sent, stamp, units in rows:
            want = units if key == "units" else stamp
            hit = np.nonzero((times >= t_sent) & (times < t_sent + MATCH_S) & (keys == want))[0]
            if hit.size:
                lat.append(times[hit[0]] - t_sent)
            else:
                missing += 1
    return np.array(lat), missing


def _pcts_ms(lat):
    if not lat.size:
        return [float("nan")] * 3
    return [1e3 * float(np.percentile(lat, 50)), 1e3 * float(np.percentile(lat, 99)),
            1e3 * float(lat.max())]


def _ms(seconds):
    """s -> ms; None (nothing sent: a warm-up) -> NaN."""
    return float("nan") if seconds is None else 1e3 * seconds


def bridge_run(k, duration):
    """Cold (empty cache dir: connect only) then cached (same dir: the measured flight)."""
    with tempfile.TemporaryDirectory() as folder:
        cache = os.path.join(folder, "cflib_cache")
        procs = []
        try:
            # One firmware process: K Crazyflies for the cold connect, K for the flight.
            cold = Setup(os.path.join(folder, "setup_cold"), duration)
            warm = Setup(os.path.join(folder, "setup_cached"), duration)
            fw_out = os.path.join(folder, "fw.json")
            fw = _start(_FIRMWARE, json.dumps([cold.crtp[:k], warm.crtp[:k]]), fw_out,
                        str(duration + GUARD_S))
            procs.append(fw)
            # Cold: an empty cache dir; the bridge connects, runs 0.3 s unarmed and exits.
            br, log = _bridge(cold, k, folder, "cold", cache, 0.3)
            procs.append(br)
            first = _summary(folder, "cold", br)
            _end(br)               # its summary is written: skip its 1 s a drone of closing
            log.close()
            fw.send_signal(signal.SIGUSR1)          # those K Crazyflies are gone
            # Cached: the same cache dir, the other K Crazyflies; the ground flies them.
            br, log = _bridge(warm, k, folder, "cached", cache, duration + 0.5)
            procs.append(br)
            sent = fly_ground(warm, k, duration, seed=k, bridge=br)
            br.wait(timeout=30)
            log.close()
            _end(fw)
            second = _summary(folder, "cached")
            fw_log = json.load(open(fw_out))
        finally:
            for p in procs:
                _kill(p)          # on the normal path every one has ended already
    lat, missing = _latencies(sent, fw_log["setpoints"], "units")
    d1, d2 = first["drones"], second["drones"]
    assert all(d["connects"][0]["toc_cache"] == "cold" for d in d1), d1
    assert all(d["connects"][0]["toc_cache"] == "cached" for d in d2), d2
    armed = sum(any("armed" == e[2] for e in f["events"]) for f in fw_log["firmware"])
    return dict(
        drones=k,
        connect_cold_s=[d["connects"][0]["s"] for d in d1],
        connect_cached_s=[d["connects"][0]["s"] for d in d2],
        send_cost_p50_ms=[_ms(d["send_cost_p50_s"]) for d in d2],
        send_cost_p99_ms=[_ms(d["send_cost_p99_s"]) for d in d2],
        send_rate_hz=[d["send_rate_hz"] or float("nan") for d in d2],
        bridge_internal_p50_ms=[_ms(d["command_latency_p50_s"]) for d in d2],
        bridge_internal_p99_ms=[_ms(d["command_latency_p99_s"]) for d in d2],
        latency_ms=_pcts_ms(lat), delivered=int(lat.size), sent=int(lat.size + missing),
        firmware_armed=int(armed), cflib_errors=sum(d["cflib_errors"] for d in d2),
        bridge_lateness_p99_ms=1e3 * second["lateness_p99_s"],
        bridge_lateness_max_ms=1e3 * second["max_lateness_s"],
        ticks=second["ticks"], misses=second["deadline_misses"],
        realtime_scheduling=second.get("realtime_scheduling"))


def bare_run(k, duration):
    """Bare-loop lateness at 100 Hz beside the same (idle) firmware process, ms."""
    with tempfile.TemporaryDirectory() as folder:
        setup = Setup(folder, duration)
        fw = _start(_FIRMWARE, json.dumps([setup.crtp[:k]]), os.path.join(folder, "fw.json"),
                    str(duration + GUARD_S))
        try:
            bare = _spawn([sys.executable, "-c", _BARE, str(RATE_HZ), str(duration)])
            out, _ = bare.communicate(timeout=duration + 60)
            _PROCS.remove(bare)
        finally:
            _end(fw)
    p99, worst, misses, ticks = out.split()
    return dict(bare_lateness_p99_ms=1e3 * float(p99), bare_lateness_max_ms=1e3 * float(worst),
                bare_misses=int(misses), bare_ticks=int(ticks))


def echo_run(k, duration):
    """The same ground, the same bytes, straight to a process that timestamps them."""
    with tempfile.TemporaryDirectory() as folder:
        setup = Setup(folder, duration)
        ports = [a[1] for a, _ in setup.links[:k]]
        out = os.path.join(folder, "echo.json")
        echo = _start(_ECHO, json.dumps(ports), out, str(duration + GUARD_S))
        try:
            sent = fly_ground(setup, k, duration, seed=100 + k)
        finally:
            _end(echo)
        got = json.load(open(out))
    lat, missing = _latencies(sent, got["setpoints"], "stamp")
    return dict(echo_latency_ms=_pcts_ms(lat), echo_delivered=int(lat.size),
                echo_sent=int(lat.size + missing))


def _on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="s per run (default 5)")
    ap.add_argument("--drones", type=int, nargs="+", default=[1, 2, 3],
                    choices=[1, 2, 3], help="K drones in one bridge (default 1 2 3)")
    add_repeats(ap, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.duration < MEASURE_FROM_S + 1.0:
        ap.error(f"--duration must be at least {MEASURE_FROM_S + 1.0:g} s")
    signal.signal(signal.SIGTERM, _on_sigterm)
    info = machine()
    print(machine_line(info))
    print(f"{args.duration:g} s runs; {args.repeats} interleaved rounds of (bridge cold + "
          f"cached, bare loop, direct echo) per K after a {WARMUP_S:g} s warm-up of each; "
          "median (min-max) over the rounds", flush=True)
    began = time.monotonic()
    try:
        measurements, warmups = {}, {}
        for k in args.drones:
            for name, run in (("bridge", bridge_run), ("bare", bare_run), ("echo", echo_run)):
                measurements[(name, k)] = lambda k=k, run=run: run(k, args.duration)
                warmups[(name, k)] = lambda k=k, run=run: run(k, WARMUP_S)
        samples = interleave(measurements, args.repeats, warmups)
    finally:
        _reap()
    rows = []
    for k in args.drones:
        runs, bares, echoes = (samples[(n, k)] for n in ("bridge", "bare", "echo"))
        bridge = column(samples, ("bridge", k), "bridge_lateness_p99_ms")
        bare_p99 = column(samples, ("bare", k), "bare_lateness_p99_ms")
        lateness = ratio(bridge, np.maximum(bare_p99, 1e-6))
        worst = lambda key: [max(r[key]) for r in runs]          # noqa: E731
        cold, cached = worst("connect_cold_s"), worst("connect_cached_s")
        lat = [summary([r["latency_ms"][i] for r in runs], ".1f") for i in range(3)]
        echo = [summary([e["echo_latency_ms"][i] for e in echoes], ".2f") for i in range(3)]
        delivered = [r["delivered"] / max(r["sent"], 1) for r in runs]
        rows.append(dict(drones=k, runs=runs, bare=bares, echo=echoes,
                         connect_cold_s=stats(cold), connect_cached_s=stats(cached),
                         lateness_ratio=stats(lateness)))
        print(f"{k} drone{'s' if k > 1 else ''}:")
        print(f"  cflib connect (slowest drone): cold {summary(1e3 * np.array(cold), '.1f')} ms, "
              f"TOC cached {summary(1e3 * np.array(cached), '.1f')} ms; per round cached / cold "
              f"{summary(ratio(cached, cold))}")
        print(f"  send_setpoint cost (worst drone): p50 "
              f"{summary(worst('send_cost_p50_ms'), '.3f')} ms, p99 "
              f"{summary(worst('send_cost_p99_ms'), '.3f')} ms; send rate (slowest) "
              f"{summary([min(r['send_rate_hz']) for r in runs], '.1f')} Hz")
        print(f"  ground -> firmware motor latency: p50 {lat[0]}, p99 {lat[1]}, max {lat[2]} "
              f"ms; delivered {summary(delivered, '.3f')} of setpoints; of it the bridge's read "
              f"at its tick -> cflib send (worst drone) p50 "
              f"{summary(worst('bridge_internal_p50_ms'), '.1f')}, p99 "
              f"{summary(worst('bridge_internal_p99_ms'), '.1f')} ms")
        print(f"  direct (same ground, same bytes, no bridge): p50 {echo[0]}, p99 {echo[1]}, "
              f"max {echo[2]} ms; delivered "
              f"{summary([e['echo_delivered'] / max(e['echo_sent'], 1) for e in echoes], '.3f')}")
        print(f"  tick lateness p99: bridge {summary(bridge)} ms (max "
              f"{summary([r['bridge_lateness_max_ms'] for r in runs])}) vs bare loop "
              f"{summary(bare_p99)} ms (max {summary([b['bare_lateness_max_ms'] for b in bares])})"
              f", per round {summary(lateness)}; missed "
              f"{summary([r['misses'] for r in runs], '.0f')} of "
              f"{summary([r['ticks'] for r in runs], '.0f')} ticks; firmware armed "
              f"{min(r['firmware_armed'] for r in runs)}/{k} in every round; realtime "
              f"scheduling {sorted({str(r['realtime_scheduling']) for r in runs})}", flush=True)
    print(f"total {time.monotonic() - began:.0f} s")
    result = dict(machine=info, duration_s=args.duration, repeats=args.repeats, rows=rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
