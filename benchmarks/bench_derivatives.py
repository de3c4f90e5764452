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

Method (benchmarks/repeat.py, the rule every benchmark here follows): every model's loop
of ``--calls`` calls is run once untimed, then ``--repeats`` rounds (15 by default) each
time one loop of every model in turn with ``time.perf_counter`` (garbage collection off,
as timeit does). Interleaving spreads each model's samples over the whole run, so a busy
spell on the shared machine slows every model of that round alike. The published figure
is the per-round ratio ours / MultibodyPlant (two loops of the same round, milliseconds apart),
as its median and min-max over the rounds; the microseconds per call are printed beside
it in the same form, and ``--json`` keeps every round's value.

Usage::

    python benchmarks/bench_derivatives.py [--repeats N] [--calls N] [--json out.json]
"""

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # helpers.py and mbp_reference.py live there

from pydrake.autodiffutils import ExtractValue, InitializeAutoDiff  # noqa: E402

from repeat import (add_repeats, column, interleave, machine, machine_line,  # noqa: E402
                    ratio, stats, summary, timed_loop)

from helpers import random_state  # noqa: E402
from mbp_reference import MultibodyReference  # noqa: E402
from qpdrake import (PayloadQuadsPlant, make_system, paper_rod_system,  # noqa: E402
                     regular_polygon_payload)

N_VALUES = (2, 3, 8, 16)
AUTODIFF_N = 3


# ----------------------------------------------------------------------------- calls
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
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_repeats(parser, default=15)
    parser.add_argument("--calls", type=int, default=1000,
                        help="calls per timed loop for float models (default 1000; "
                             "AutoDiffXd uses a tenth)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    args = parser.parse_args(argv)
    if args.calls < 1:
        parser.error("--calls must be positive")

    t_start = time.perf_counter()
    info = machine()
    print(machine_line(info))
    print(f"method: state write + CalcTimeDerivatives, {args.repeats} interleaved rounds of "
          f"{args.calls} calls after one untimed loop each; us per call and per-round ratios "
          f"as median (min-max) over the rounds\n")

    names = ("thrust_moment", "thrust_vector", "multibody_plant")
    loops, state_sizes = {}, {}
    for n in N_VALUES:
        models = build_models(n)
        for name in names:
            system, context, x = models[name]
            loops[(name, n)] = (derivative_call(system, context, x), args.calls)
            state_sizes[(name, n)] = len(x)
        if n == N_VALUES[-1]:  # the cost of the state write alone, for reference
            for name in ("thrust_moment", "multibody_plant"):
                _, context, x = models[name]
                loops[("write", name)] = (state_write_call(context, x), args.calls)
    ad, ad_ctx, x_ad = autodiff_model(AUTODIFF_N)
    ad_calls = max(args.calls // 10, 10)
    loops[("autodiff", AUTODIFF_N)] = (derivative_call(ad, ad_ctx, x_ad), ad_calls)

    samples = interleave({key: (lambda c=call, k=length: timed_loop(c, k))
                          for key, (call, length) in loops.items()}, args.repeats,
                         progress=False)    # a round takes well under a second
    us = {key: column(samples, key) for key in loops}

    rows = []
    for n in N_VALUES:
        row = dict(n=n, state_size={name: state_sizes[(name, n)] for name in names})
        for name in names:
            row[f"{name}_us"] = stats(us[(name, n)])
            # Each model's cost against its own n = 2 row, round by round.
            row[f"{name}_vs_n{N_VALUES[0]}"] = stats(ratio(us[(name, n)],
                                                           us[(name, N_VALUES[0])]))
        row["ours_over_mbp"] = stats(ratio(us[("thrust_moment", n)],
                                           us[("multibody_plant", n)]))
        rows.append(row)

    def cell(series, spec=".1f"):
        return summary(series, spec)

    header = (f"{'n':>3} | {'ours TM us':>20} {'ours TV us':>20} {'MBP us':>20} | "
              f"{'TM/MBP per round':>18}")
    print(header)
    print("-" * len(header))
    for n in N_VALUES:
        print(f"{n:>3} | {cell(us[('thrust_moment', n)]):>20} "
              f"{cell(us[('thrust_vector', n)]):>20} {cell(us[('multibody_plant', n)]):>20} | "
              f"{summary(ratio(us[('thrust_moment', n)], us[('multibody_plant', n)])):>18}")
    print("TM = thrust_moment (like-for-like with MBP: same states and inputs), "
          "TV = thrust_vector\n")
    print(f"cost relative to the same model's n={N_VALUES[0]} row, per round:")
    for n in N_VALUES[1:]:
        print(f"{n:>3} | " + "  ".join(
            f"{label} {summary(ratio(us[(name, n)], us[(name, N_VALUES[0])]))}"
            for label, name in (("TM", "thrust_moment"), ("TV", "thrust_vector"),
                                ("MBP", "multibody_plant"))))

    # AutoDiffXd, for information.
    ad_us = us[("autodiff", AUTODIFF_N)]
    over_float = ratio(ad_us, us[("thrust_moment", AUTODIFF_N)])
    autodiff = dict(n=AUTODIFF_N, input_mode="thrust_moment", gradient_size=len(x_ad),
                    calls=ad_calls, us=stats(ad_us), over_float=stats(over_float))
    print(f"\nAutoDiffXd, ours TM, n={AUTODIFF_N}, gradient w.r.t. all {len(x_ad)} states: "
          f"{cell(ad_us)} us per call = {summary(over_float, '.1f')} x float, per round "
          f"({args.repeats} rounds of {ad_calls} calls)")
    write_cost = {name: stats(us[("write", name)]) for name in ("thrust_moment", "multibody_plant")}
    print(f"state write alone (n={N_VALUES[-1]}, included above): "
          f"ours {summary(us[('write', 'thrust_moment')])} us, "
          f"MBP {summary(us[('write', 'multibody_plant')])} us")
    elapsed = time.perf_counter() - t_start
    print(f"total time {elapsed:.1f} s")

    if args.json:
        result = dict(machine=info,
                      settings=dict(repeats=args.repeats, calls=args.calls,
                                    n_values=list(N_VALUES),
                                    call="context.SetContinuousState(x); "
                                         "system.CalcTimeDerivatives(context, derivatives)",
                                    statistic="per round: mean us per call of one loop; "
                                              "ratios within a round; median/min/max over "
                                              "rounds"),
                      rows=rows, autodiff=autodiff,
                      state_write_us={"n": N_VALUES[-1], **write_cost},
                      total_seconds=elapsed)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
