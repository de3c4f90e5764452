"""How long linearizing and designing the PAC/CAC gains takes, for n = 2, 3, 8, 16 quads.

For each n it times (these are one-off steps of a run, not inner loops):

* ``analytic``: the closed-form design model (M, G, B, A0, B0) and its Kalman decomposition;
* ``drake``: Drake's AutoDiff ``Linearize`` of the design-model plant mapped to minimal
  coordinates (the cross-check of the closed form);
* ``design``: structured LQR on the design model;
* ``refine``: structured LQR on Drake's linearization of the full loop (quad attitudes,
  onboard PIDs, thrust map), started from the design-model gains
  (loop_design.refine_structured_lqr);
* ``verify``: building the full nonlinear closed loop, ``Linearize`` at hover, spectrum.

How (benchmarks/repeat.py): one untimed warm-up of every n, then ``--repeats`` rounds (5
by default), each timing all steps for every n in turn (n = 2, 3, 8, 16; then again). Each
step's time is divided by the same step's time for the first n (n = 2) in the same round,
so the ratios to the n = 2 row are per round; seconds and ratios are printed as median
(min-max) over the rounds. Systems: the paper's rod for n = 2, the paper's triangle for
n = 3, regular polygons of PlutoX quads otherwise. Targets (``TARGETS_S``): the refinement
under 5 s at n = 8 and under 60 s at n = 16, judged on the median.

With ``--plain`` it then times, once per n and not repeated (it is minutes long: about
100 s at n = 8 and 7 minutes at n = 16 on a 2-core machine), the plain iteration the
refinement replaced (gains.structured_lqr) on the same problem, for its time against the
refinement's median and the ratio of the two costs.

Usage: python benchmarks/bench_design.py [--sizes 2 3 8 16] [--repeats N] [--plain]
                                          [--json out.json]
"""

import argparse
import json
import time

import numpy as np

from repeat import (add_repeats, column, interleave, machine, machine_line,  # benchmarks/
                    ratio, stats, summary)

from qpdrake import paper_rod_system, paper_triangle_system
from qpdrake.control.loop import build_closed_loop
from qpdrake.design.full_loop import linearize_closed_loop, linearize_vehicles
from qpdrake.design.controllability import kalman_decomposition
from qpdrake.design.coordinates import MinimalLayout
from qpdrake.design.gains import design_follower_gains
from qpdrake.design.linearize import analytic_design_model, drake_design_model
from qpdrake.design.loop_design import design_on_full_loop
from qpdrake.scenario import Scenario, SystemSpec

# Upper bounds on the full-loop refinement (the ``refine`` column), s, per n.
TARGETS_S = {8: 5.0, 16: 60.0}


def _scenario(n):
    """Scenario and system of the benchmark for n quads (see the module docstring)."""
    if n == 2:
        return Scenario(system=SystemSpec(preset="paper_rod")), paper_rod_system()
    if n == 3:
        return Scenario(system=SystemSpec(preset="paper_triangle")), paper_triangle_system()
    side = 0.6 * np.sin(np.pi / n)        # circumradius 0.3 m
    # In a vacuum, as when tests/test_design_speed_result.py's stored plain result was taken.
    spec = SystemSpec(preset="regular_polygon", polygon_sides=n, polygon_mass=0.05,
                      polygon_side=side, air_drag=False)
    return Scenario(system=spec), spec.build()


STEPS = ("analytic_s", "drake_s", "design_s", "refine_s", "verify_s")


def _timed(fn):
    """(fn(), wall-clock seconds it took)."""
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def measure(n, scenario, params):
    """Every step once for n quads: seconds per step, and what the design came to."""
    dm, t_analytic = _timed(lambda: analytic_design_model(params))
    _, t_dec = _timed(lambda: kalman_decomposition(dm.A0, dm.B0, dm.names))
    _, t_drake = _timed(lambda: drake_design_model(params))
    result, t_design = _timed(lambda: design_follower_gains(params, scenario.leader,
                                                            scenario.gain_design))
    (gains, refine), t_refine = _timed(lambda: design_on_full_loop(scenario, result.gains,
                                                                   params))

    def verify():
        loop = build_closed_loop(scenario, params, gains)
        A, _ = linearize_closed_loop(loop, scenario.target)
        dec = linearize_vehicles(params, scenario.target).decomposition
        return float(np.max(np.linalg.eigvals(dec.restrict(A)).real))

    abscissa, t_verify = _timed(verify)
    return dict(n=n, states_full_loop=MinimalLayout(n, quad_attitudes=True,
                                                    pid_integrals=True).size,
                analytic_s=t_analytic + t_dec, drake_s=t_drake, design_s=t_design,
                refine_s=t_refine, verify_s=t_verify, abscissa=abscissa,
                design_iterations=result.iterations, refine_iterations=refine["iterations"],
                refine_cost=refine["cost"], refine_decay_rate=refine["decay_rate"],
                design_gains=result.gains)


def main():
    """Time each step per n, interleaved and repeated; print the seconds, the per-round
    ratios to the first row and the targets against the medians."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2, 3, 8, 16])
    add_repeats(parser)
    parser.add_argument("--plain", action="store_true",
                        help="then time the plain structured LQR iteration (the reference) "
                             "once per n, not repeated")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    info = machine()
    print(machine_line(info))
    print(f"{args.repeats} interleaved rounds over n = {args.sizes} after one untimed warm-up "
          "of each; median (min-max) over the rounds\n", flush=True)
    problems = {n: _scenario(n) for n in args.sizes}
    samples = interleave({n: (lambda n=n: measure(n, *problems[n])) for n in args.sizes},
                         args.repeats)
    base = args.sizes[0]
    rows = []
    for n in args.sizes:
        first = samples[n][0]          # the design is deterministic: every round's is the same
        print(f"n={n:2d} ({first['states_full_loop']} full-loop states): abscissa "
              f"{first['abscissa']:+.3f} 1/s, refine cost {first['refine_cost']:.6g} "
              f"({first['refine_iterations']} it)")
        print("      " + "  ".join(
            f"{k[:-2]} {summary(1e3 * column(samples, n, k), '.1f')} ms" if k in
            ("analytic_s", "drake_s") else f"{k[:-2]} {summary(column(samples, n, k))} s"
            for k in STEPS))
        rows.append({**{k: v for k, v in first.items() if k not in STEPS + ("design_gains",)},
                     **{k: stats(column(samples, n, k)) for k in STEPS},
                     **{f"{k[:-2]}_vs_n{base}": stats(ratio(column(samples, n, k),
                                                            column(samples, base, k)))
                        for k in STEPS}})
    print(f"\nratio to the n={base} row, per round:")
    for n in args.sizes[1:]:
        print(f"n={n:2d}: " + "  ".join(
            f"{k[:-2]} x{summary(ratio(column(samples, n, k), column(samples, base, k)), '.1f')}"
            for k in STEPS))
    print("\ntargets (refine, by the median):")
    if not any(r["n"] in TARGETS_S for r in rows):
        print(f"none at these sizes (targets for n = {sorted(TARGETS_S)})")
    for r in rows:
        if r["n"] in TARGETS_S:
            limit, median = TARGETS_S[r["n"]], r["refine_s"]["median"]
            print(f"n={r['n']:2d}: {median:.2f} s against < {limit:g} s "
                  f"(x{r[f'refine_vs_n{base}']['median']:.1f} the n={base} row): "
                  + ("met" if median < limit else "NOT met"))
    if args.plain:
        print("\nplain refinement (the reference): ONE run per n, not repeated (minutes"
              " long at n = 8 and 16); against the median of the refinement above", flush=True)
        for r in rows:
            scenario, params = problems[r["n"]]
            gains = samples[r["n"]][0]["design_gains"]
            (_, plain), t_plain = _timed(lambda: design_on_full_loop(
                scenario, gains, params, plain=True))
            r.update(plain_refine_s=t_plain, plain_refine_cost=plain["cost"],
                     plain_refine_iterations=plain["iterations"])
            print(f"n={r['n']:2d}: plain refine {t_plain:7.2f} s ({plain['iterations']} it): "
                  f"x{t_plain / r['refine_s']['median']:.1f} the time, cost {plain['cost']:.6g}; "
                  f"new/plain cost {r['refine_cost'] / plain['cost']:.4f}, decay rate "
                  f"{r['refine_decay_rate']:.4f} vs {plain['decay_rate']:.4f} 1/s", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(machine=info, repeats=args.repeats, rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
