"""Realtime factor of the main job: the full flight Diagram of three_quad_triangle and
six_quad_hexagon (plant, onboard PIDs, 100 Hz mocap, pilot model, PAC/CAC).

Gains are designed first and not timed; the simulation alone is timed, on one core.
Prints simulated seconds per wall second, the ratio to the 50x target, and the cost
per simulated second per quad (flat means linear growth in n). With --profile it
also prints where the time goes (cProfile, top functions by own time).

Usage: python benchmarks/bench_realtime.py [--duration S] [--profile]
"""

import argparse
import cProfile
import io
import pstats

from qpdrake.design.analysis import resolve_gains
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.flight import fly

TARGET = 50.0


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per scenario")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    rows = []
    for name in ("three_quad_triangle", "six_quad_hexagon"):
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, name,
                                 f"{{simulation: {{duration: {args.duration}}}}}")
        params = scenario.system.build()
        gains, _ = resolve_gains(scenario, params)
        profiler = cProfile.Profile() if args.profile else None
        if profiler:
            profiler.enable()
        _, _, info = fly(scenario, gains=gains, progress=False)
        if profiler:
            profiler.disable()
        rtf = info["duration_s"] / info["wall_s"]
        rows.append((name, params.n, rtf, info["wall_s"] / info["duration_s"] / params.n))
        print(f"{name:22s} n={params.n}: {rtf:6.2f} x realtime ({rtf / TARGET:.3f} of the "
              f"{TARGET:.0f}x target), {1e3 * rows[-1][3]:.1f} ms wall per simulated s per quad",
              flush=True)
        if profiler:
            out = io.StringIO()
            pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(12)
            print(out.getvalue())
    (_, n1, r1, c1), (_, n2, r2, c2) = rows
    print(f"cost per quad, n={n2} vs n={n1}: x{c2 / c1:.2f} (<= 1 means no worse than linear)")


if __name__ == "__main__":
    main()
