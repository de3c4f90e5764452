"""What every benchmark here needs so that a figure it prints survives a shared machine.

One run of a benchmark on a shared 2-core machine is not a figure: the other core's load
comes and goes, and the same closed loop measured three times in a row gave 0.57, 0.22 and
0.40 of MultibodyPlant's speed. So every benchmark follows one rule:

* it measures the candidate and a baseline in the same run, **interleaved**: round 1 runs
  A, B, C; round 2 runs A, B, C; and so on for ``--repeats`` rounds (5 by default), after
  one untimed warm-up of each (first calls, caches, compiled kernels loaded);
* it publishes **per-round ratios** (candidate / baseline within one round, so a busy
  spell that slows the whole round cancels out) as "median (min-max)" over the rounds,
  with the absolute figures, in the same form, beside them;
* it prints the machine it ran on (``machine_line``) at the top.

This module is those pieces and nothing else (standard library and numpy only):

    samples = interleave({"ours": fly_ours, "mbp": fly_mbp}, repeats)   # {name: [per round]}
    r = ratio(column(samples, "ours"), column(samples, "mbp"))          # one per round
    print("ours / mbp", summary(r))                                     # 0.41 (0.22-0.57)

A measurement is a function of no arguments returning a number or a dict of numbers (and
anything else the benchmark wants to keep, such as a crash reason); ``column`` picks one
number per round out of it.
"""

import argparse
import gc
import importlib.metadata
import os
import platform
import sys
import time

import numpy as np


# ----------------------------------------------------------------------------- arguments
def at_least_one(text):
    """argparse type: an integer >= 1 (a clear error otherwise)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_repeats(parser, default=5):
    """Add ``--repeats`` (rounds of the interleaved measurements, >= 1) to ``parser``."""
    parser.add_argument("--repeats", type=at_least_one, default=default,
                        help=f"interleaved rounds, each measurement once per round, after one "
                             f"untimed warm-up of each (default {default}; >= 1)")


# ----------------------------------------------------------------------------- the machine
def _cpu_model():
    # platform.processor() is often empty or just "x86_64" on Linux; /proc/cpuinfo names it.
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _version(package):
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine():
    """The machine and software a run measured, as a JSON-ready dict. The load average is
    taken now (call it at the start): on a shared machine it says how busy the run began."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    load = [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None
    return dict(platform=platform.platform(), cpu=_cpu_model(), cpu_count=os.cpu_count(),
                usable_cpus=usable, load_average=load, python=platform.python_version(),
                versions={p: _version(p) for p in ("drake", "numpy", "qpdrake")})


def machine_line(info=None):
    """One line describing ``info`` (default: ``machine()`` now), for the top of a report."""
    info = info or machine()
    load = " ".join(f"{x:.2f}" for x in info["load_average"]) if info["load_average"] else "?"
    versions = ", ".join(f"{k} {v}" for k, v in info["versions"].items())
    return (f"machine: {info['platform']}, {info['cpu']}, {info['cpu_count']} CPUs "
            f"({info['usable_cpus']} usable), load average {load} (1/5/15 min) at start; "
            f"Python {info['python']}, {versions}")


# ----------------------------------------------------------------------------- measuring
def interleave(measurements, repeats, warmups=None, progress=True):
    """Run the named measurements interleaved; returns {name: [result of each round]}.

    measurements: {name: function of no arguments}, run in this order in every round.
    First each one's warm-up runs once, untimed and thrown away: by default the measurement
    itself; ``warmups`` maps a name to a cheaper function doing the same first calls (a
    1 s flight before 20 s ones), or to None for no warm-up. Then ``repeats`` rounds run
    every measurement once each, so each one's samples are spread over the whole run and a
    busy spell on the machine lands on all of them alike. ``progress`` prints a line per
    round on stderr (long benchmarks would otherwise be silent for minutes).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    warmups = warmups or {}
    start = time.perf_counter()
    for name, run in measurements.items():
        warm = warmups.get(name, run)
        if warm is not None:
            warm()
    if progress:
        print(f"[repeat] warm-up done in {time.perf_counter() - start:.0f} s", file=sys.stderr,
              flush=True)
    samples = {name: [] for name in measurements}
    for k in range(repeats):
        for name, run in measurements.items():
            samples[name].append(run())
        if progress:
            print(f"[repeat] round {k + 1}/{repeats} done at {time.perf_counter() - start:.0f} s",
                  file=sys.stderr, flush=True)
    return samples


def timed_loop(call, loops):
    """Microseconds per call of ``call()`` over one loop of ``loops`` calls, with garbage
    collection off as timeit does (no collector pause lands inside a timed loop)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        for _ in range(loops):
            call()
        return (time.perf_counter() - start) / loops * 1e6
    finally:
        if enabled:
            gc.enable()


# ----------------------------------------------------------------------------- reducing
def column(samples, name, key=None):
    """The per-round values of measurement ``name`` (``key``: that field of dict results)."""
    return np.array([r if key is None else r[key] for r in samples[name]], dtype=float)


def ratio(numerator, denominator):
    """Per-round ratios of two equal-length series (round k over round k)."""
    numerator, denominator = np.asarray(numerator, float), np.asarray(denominator, float)
    if numerator.shape != denominator.shape:
        raise ValueError(f"series of different lengths: {numerator.shape}, {denominator.shape}")
    return numerator / denominator


def stats(values):
    """median, min, max and the per-round values, JSON-ready."""
    v = np.asarray(values, float)
    return dict(median=float(np.median(v)), min=float(v.min()), max=float(v.max()),
                rounds=[float(x) for x in v])


def summary(values, spec=".2f"):
    """ "median (min-max)" of ``values`` with the format ``spec``, e.g. "0.41 (0.22-0.57)"."""
    s = stats(values)
    lo, hi = format(s["min"], spec), format(s["max"], spec)
    dash = " to " if s["min"] < 0 else "-"          # "-0.3--0.1" would not read
    return f"{format(s['median'], spec)} ({lo}{dash}{hi})"
