"""The ground loop on the real wire: latency and missed deadlines, with hwsim beside it.

For each ground rate (100 Hz and 500 Hz by default) it flies two_quad_rod for
``--duration`` s (60 by default) against ``qpdrake hwsim`` in another process, on
loopback, and reports from the ground's own accounting:

- command latency: pose frame arrival -> the setpoint computed from it sent (p50, p99, max);
- ticks, missed deadlines (a tick more than one period late) and tick lateness (p99, max).

Baseline, measured in the same run and the same conditions (hwsim flying beside
it, fed by a stand-in ground sending the same hover setpoints): a bare Python loop
sleeping to absolute deadlines at the same rate. The ratio (ground p99 lateness /
bare-loop p99 lateness) says how much Drake and the controllers add to what this
machine's scheduler does anyway.

    python benchmarks/bench_link.py [--duration 60] [--rates 100 500] [--json out.json]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, os.pardir, "tests"))

from link_helpers import ENV, fly, link_text  # noqa: E402


def ground_run(rate, duration, folder):
    offset = min(0.002, 0.5 / rate)
    text = link_text(folder, duration, top=f"command_rate_hz: {rate}, compute_delay_s: {offset}")
    flight = fly(folder, "two_quad_rod", text, timeout=duration + 120)
    link = flight.metrics["link"]
    return dict(crashed=flight.metrics["crashed"] or flight.hwsim["crashed"],
                latency_ms=[1e3 * link[k] for k in ("latency_p50_s", "latency_p99_s",
                                                     "latency_max_s")],
                ticks=link["ticks"], misses=link["deadline_misses"],
                lateness_p99_ms=1e3 * link["lateness_p99_s"],
                lateness_max_ms=1e3 * link["max_lateness_s"],
                hwsim_lateness_p99_ms=1e3 * flight.hwsim["lateness_p99_s"])


_BARE = r"""
import sys, time, numpy as np
rate, duration = float(sys.argv[1]), float(sys.argv[2])
dt = 1.0 / rate
start = time.monotonic(); late = []
for k in range(1, int(duration * rate) + 1):
    deadline = start + k * dt
    now = time.monotonic()
    if deadline > now:
        time.sleep(deadline - now)
    late.append(time.monotonic() - deadline)
late = np.array(late)
print(np.percentile(late, 99), late.max(), int((late > dt).sum()), len(late))
"""


def bare_run(rate, duration, folder):
    """The bare loop, with hwsim flying beside it (driven by a hover-setpoint stand-in)."""
    from qpdrake.link import messages as msgs
    from qpdrake.link.mavwire import MavEndpoint, load_key, parse_address
    from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
    text = link_text(folder, duration)
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod", text)
    hw = scenario.hardware
    sim = subprocess.Popen([sys.executable, "-u", "-m", "qpdrake.cli", "hwsim",
                            "--scenario_name", "two_quad_rod", "--scenario_text", text,
                            "--duration", str(duration + 5)], stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, env=ENV)
    ground = MavEndpoint(parse_address(hw.ground_address, ""), {}, system_id=255,
                         key=load_key(hw.key_file))
    try:
        sim.stdout.readline()
        links = hw.drone_links(2)
        from qpdrake.model.hover import hover_equilibrium
        params = scenario.system.build()
        frac = hover_equilibrium(params).thrusts / np.array([q.max_thrust for q in params.quads])
        for addr, sid in links:
            ground.send(msgs.arm_command(sid, True), addr)
        bare = subprocess.Popen([sys.executable, "-c", _BARE, str(rate), str(duration)],
                                stdout=subprocess.PIPE, text=True, env=ENV)
        while bare.poll() is None:          # keep hwsim flying (hover setpoints at 100 Hz)
            for i, (addr, sid) in enumerate(links):
                ground.send(msgs.setpoint(sid, 0, 0, 0, frac[i], int(time.monotonic() * 1e3)),
                            addr)
            ground.poll()
            time.sleep(0.01)
        p99, worst, misses, ticks = bare.stdout.read().split()
    finally:
        ground.close()
        sim.terminate()
        sim.wait(timeout=10)
    return dict(lateness_p99_ms=1e3 * float(p99), lateness_max_ms=1e3 * float(worst),
                misses=int(misses), ticks=int(ticks))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}")
    results = {}
    for rate in args.rates:
        with tempfile.TemporaryDirectory() as d1, tempfile.TemporaryDirectory() as d2:
            print(f"\n{rate:g} Hz: flying {args.duration:g} s against hwsim ...", flush=True)
            g = ground_run(rate, args.duration, d1)
            print(f"{rate:g} Hz: bare loop beside hwsim ...", flush=True)
            b = bare_run(rate, args.duration, d2)
        results[rate] = dict(ground=g, bare=b)
        ratio = g["lateness_p99_ms"] / max(b["lateness_p99_ms"], 1e-6)
        print(f"  ground: {'CRASHED, ' if g['crashed'] else ''}latency p50/p99/max "
              f"{g['latency_ms'][0]:.2f} / {g['latency_ms'][1]:.2f} / {g['latency_ms'][2]:.2f} ms; "
              f"{g['misses']} missed of {g['ticks']} ticks; lateness p99 "
              f"{g['lateness_p99_ms']:.3f} ms, max {g['lateness_max_ms']:.2f} ms "
              f"(hwsim's own p99 {g['hwsim_lateness_p99_ms']:.2f} ms)")
        print(f"  bare loop: {b['misses']} missed of {b['ticks']}; lateness p99 "
              f"{b['lateness_p99_ms']:.3f} ms, max {b['lateness_max_ms']:.2f} ms")
        print(f"  ratio ground / bare, p99 lateness: {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
