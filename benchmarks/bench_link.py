"""The ground loop on the real wire: latency and missed deadlines, with hwsim beside it.

What is measured, for each ground rate (100 Hz and 500 Hz by default): the candidate
flies two_quad_rod for ``--duration`` s against ``qpdrake hwsim`` in another process, on
loopback, and reports from the ground's own accounting:

- command latency: pose frame arrival -> the setpoint computed from it sent (p50, p99, max);
- ticks, missed deadlines (a tick more than one period late) and tick lateness (p99, max).

Baseline, in the same conditions (hwsim flying beside it, fed by a stand-in ground
sending the same hover setpoints): a bare Python loop sleeping to absolute deadlines at
the same rate. The ratio ground p99 lateness / bare-loop p99 lateness says how much Drake
and the controllers add to what this machine's scheduler does anyway.

How (benchmarks/repeat.py): one untimed warm-up of each (a 2 s flight, a 2 s bare loop:
kernels loaded, gains remembered), then ``--repeats`` rounds (5 by default), each running,
per rate, the (ground flight, bare loop) pair; the ratio is taken within each round. It
prints every figure as median (min-max) over the rounds, the ratio likewise. As in the
test suite (tests/link_helpers.fly), a flight in which the machine stalled a loop for
more than 50 ms is flown once more.

The default run (15 s flights, rates 100 and 500, 5 rounds) takes about 7 minutes: each
(flight, bare loop) pair costs about 2 x duration + 10 s (process start-up, arming), plus
about 30 s of warm-up.

    python benchmarks/bench_link.py [--duration 15] [--rates 100 500] [--repeats N]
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

from link_helpers import ENV, fly, link_text  # noqa: E402
from repeat import (add_repeats, column, interleave, machine, machine_line,  # noqa: E402
                    ratio, stats, summary)

WARMUP_S = 2.0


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


def _in_fresh_folder(run, rate, duration):
    with tempfile.TemporaryDirectory() as folder:
        return run(rate, duration, folder)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=15.0, help="s per flight (default 15)")
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    add_repeats(ap)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    info = machine()
    print(machine_line(info))
    print(f"{args.duration:g} s flights; {args.repeats} interleaved rounds of (ground flight, "
          f"bare loop) per rate after a {WARMUP_S:g} s warm-up of each; median (min-max) over "
          "the rounds", flush=True)
    measurements, warmups = {}, {}
    for rate in args.rates:
        for kind, run in (("ground", ground_run), ("bare", bare_run)):
            measurements[(kind, rate)] = lambda r=rate, f=run: _in_fresh_folder(
                f, r, args.duration)
            warmups[(kind, rate)] = lambda r=rate, f=run: _in_fresh_folder(f, r, WARMUP_S)
    samples = interleave(measurements, args.repeats, warmups)

    results = {}
    for rate in args.rates:
        g, b = ("ground", rate), ("bare", rate)

        def cell(key, field, spec=".2f", i=None):
            values = [r[field] if i is None else r[field][i] for r in samples[key]]
            return summary(values, spec)
        lateness = ratio(column(samples, g, "lateness_p99_ms"),
                         np.maximum(column(samples, b, "lateness_p99_ms"), 1e-6))
        crashed = sum(r["crashed"] for r in samples[g])
        print(f"\n{rate:g} Hz:")
        print(f"  ground: {f'CRASHED in {crashed} rounds, ' if crashed else ''}latency p50 "
              f"{cell(g, 'latency_ms', i=0)}, p99 {cell(g, 'latency_ms', i=1)}, max "
              f"{cell(g, 'latency_ms', i=2)} ms; missed {cell(g, 'misses', '.0f')} of "
              f"{cell(g, 'ticks', '.0f')} ticks; lateness p99 {cell(g, 'lateness_p99_ms', '.3f')}"
              f" ms, max {cell(g, 'lateness_max_ms')} ms (hwsim's own p99 "
              f"{cell(g, 'hwsim_lateness_p99_ms')} ms)")
        print(f"  bare loop: missed {cell(b, 'misses', '.0f')} of {cell(b, 'ticks', '.0f')}; "
              f"lateness p99 {cell(b, 'lateness_p99_ms', '.3f')} ms, max "
              f"{cell(b, 'lateness_max_ms')} ms")
        print(f"  per round, ground / bare p99 lateness: {summary(lateness)}")
        results[rate] = dict(ground=samples[g], bare=samples[b],
                             ground_over_bare_p99=stats(lateness))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(machine=info, duration_s=args.duration, repeats=args.repeats,
                           rates=results), f, indent=2)


if __name__ == "__main__":
    main()
