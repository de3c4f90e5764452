"""Sweep throughput: flights per minute on Dask with 1 and 2 local workers, against the same
flights run one after another in this process (the baseline, measured in the same run).

What is measured: a short rod_robustness sweep (qpdrake/scenarios/sweeps.yaml,
``--samples`` flights of two_quad_rod_airborne) run four ways, each into a fresh output
directory: serially in-process (sweep.run.run_sample, no Dask) with every sample building
its own Diagram (``rebuilt``, as sweeps ran before the world moved into the Context) and
flying the one built Diagram of its structure (``serial``, what a sweep does), on a
LocalCluster of 1 worker and on one of 2 workers. Dask's wall time includes starting its cluster and preparing the
nominal scenario (gains remembered by then); the serial one is the flights alone.

How (benchmarks/repeat.py): one untimed warm-up of each (the serial way flies one sample,
each Dask way a 2-flight sweep), then ``--repeats`` rounds (5 by default), each running
serial, 1 worker, 2 workers in turn. It prints flights per minute of each as median
(min-max) over the rounds, and as per-round ratios: Dask's overhead (1 worker / serial),
the 2-worker scaling (2 workers / 1 worker, and its efficiency 2 workers / (2 x 1
worker), which on this 2-core machine is bounded by the second core being shared with the
scheduler and the client) and 2 workers / serial. Every Dask row is checked against the
serial row of the same round. The default (12 flights, 5 rounds) should take about 4
minutes here: a flight takes about 1 s serially, starting a cluster 3-4 s.

With --full it then runs, once (not repeated), the shipped rod_robustness and delay_margin
sweeps at >= 1000 flights each, with their reports (report.md, plots, runs.parquet) under
--output_dir, and prints their summaries: the closing note's numbers.

Usage: python benchmarks/bench_sweep.py [--samples N] [--repeats N] [--full] [--output_dir D]
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

from repeat import (add_repeats, column, interleave, machine_line, ratio,  # benchmarks/
                    summary)

from qpdrake.scenario import DEFAULT_SCENARIO_FILE
from qpdrake.sweep.main import DEFAULT_SWEEP_FILE
from qpdrake.sweep.report import write_report
from qpdrake.sweep.run import METRICS, prepare, rerun_command, run_sample, run_sweep
from qpdrake.sweep.spec import load_sweep

SCENARIO = "two_quad_rod_airborne"
WAYS = ("rebuilt", "serial", "dask1", "dask2")


def _spec(samples):
    return load_sweep(DEFAULT_SWEEP_FILE, "rod_robustness", f"{{samples: {samples}}}")


def _serial(spec, out, reuse=True):
    """The baseline: every sample in this process, one after another (no Dask); reuse:
    False builds a Diagram per sample."""
    prepare(out, DEFAULT_SCENARIO_FILE, SCENARIO, None, spec)
    nominal = os.path.join(out, "nominal.yaml")
    from qpdrake.sweep import run
    run._built.clear()                   # each round builds its structures afresh
    t0 = time.perf_counter()
    rows = [run_sample(nominal, SCENARIO, spec, k, reuse=reuse) for k in range(spec.size)]
    return dict(wall=time.perf_counter() - t0, rows=rows)


def _serial_warmup(spec, out):
    prepare(out, DEFAULT_SCENARIO_FILE, SCENARIO, None, spec)
    run_sample(os.path.join(out, "nominal.yaml"), SCENARIO, spec, 0)  # imports, numba caches


def _dask(spec, out, workers):
    t0 = time.perf_counter()
    rows = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=workers,
                     progress=False)
    return dict(wall=time.perf_counter() - t0, rows=[rows[k] for k in range(spec.size)])


def _same(a, b):
    return all(x["crashed"] == y["crashed"] and x["duration_s"] == y["duration_s"]
               for x, y in zip(a, b))


def throughput(samples, repeats):
    from qpdrake.scenario import load_scenario
    spec, small = _spec(samples), _spec(2)
    duration = load_scenario(DEFAULT_SCENARIO_FILE, SCENARIO).simulation.duration
    print(f"rod_robustness, {spec.size} flights of {SCENARIO} ({duration:g} s each), "
          f"{os.cpu_count()} CPUs; {repeats} interleaved rounds of serial, 1 worker, 2 workers "
          "after one untimed warm-up of each; Dask's times include starting its cluster; "
          "median (min-max) over the rounds", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        def fresh():                # a new output directory for every sweep (no resuming)
            return tempfile.mkdtemp(dir=tmp)
        measurements = {"rebuilt": lambda: _serial(spec, fresh(), reuse=False),
                        "serial": lambda: _serial(spec, fresh()),
                        "dask1": lambda: _dask(spec, fresh(), 1),
                        "dask2": lambda: _dask(spec, fresh(), 2)}
        warmups = {"rebuilt": lambda: None,
                   "serial": lambda: _serial_warmup(spec, fresh()),
                   "dask1": lambda: _dask(small, fresh(), 1),
                   "dask2": lambda: _dask(small, fresh(), 2)}
        results = interleave(measurements, repeats, warmups)
    same = [[{m: r[m] for m in METRICS} for r in a["rows"]] ==
            [{m: r[m] for m in METRICS} for r in b["rows"]]
            for a, b in zip(results["rebuilt"], results["serial"])]
    print(f"  one Diagram per structure: every metric equal to the rebuilt flights' in "
          f"{sum(same)} of {len(same)} rounds")
    for workers in (1, 2):
        same = [_same(d["rows"], s["rows"])
                for d, s in zip(results[f"dask{workers}"], results["serial"])]
        print(f"  dask, {workers} worker(s): same rows as serial in {sum(same)} of "
              f"{len(same)} rounds")
    rate = {k: 60.0 * spec.size / column(results, k, "wall") for k in WAYS}
    label = dict(rebuilt="serial, rebuilt", serial="serial (no Dask)", dask1="Dask, 1 worker",
                 dask2="Dask, 2 workers")
    print(f"{'how':<20}{'wall (s)':>22}{'flights/min':>22}")
    for k in WAYS:
        print(f"{label[k]:<20}{summary(column(results, k, 'wall'), '.1f'):>22}"
              f"{summary(rate[k], '.1f'):>22}")
    print("per round (rates):")
    print(f"  one Diagram per structure / one per sample (serial): "
          f"{summary(ratio(rate['serial'], rate['rebuilt']))}")
    print(f"  Dask overhead, 1 worker / serial: {summary(ratio(rate['dask1'], rate['serial']))}")
    print(f"  scaling, 2 workers / 1 worker: {summary(ratio(rate['dask2'], rate['dask1']))}; "
          f"efficiency 2 workers / (2 x 1 worker): "
          f"{summary(ratio(rate['dask2'], 2 * rate['dask1']))}")
    print(f"  2 workers / serial: {summary(ratio(rate['dask2'], rate['serial']))}")
    # What a sample costs beyond its flight: loading, resolving, building, judging.
    overhead = np.array([sum(r["wall_s"] for r in s["rows"])
                         / sum(r["flight_wall_s"] for r in s["rows"])
                         for s in results["serial"]])
    print(f"  serial, a sample's whole wall / its simulation's wall: {summary(overhead)} "
          "(target <= 1.2)")
    return {k: v.tolist() for k, v in rate.items()}


def full(output_dir):
    summaries = {}
    for name, text in (("rod_robustness", "{samples: 1000}"),
                       ("delay_margin", None)):
        spec = load_sweep(DEFAULT_SWEEP_FILE, name, text)
        out = os.path.join(output_dir, name)
        t0 = time.perf_counter()
        rows = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=2)
        wall = time.perf_counter() - t0
        report = write_report(os.path.join(out, "runs.parquet"), out,
                              [p.path for p in spec.parameters],
                              grids=[p.path for p in spec.grids],
                              rerun_command=lambda row, spec=spec, out=out: rerun_command(
                                  out, SCENARIO, spec, row["sample"]),
                              title=f"sweep {name} of {SCENARIO}")
        summaries[name] = report
        print(f"{name}: {len(rows)} flights in {wall:.0f} s "
              f"({60 * len(rows) / wall:.0f} flights/min); report {out}/report.md")
        print(json.dumps(report, indent=2))
    return summaries


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=12,
                    help="flights in the throughput sweep (default 12)")
    add_repeats(ap)
    ap.add_argument("--full", action="store_true",
                    help="also run rod_robustness (1000) and delay_margin at full size, "
                         "once (not repeated)")
    ap.add_argument("--output_dir", default="sweep_reports",
                    help="where --full writes its reports (default sweep_reports/)")
    args = ap.parse_args(argv)
    if args.samples < 2:
        ap.error("--samples: need at least 2 flights")
    print(machine_line())
    throughput(args.samples, args.repeats)
    if args.full:
        full(args.output_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
