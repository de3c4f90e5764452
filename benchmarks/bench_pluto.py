"""The PlutoX bridge under load: stick rate, setpoint-to-stick latency, tick lateness.

For K drones (1, 2, 4, 8 by default) in one `pluto-bridge` process it runs, each in
its own process, on loopback:

- K simulated PlutoX firmwares (``pluto_firmware.PlutoFirmware``, polled at 1 kHz), which
  record every stick frame with its arrival time;
- the K bridges (``pluto_bridge.run``, the code `qpdrake pluto-bridge` runs);
- a stand-in ground station here: it arms every drone and sends setpoints at 100 Hz,
  switching the thrust between two values every 0.2 s.

What is measured, per K: the stick rate each firmware received (target >= 45 Hz),
setpoint-to-stick latency (the ground's send of a thrust change -> the first stick
frame carrying it, p50 / p99 / max; the bridge samples at 50 Hz, so 0-20 ms of it is
the sampling), and the bridge loop's tick lateness p99. Baseline, in the same
conditions: a bare Python loop on absolute deadlines at the bridge's rate, beside the
same firmware process; the ratio is bridge p99 lateness / bare p99 lateness.

How (benchmarks/repeat.py): one untimed warm-up of each (a 3 s run), then ``--repeats``
rounds (5 by default), each running, per K, the (bridge run, bare loop) pair; the ratio is
taken within each round. Every figure is printed as median (min-max) over the rounds (the
stick rate as the slowest drone's of each round).

The default run (5 s runs, K = 1, 2, 4, 8, 5 rounds) takes about 7 minutes: each
(bridge run, bare loop) pair costs about 2 x duration + 7 s (process start-up, the
firmware's and bridges' tails), plus about 1 minute of warm-up. The bridges' own log
lines (armed, landing, disarmed) go to stderr as they run.

    python benchmarks/bench_pluto.py [--duration 5] [--drones 1 2 4 8] [--repeats N]
                                     [--json out.json]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, os.pardir, "tests"))
sys.path.insert(0, HERE)

from bench_link import _BARE  # noqa: E402  (the same bare loop as the ground-loop benchmark)
from link_helpers import ENV, free_tcp_ports, free_udp_ports  # noqa: E402
from repeat import (add_repeats, column, interleave, machine, machine_line,  # noqa: E402
                    ratio, stats, summary)

WARMUP_S = 3.0

_FIRMWARE = r"""
import json, sys, time
from qpdrake.bridges.pluto_profile import PlutoProfile
from qpdrake.hwsim.pluto_firmware import PlutoFirmware
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
ports, duration, out = json.loads(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
quad = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod").system.build().quads[0]
fws = [PlutoFirmware(i, quad, PlutoProfile(), ("127.0.0.1", p), lambda: (0.0, 0.0, 0.0, 0.0))
       for i, p in enumerate(ports)]
log = [[] for _ in fws]
last = [None] * len(fws)
print("ready", flush=True)
start = time.monotonic(); k = 0
while time.monotonic() - start < duration:
    k += 1
    deadline = start + k * 0.001
    now = time.monotonic()
    if deadline > now:
        time.sleep(deadline - now)
    now = time.monotonic()
    for i, fw in enumerate(fws):
        n = fw.counts["rc_frames"]
        fw.poll(now, 0.0)
        if fw.counts["rc_frames"] != n:
            log[i].append((now, fw.rc[2]))
json.dump(dict(frames=log), open(out, "w"))
"""

_BRIDGES = r"""
import json, sys
from qpdrake.bridges.pluto_bridge import PlutoBridge, run
from qpdrake.bridges.pluto_profile import PlutoProfile
spec = json.loads(sys.argv[1])
key = bytes.fromhex(spec["key"])
bridges = [PlutoBridge(i, PlutoProfile(), ("127.0.0.1", u), i + 1, ("127.0.0.1", spec["ground"]),
                       key, ("127.0.0.1", t)) for i, (u, t) in enumerate(spec["drones"])]
print("ready", flush=True)
s = run(bridges, spec["duration"])
json.dump(s, open(spec["out"], "w"))
"""

def _start(code, *args):
    p = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                         text=True, env=ENV)
    assert p.stdout.readline().strip() == "ready"
    return p


def measure(k, duration, folder):
    from qpdrake.link import messages as msgs
    from qpdrake.link.mavwire import MavEndpoint
    from qpdrake.bridges.pluto_profile import PlutoProfile
    tcp = free_tcp_ports(k)
    udp = free_udp_ports(k + 1)
    key = os.urandom(32)
    fw_out, br_out = os.path.join(folder, f"fw{k}.json"), os.path.join(folder, f"br{k}.json")
    fw = _start(_FIRMWARE, json.dumps(tcp), str(duration + 3), fw_out)
    ground_addr = ("127.0.0.1", udp[0])
    ground = MavEndpoint(ground_addr, {("127.0.0.1", u): {i + 1} for i, u in enumerate(udp[1:])},
                         system_id=255, component_id=190, key=key)
    br = _start(_BRIDGES, json.dumps(dict(key=key.hex(), ground=udp[0], duration=duration + 2,
                                          out=br_out, drones=list(zip(udp[1:], tcp)))))
    profile = PlutoProfile()
    rng = np.random.default_rng(k)
    values = (0.55, 0.65)
    changes = []            # (monotonic send time, expected throttle us)
    start = time.monotonic()
    j, level = 0, None
    while time.monotonic() - start < duration:
        j += 1
        # A random phase against the bridge's 50 Hz ticks, so the latency shows its spread.
        deadline = start + j * 0.01 + rng.uniform(0, 0.009)
        now = time.monotonic()
        if deadline > now:
            time.sleep(deadline - now)
        now = time.monotonic()
        t = now - start
        if t < 0.5:
            if j % 10 == 1:
                for i in range(k):
                    ground.send(msgs.arm_command(i + 1, True), ("127.0.0.1", udp[1 + i]))
            thrust = values[0]
        else:
            thrust = values[int(t / 0.2) % 2]
        if thrust != level and t > 1.0:
            changes.append((now, profile.throttle_us(thrust)))
        level = thrust
        for i in range(k):
            ground.send(msgs.setpoint(i + 1, 0.0, 0.0, 0.0, thrust, time_boot_ms=j * 10),
                        ("127.0.0.1", udp[1 + i]))
        ground.poll()
    br.wait(timeout=30)
    fw.wait(timeout=30)
    ground.close()
    frames = json.load(open(fw_out))["frames"]
    bridge = json.load(open(br_out))
    lat = []
    for log in frames:
        times = np.array([a for a, _ in log])
        throttle = np.array([u for _, u in log])
        for sent, u in changes[:-1]:
            hit = np.nonzero((times >= sent) & (throttle == u))[0]
            if hit.size:
                lat.append(times[hit[0]] - sent)
    steady = [np.array([a for a, _ in log]) for log in frames]
    rates = [float(np.sum((t > start + 1) & (t < start + duration)) / (duration - 1))
             for t in steady]
    return dict(drones=k, stick_rate_hz=rates,
                latency_ms=[1e3 * float(np.percentile(lat, q)) for q in (50, 99)] +
                [1e3 * float(np.max(lat))],
                ticks=bridge["ticks"], misses=bridge["deadline_misses"]), bridge


def bare(duration, k, folder):
    """Bare-loop p99 lateness at 50 Hz beside the same firmware process, s."""
    fw = _start(_FIRMWARE, json.dumps(free_tcp_ports(k)), str(duration + 1),
                os.path.join(folder, "bare.json"))
    out = subprocess.run([sys.executable, "-c", _BARE, "50", str(duration)],
                         capture_output=True, text=True, env=ENV, check=True).stdout
    fw.wait(timeout=30)
    return float(out.split()[0])          # p99, s (then max, misses, ticks)


def bridge_run(k, duration):
    """One bridge run of K drones in a fresh folder: measure()'s row plus the bridge's p99."""
    with tempfile.TemporaryDirectory() as folder:
        row, bridge = measure(k, duration, folder)
    row["bridge_lateness_p99_ms"] = 1e3 * bridge["lateness_p99_s"]
    return row


def bare_run(k, duration):
    with tempfile.TemporaryDirectory() as folder:
        return dict(bare_lateness_p99_ms=1e3 * bare(duration, k, folder))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="s per run (default 5)")
    ap.add_argument("--drones", type=int, nargs="+", default=[1, 2, 4, 8])
    add_repeats(ap)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    info = machine()
    print(machine_line(info))
    print(f"{args.duration:g} s runs; {args.repeats} interleaved rounds of (bridge run, bare "
          f"loop) per K after a {WARMUP_S:g} s warm-up of each; median (min-max) over the "
          "rounds", flush=True)
    measurements, warmups = {}, {}
    for k in args.drones:
        measurements[("bridge", k)] = lambda k=k: bridge_run(k, args.duration)
        measurements[("bare", k)] = lambda k=k: bare_run(k, args.duration)
        warmups[("bridge", k)] = lambda k=k: bridge_run(k, WARMUP_S)
        warmups[("bare", k)] = lambda k=k: bare_run(k, WARMUP_S)
    samples = interleave(measurements, args.repeats, warmups)
    rows = []
    for k in args.drones:
        runs = samples[("bridge", k)]
        bridge = column(samples, ("bridge", k), "bridge_lateness_p99_ms")
        bare_p99 = column(samples, ("bare", k), "bare_lateness_p99_ms")
        lateness = ratio(bridge, np.maximum(bare_p99, 1e-6))
        slowest = [min(r["stick_rate_hz"]) for r in runs]
        fastest = [max(r["stick_rate_hz"]) for r in runs]
        latency = [summary([r["latency_ms"][i] for r in runs], ".1f") for i in range(3)]
        rows.append(dict(drones=k, runs=runs, bare_lateness_p99_ms=bare_p99.tolist(),
                         ratio=stats(lateness)))
        print(f"{k} drones: slowest drone's sticks {summary(slowest, '.1f')} Hz (fastest "
              f"{summary(fastest, '.1f')}); setpoint->stick p50 {latency[0]}, p99 "
              f"{latency[1]}, max {latency[2]} ms; bridge tick lateness p99 "
              f"{summary(bridge)} ms vs bare loop {summary(bare_p99)} ms, per round "
              f"{summary(lateness)}; missed {summary([r['misses'] for r in runs], '.0f')} of "
              f"{summary([r['ticks'] for r in runs], '.0f')} ticks", flush=True)
    result = dict(machine=info, duration_s=args.duration, repeats=args.repeats, rows=rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
