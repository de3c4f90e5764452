"""Realtime factor of the closed loop: the full flight Diagram (plant, onboard PIDs,
100 Hz mocap, pilot model, PAC/CAC) of three_quad_triangle (hover to hover, and from the
floor), six_quad_hexagon and a
16-quad polygon, against the targets, and against MultibodyPlant flying the same
mechanism open loop (hover thrust, same integrator) in the same run.

Gains are designed first and not timed; the simulation alone is timed, on one core, on the
compiled engine (the default) and on the Drake engine (the old path) in the same run.
Prints simulated seconds per wall second, each against its target (100x, 50x, 10x),
the cost per simulated second per quad (flat means linear growth in n), and the ratio
to the MultibodyPlant open-loop run (the C++ floor for this mechanism). With --profile
it also prints where the time goes (cProfile, top functions by own time).

Usage: python benchmarks/bench_realtime.py [--duration S] [--profile] [--skip16]
"""

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the independent MultibodyPlant model lives there

from mbp_reference import MultibodyReference  # noqa: E402
from qpdrake import PayloadQuadsPlant  # noqa: E402
from qpdrake.design.analysis import resolve_gains  # noqa: E402
from qpdrake.flight import fly  # noqa: E402
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario  # noqa: E402

# (scenario, extra YAML, target realtime factor); the 16-quad plate has a 0.3 m circumradius,
# as in bench_design.py. Its 50 g on 16 cables leaves ~0.03 N per cable, so the hexagon's
# 2 m legs in 6 s slacken a cable (the taut-cable model's limit, not the engine's): it
# flies 1 m legs in 15 s instead.
GENTLE = ("pilot: {waypoints: [{time: 0, position: [0, 0, 1]}, {time: 2, position: [0, 0, 1]}, "
          "{time: 17, position: [1, 0, 1]}, {time: 32, position: [1, 1, 1]}]}")
# The triangle twice: hover to hover with taut cables (the #9 target, like for like), and
# as shipped, from the floor with take-off (slack cables, floor contact, FlightPhases): the
# hybrid physics may cost at most 1.5x (docs/flight_phases.md), so 100 / 1.5.
CASES = [("three_quad_triangle_airborne", "", 100.0), ("three_quad_triangle", "", 67.0),
         ("six_quad_hexagon", "", 50.0),
         ("six_quad_hexagon", "system: {polygon_sides: 16, polygon_side: 0.117}, " + GENTLE,
          10.0)]


def flight_rate(name, extra, duration, engine, gains, profiler=None):
    """(realtime factor, run info) of one flight of the scenario on ``engine``, after a
    1 s warm-up flight (first calls, caches) that is not timed."""
    for seconds, prof in ((1.0, None), (duration, profiler)):
        text = (f"{{simulation: {{duration: {seconds}, engine: {engine}}}"
                f"{', ' + extra if extra else ''}}}")
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, name, text)
        if prof:
            prof.enable()
        _, _, info = fly(scenario, gains=gains, progress=False)
        if prof:
            prof.disable()
    return info["duration_s"] / info["wall_s"], info


def mbp_open_loop_rate(params, config, duration):
    """Realtime factor of MultibodyPlant flying the mechanism at hover thrust, open loop."""
    a = params.arrays()
    ref = MultibodyReference(a["m0"], a["J0"], a["rho"], a["m"], a["J"], a["l"], g=a["g"])
    plant = PayloadQuadsPlant(params)
    st = plant.HoverState(x0=[0.0, 0.0, 1.0])
    st.omega[0] = [0.2, 0.0, 0.0]           # a swing, so the integrator has work to do
    ref.set_state(st.x0, st.R0, st.v0, st.Omega0, st.q, st.omega, st.R, st.Omega)
    u = plant.HoverInput().reshape(params.n, 4)
    ref.set_inputs(u[:, 0], u[:, 1:])
    simulator = Simulator(ref.diagram, ref.diagram_context)
    ApplySimulatorConfig(config, simulator)
    simulator.Initialize()
    wall = time.perf_counter()
    simulator.AdvanceTo(duration)
    return duration / (time.perf_counter() - wall)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per scenario")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--skip16", action="store_true", help="leave out the 16-quad case")
    args = parser.parse_args()
    rows = []
    for name, extra, target in CASES[:-1] if args.skip16 else CASES:
        text = f"{{simulation: {{duration: {args.duration}}}{', ' + extra if extra else ''}}}"
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, name, text)
        params = scenario.system.build()
        gains, _ = resolve_gains(scenario, params)
        profiler = cProfile.Profile() if args.profile else None
        rtf, info = flight_rate(name, extra, args.duration, "compiled", gains, profiler)
        before, _ = flight_rate(name, extra, args.duration, "drake", gains)
        mbp = mbp_open_loop_rate(params, scenario.simulation.simulator_config, args.duration)
        per_quad = info["wall_s"] / info["duration_s"] / params.n
        rows.append((params.n, per_quad))
        verdict = "met" if rtf >= target else "missed"
        print(f"{name:18s} n={params.n:2d}: {rtf:7.2f} x realtime, target {target:.0f}x "
              f"({rtf / target:.3f}: {verdict}); {1e3 * per_quad:5.1f} ms wall per simulated s "
              f"per quad; MultibodyPlant open loop {mbp:7.1f} x realtime, closed loop / MBP "
              f"{rtf / mbp:.3f}; Drake engine (the old path) {before:6.1f} x, "
              f"compiled / Drake {rtf / before:.1f}"
              f"{'  (crashed: ' + info['crash_reason'] + ')' if info['crashed'] else ''}",
              flush=True)
        if profiler:
            out = io.StringIO()
            pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(12)
            print(out.getvalue())
    n1, c1 = rows[0]
    for n, c in rows[2:]:         # rows[1] is the same triangle from the floor
        print(f"cost per quad, n={n} vs n={n1}: x{c / c1:.2f} (<= 1 means no worse than linear)")
    print(f"take-off and landing physics and phases: x{rows[1][1] / c1:.2f} the hover-to-hover "
          "triangle's cost (target <= 1.5)")


if __name__ == "__main__":
    main()
