"""How long one time-derivative evaluation takes: our reduced plant against MultibodyPlant.

Measures microseconds per call of ``CalcTimeDerivatives`` (float scalars) for
n = 2, 3, 8, 16 quads, for

* ``PayloadQuadsPlant(params)``: thrust-moment mode (the default; quad attitudes
  are states, input [f_i, M_i]);
* ``PayloadQuadsPlant(params, input_mode="thrust_vector")``: no quad attitudes;
* the independent MultibodyPlant model of the same mechanism in
  ``tests/mbp_reference.py`` (free payload, universal-joint massless cables,
  ball-joint quads, thrust and moments from Drake's ``Propeller``), which is the
  like-for-like comparison for the thrust-moment mode;

and, for information, the AutoDiffXd version of our thrust-moment plant at
n = 3 with gradients with respect to the whole state.

Every model is evaluated at the same random swinging, spinning state (from
``tests/helpers.py``, away from the reference's joint singularities) with the
hover input held by ``FixValue``.

What one "call" is: write the state vector into the context, then
``CalcTimeDerivatives``. The write is needed because MultibodyPlant caches its
forward dynamics in the context: on an unchanged context its
``CalcTimeDerivatives`` only copies the cached answer (under 1 us), which is not
what an integrator sees. Writing the state (as an integrator does before each
evaluation) invalidates that cache, so the articulated-body algorithm and the
Propeller forces are recomputed every call. The same write is done for our plant
so both sides pay it; its cost alone is printed at the end (about 1 us).

Method: every model is warmed up, then ``--repeats`` rounds are run; in each
round one loop of ``--calls`` calls of every model is timed with
``time.perf_counter`` (garbage collection off, as timeit does). The rounds
interleave the models, so each model's samples are spread over the whole run.
The minimum over the rounds is reported: interference (the other core, the OS,
other processes) only ever makes a loop slower, so the minimum is the best
estimate of the code's own cost and is far more repeatable than the mean on a
shared 2-core machine. The median is kept in the JSON output too.

Usage::

    python benchmarks/bench_derivatives.py [--repeats N] [--calls N] [--json out.json]
"""

import argparse
import dataclasses
import gc
import importlib.metadata
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # helpers.py and mbp_reference.py live there

from pydrake.autodiffutils import ExtractValue, InitializeAutoDiff  # noqa: E402

from helpers import random_state  # noqa: E402
from mbp_reference import MultibodyReference  # noqa: E402
from qpdrake import (PayloadQuadsPlant, make_system, paper_rod_system,  # noqa: E402
                     regular_polygon_payload)

N_VALUES = (2, 3, 8, 16)
AUTODIFF_N = 3


# ----------------------------------------------------------------------------- timing
def time_interleaved(benchmarks, repeats, warmup=100):
    """Best (min) and median microseconds per call for each benchmark.

    benchmarks: {key: (call, loop_length)}. After a warm-up, `repeats` rounds are
    run; each round times one loop of every benchmark in turn, so each one's
    samples are spread over the whole run instead of bunched together, and a
    busy spell on the machine hits all models alike rather than one of them.
    """
    for call, _ in benchmarks.values():
        for _ in range(warmup):
            call()
    samples = {key: [] for key in benchmarks}
    gc_was_enabled = gc.isenabled()
    gc.disable()  # as timeit does: no collector pauses inside a timed loop
    try:
        for _ in range(repeats):
            for key, (call, loop_length) in benchmarks.items():
                start = time.perf_counter()
                for _ in range(loop_length):
                    call()
                samples[key].append((time.perf_counter() - start) / loop_length * 1e6)
    finally:
        if gc_was_enabled:
            gc.enable()
    return {key: (min(v), float(np.median(v))) for key, v in samples.items()}


def derivative_call(system, context, x):
    """A closure doing one benchmark call: write state x, then CalcTimeDerivatives."""
    derivatives = system.AllocateTimeDerivatives()
    set_state = context.SetContinuousState
    calc = system.CalcTimeDerivatives

    def call():
        set_state(x)
        calc(context, derivatives)

    call()
    xdot = derivatives.CopyToVector()
    if xdot.dtype == object:  # AutoDiffXd: check the values
        xdot = ExtractValue(xdot)
    if not np.all(np.isfinite(xdot)):
        raise RuntimeError(f"non-finite time derivative from {type(system).__name__}")
    return call


def state_write_call(context, x):
    set_state = context.SetContinuousState
    return lambda: set_state(x)


# ----------------------------------------------------------------------------- models
def system_for(n):
    """The paper's rod for n = 2, else a regular n-gon plate of 0.35 m circumradius
    (PlutoX quads on 0.5 m cables). The parameters do not change the cost."""
    if n == 2:
        return paper_rod_system()
    side = 2 * 0.35 * np.sin(np.pi / n)
    return make_system(regular_polygon_payload(n, mass=0.05, side=side))


def build_models(n):
    """Our two plants and the MultibodyPlant reference, all at one random state.

    Returns {name: (system, context, state vector)}.
    """
    sysp = system_for(n)
    rng = np.random.default_rng(1000 + n)
    st = random_state(rng, n, max_cable_angle_deg=40, max_payload_angle=0.5)

    models = {}
    # Ours, thrust-moment mode (quad attitudes are states).
    tm = PayloadQuadsPlant(sysp)
    tm_ctx = tm.CreateDefaultContext()
    tm.SetState(tm_ctx, st)
    tm.get_input_port().FixValue(tm_ctx, tm.HoverInput())
    models["thrust_moment"] = (tm, tm_ctx, tm_ctx.get_continuous_state_vector().CopyToVector())

    # Ours, thrust-vector mode (same payload and cables, no quad attitudes).
    tv = PayloadQuadsPlant(sysp, input_mode="thrust_vector")
    tv_ctx = tv.CreateDefaultContext()
    tv.SetState(tv_ctx, dataclasses.replace(st, R=None, Omega=None))
    tv.get_input_port().FixValue(tv_ctx, tv.HoverInput())
    models["thrust_vector"] = (tv, tv_ctx, tv_ctx.get_continuous_state_vector().CopyToVector())

    # MultibodyPlant reference with the thrust-moment plant's hover input.
    a = sysp.arrays()
    ref = MultibodyReference(a["m0"], a["J0"], a["rho"], a["m"], a["J"], a["l"], g=a["g"])
    ref.set_state(st.x0, st.R0, st.v0, st.Omega0, st.q, st.omega, st.R, st.Omega)
    u = tm.HoverInput().reshape(n, 4)
    ref.set_inputs(u[:, 0], u[:, 1:])
    # ref.context is the plant's own context inside the diagram's (which also
    # holds the Propeller and the fixed input), so the forces follow the state.
    models["multibody_plant"] = (ref.plant, ref.context,
                                 ref.plant.GetPositionsAndVelocities(ref.context).copy())
    return models


def autodiff_model(n):
    """AutoDiffXd thrust-moment plant; the state carries d/dx (identity seed)."""
    float_plant, _, x = build_models(n)["thrust_moment"]
    ad = float_plant.ToAutoDiffXd()
    ctx = ad.CreateDefaultContext()
    ad.get_input_port().FixValue(ctx, float_plant.HoverInput())  # constants, no gradient
    x_ad = InitializeAutoDiff(x).ravel()
    ctx.SetContinuousState(x_ad)
    return ad, ctx, x_ad


# ----------------------------------------------------------------------------- report
def machine_info():
    cpu_model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu_model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return dict(platform=platform.platform(), machine=platform.machine(), cpu=cpu_model,
                cpu_count=os.cpu_count(), usable_cpus=usable,
                python=platform.python_version())


def versions():
    out = {}
    for pkg in ("drake", "numpy", "scipy", "qpdrake"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15,
                        help="timed loops per model; the minimum is reported (default 15)")
    parser.add_argument("--calls", type=int, default=1000,
                        help="calls per timed loop for float models (default 1000; "
                             "AutoDiffXd uses a tenth)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.calls < 1:
        parser.error("--repeats and --calls must be positive")

    t_start = time.perf_counter()
    info, vers = machine_info(), versions()
    print(f"machine: {info['platform']}, {info['cpu']}, "
          f"{info['cpu_count']} CPUs ({info['usable_cpus']} usable), Python {info['python']}")
    print("versions: " + ", ".join(f"{k} {v}" for k, v in vers.items()))
    print(f"method: state write + CalcTimeDerivatives, min of {args.repeats} loops of "
          f"{args.calls} calls, us per call\n")

    names = ("thrust_moment", "thrust_vector", "multibody_plant")
    benchmarks, state_sizes = {}, {}
    for n in N_VALUES:
        models = build_models(n)
        for name in names:
            system, context, x = models[name]
            benchmarks[(name, n)] = (derivative_call(system, context, x), args.calls)
            state_sizes[(name, n)] = len(x)
        if n == N_VALUES[-1]:  # the cost of the state write alone, for reference
            for name in ("thrust_moment", "multibody_plant"):
                _, context, x = models[name]
                benchmarks[("write", name)] = (state_write_call(context, x), args.calls)
    ad, ad_ctx, x_ad = autodiff_model(AUTODIFF_N)
    ad_calls = max(args.calls // 10, 10)
    benchmarks[("autodiff", AUTODIFF_N)] = (derivative_call(ad, ad_ctx, x_ad), ad_calls)

    timings = time_interleaved(benchmarks, args.repeats)

    rows = []
    for n in N_VALUES:
        row = dict(n=n, state_size={name: state_sizes[(name, n)] for name in names})
        for name in names:
            row[f"{name}_us"], row[f"{name}_median_us"] = timings[(name, n)]
        rows.append(row)
    write_cost = {name: timings[("write", name)][0]
                  for name in ("thrust_moment", "multibody_plant")}

    base = rows[0]
    for row in rows:
        row["ours_over_mbp"] = row["thrust_moment_us"] / row["multibody_plant_us"]
        for name in names:
            row[f"{name}_vs_n{base['n']}"] = row[f"{name}_us"] / base[f"{name}_us"]

    header = (f"{'n':>3} | {'ours TM us':>10} {'ours TV us':>10} {'MBP us':>8} | "
              f"{'TM/MBP':>6} | {'TM/n=2':>6} {'TV/n=2':>6} {'MBP/n=2':>7}")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['n']:>3} | {r['thrust_moment_us']:>10.1f} {r['thrust_vector_us']:>10.1f} "
              f"{r['multibody_plant_us']:>8.1f} | {r['ours_over_mbp']:>6.2f} | "
              f"{r['thrust_moment_vs_n2']:>6.2f} {r['thrust_vector_vs_n2']:>6.2f} "
              f"{r['multibody_plant_vs_n2']:>7.2f}")
    print("TM = thrust_moment (like-for-like with MBP: same states and inputs), "
          "TV = thrust_vector; x/n=2 = cost relative to the n=2 row of the same model")

    # AutoDiffXd, for information.
    ad_best, ad_median = timings[("autodiff", AUTODIFF_N)]
    float_us = next(r["thrust_moment_us"] for r in rows if r["n"] == AUTODIFF_N)
    autodiff = dict(n=AUTODIFF_N, input_mode="thrust_moment", gradient_size=len(x_ad),
                    calls=ad_calls, us=ad_best, median_us=ad_median,
                    over_float=ad_best / float_us)
    print(f"\nAutoDiffXd, ours TM, n={AUTODIFF_N}, gradient w.r.t. all {len(x_ad)} states: "
          f"{ad_best:.1f} us per call = {autodiff['over_float']:.1f} x float "
          f"(min of {args.repeats} x {ad_calls} calls)")
    print(f"state write alone (n={N_VALUES[-1]}, included above): "
          f"ours {write_cost['thrust_moment']:.2f} us, MBP {write_cost['multibody_plant']:.2f} us")
    elapsed = time.perf_counter() - t_start
    print(f"total time {elapsed:.1f} s")

    if args.json:
        result = dict(machine=info, versions=vers,
                      settings=dict(repeats=args.repeats, calls=args.calls,
                                    n_values=list(N_VALUES),
                                    call="context.SetContinuousState(x); "
                                         "system.CalcTimeDerivatives(context, derivatives)",
                                    statistic="min over repeats of mean us per call"),
                      rows=rows, autodiff=autodiff,
                      state_write_us={"n": N_VALUES[-1], **write_cost},
                      total_seconds=elapsed)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
