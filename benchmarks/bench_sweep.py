"""Sweep throughput: flights per minute on Dask with 1 and 2 local workers, against the same
flights run one after another in this process (the baseline, measured in the same run).

It runs a short rod_robustness sweep (diagrams/sweeps.yaml, on two_quad_rod_airborne) three
ways: serially in-process (sweep.run.run_sample, no Dask), on a LocalCluster of 1 worker
and on one of 2 workers, each into a fresh output directory. It prints flights per minute,
Dask's overhead (1 worker / serial) and the scaling efficiency (2 workers / (2 x 1 worker)),
which on this 2-core machine is bounded by the second core being shared with the scheduler
and the client.

With --full it then runs the shipped rod_robustness and delay_margin sweeps at >= 1000
flights each, with their reports (report.md, plots, runs.parquet) under --output_dir, and
prints their summaries: the closing note's numbers.

Usage: python benchmarks/bench_sweep.py [--samples N] [--full] [--output_dir D]
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

from qpdrake.scenario import DEFAULT_SCENARIO_FILE  # noqa: E402
from qpdrake.sweep.main import DEFAULT_SWEEP_FILE  # noqa: E402
from qpdrake.sweep.report import write_report  # noqa: E402
from qpdrake.sweep.run import prepare, rerun_command, run_sample, run_sweep  # noqa: E402
from qpdrake.sweep.spec import load_sweep  # noqa: E402

SCENARIO = "two_quad_rod_airborne"


def _serial(spec, out):
    """The baseline: every sample in this process, one after another (no Dask)."""
    prepare(out, DEFAULT_SCENARIO_FILE, SCENARIO, None, spec)
    nominal = os.path.join(out, "nominal.yaml")
    run_sample(nominal, SCENARIO, spec, 0)          # numba caches and imports warm
    t0 = time.perf_counter()
    rows = [run_sample(nominal, SCENARIO, spec, k) for k in range(spec.size)]
    return time.perf_counter() - t0, rows


def _dask(spec, out, workers):
    t0 = time.perf_counter()
    rows = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=workers,
                     progress=False)
    return time.perf_counter() - t0, rows


def throughput(samples):
    from qpdrake.scenario import load_scenario
    spec = load_sweep(DEFAULT_SWEEP_FILE, "rod_robustness", f"{{samples: {samples}}}")
    duration = load_scenario(DEFAULT_SCENARIO_FILE, SCENARIO).simulation.duration
    print(f"rod_robustness, {spec.size} flights of {SCENARIO} ({duration:g} s each), "
          f"{os.cpu_count()} CPUs; Dask's times include starting its cluster")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        wall, serial_rows = _serial(spec, os.path.join(tmp, "serial"))
        results["serial"] = wall
        for workers in (1, 2):
            wall, rows = _dask(spec, os.path.join(tmp, f"dask{workers}"), workers)
            results[f"dask{workers}"] = wall
            same = all(rows[k]["crashed"] == serial_rows[k]["crashed"] and
                       rows[k]["duration_s"] == serial_rows[k]["duration_s"]
                       for k in range(spec.size))
            print(f"  dask, {workers} worker(s): same rows as serial: {same}")
    rate = {k: 60.0 * spec.size / v for k, v in results.items()}
    print(f"{'how':<22}{'wall (s)':>10}{'flights/min':>14}")
    for k, v in results.items():
        print(f"{k:<22}{v:>10.1f}{rate[k]:>14.1f}")
    print(f"Dask overhead, 1 worker / serial (rate): {rate['dask1'] / rate['serial']:.2f}")
    print(f"scaling efficiency, 2 workers / (2 x 1 worker): "
          f"{rate['dask2'] / (2 * rate['dask1']):.2f}")
    print(f"2 workers / serial (rate): {rate['dask2'] / rate['serial']:.2f}")
    return rate


def full(output_dir):
    summaries = {}
    for name, text in (("rod_robustness", "{samples: 1000}"),
                       ("delay_margin", None)):
        spec = load_sweep(DEFAULT_SWEEP_FILE, name, text)
        out = os.path.join(output_dir, name)
        t0 = time.perf_counter()
        rows = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=2)
        wall = time.perf_counter() - t0
        summary = write_report(os.path.join(out, "runs.parquet"), out,
                               [p.path for p in spec.parameters],
                               grids=[p.path for p in spec.grids],
                               rerun_command=lambda row, spec=spec, out=out: rerun_command(
                                   out, SCENARIO, spec, row["sample"]),
                               title=f"sweep {name} of {SCENARIO}")
        summaries[name] = summary
        print(f"{name}: {len(rows)} flights in {wall:.0f} s "
              f"({60 * len(rows) / wall:.0f} flights/min); report {out}/report.md")
        print(json.dumps(summary, indent=2))
    return summaries


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=24,
                    help="flights in the throughput sweep (default 24)")
    ap.add_argument("--full", action="store_true",
                    help="also run rod_robustness (1000) and delay_margin at full size")
    ap.add_argument("--output_dir", default="sweep_reports",
                    help="where --full writes its reports (default sweep_reports/)")
    args = ap.parse_args(argv)
    if args.samples < 2:
        ap.error("--samples: need at least 2 flights")
    throughput(args.samples)
    if args.full:
        full(args.output_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
