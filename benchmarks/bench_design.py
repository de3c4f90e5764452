"""How long linearizing and designing the PAC/CAC gains takes, for n = 2, 3, 8, 16 quads.

For each n it times, once each (these are one-off steps of a run, not inner loops):

* ``analytic``: the closed-form design model (M, G, B, A0, B0) and its Kalman decomposition;
* ``drake``: Drake's AutoDiff ``Linearize`` of the design-model plant mapped to minimal
  coordinates (the cross-check of the closed form);
* ``design``: structured LQR on the design model;
* ``refine``: structured LQR on Drake's linearization of the full loop (quad attitudes,
  onboard PIDs, thrust map), started from the design-model gains
  (loop_design.refine_structured_lqr); with ``--plain`` also the plain iteration it replaced
  (gains.structured_lqr),
  on the same problem, for its time and the ratio of the two costs (slow: about 100 s
  at n = 8 and 7 minutes at n = 16 on a 2-core machine);
* ``verify``: building the full nonlinear closed loop, ``Linearize`` at hover, spectrum.

Ratios are against the n = 2 row measured in the same run. Systems: the paper's rod for
n = 2, the paper's triangle for n = 3, regular polygons of PlutoX quads otherwise.
Targets (``TARGETS_S``): the refinement under 5 s at n = 8 and under 60 s at n = 16; the
last lines say whether each measured one is met.

Usage: python benchmarks/bench_design.py [--sizes 2 3 8 16] [--plain] [--json out.json]
"""

import argparse
import json
import time

import numpy as np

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


def _timed(fn):
    """(fn(), wall-clock seconds it took)."""
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main():
    """Time each step per n, print the table, the ratios to the first row and the targets."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2, 3, 8, 16])
    parser.add_argument("--plain", action="store_true",
                        help="also time the plain structured LQR iteration (the reference)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rows = []
    for n in args.sizes:
        scenario, params = _scenario(n)
        dm, t_analytic = _timed(lambda: (analytic_design_model(params),))
        dm = dm[0]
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
        full = MinimalLayout(n, quad_attitudes=True, pid_integrals=True)
        rows.append(dict(n=n, states_full_loop=full.size,
                         analytic_s=t_analytic + t_dec, drake_s=t_drake, design_s=t_design,
                         refine_s=t_refine, verify_s=t_verify, abscissa=abscissa,
                         design_iterations=result.iterations,
                         refine_iterations=refine["iterations"], refine_cost=refine["cost"],
                         refine_decay_rate=refine["decay_rate"]))
        r = rows[-1]
        print(f"n={n:2d}: analytic {r['analytic_s']*1e3:7.1f} ms  drake {r['drake_s']*1e3:7.1f} ms"
              f"  design {r['design_s']:6.2f} s  refine {r['refine_s']:7.2f} s  verify "
              f"{r['verify_s']:5.2f} s  abscissa {abscissa:+.3f} 1/s  refine cost "
              f"{refine['cost']:.6g} ({refine['iterations']} it)", flush=True)
        if args.plain:
            (_, plain), t_plain = _timed(lambda: design_on_full_loop(
                scenario, result.gains, params, plain=True))
            r.update(plain_refine_s=t_plain, plain_refine_cost=plain["cost"],
                     plain_refine_iterations=plain["iterations"])
            print(f"      plain refine {t_plain:7.2f} s ({plain['iterations']} it): x"
                  f"{t_plain / t_refine:.1f} the time, cost {plain['cost']:.6g}; new/plain "
                  f"cost {refine['cost'] / plain['cost']:.4f}, decay rate "
                  f"{refine['decay_rate']:.4f} vs {plain['decay_rate']:.4f} 1/s", flush=True)
    base = rows[0]
    print("\nratio to the n=%d row:" % base["n"])
    for r in rows:
        print(f"n={r['n']:2d}: " + "  ".join(
            f"{k[:-2]} x{r[k] / base[k]:.1f}" for k in ("analytic_s", "drake_s", "design_s",
                                                        "refine_s", "verify_s")))
    print("\ntargets (refine):")
    for r in rows:
        if r["n"] in TARGETS_S:
            limit = TARGETS_S[r["n"]]
            print(f"n={r['n']:2d}: {r['refine_s']:.2f} s against < {limit:g} s "
                  f"(x{r['refine_s'] / base['refine_s']:.1f} the n={base['n']} row): "
                  + ("met" if r["refine_s"] < limit else "NOT met"))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
