"""Realtime factor of the closed loop: the full flight Diagram (plant, onboard PIDs,
100 Hz mocap, pilot model, PAC/CAC) of three_quad_triangle (hover to hover, and from the
floor), six_quad_hexagon and a 16-quad polygon, against the targets, and against
MultibodyPlant flying the same mechanism open loop (hover thrust, same integrator).

What is measured: simulated seconds per wall second of one flight of ``--duration``
simulated s (gains designed first and not timed; one core). Per case three flights:

* the closed loop on the compiled engine (the default);
* the closed loop on the Drake engine (the old path);
* MultibodyPlant open loop, the baseline: the C++ floor for this mechanism.

How (benchmarks/repeat.py): one untimed 1 s warm-up flight of each, then ``--repeats``
rounds (5 by default); every round flies every case on all three, in the same order, so a
busy spell on the shared machine lands on a whole round rather than on one engine. One
run is not a figure here: the triangle's closed loop / MultibodyPlant came out 0.57, 0.22
and 0.40 in three single runs in a row.

It prints, per case, the realtime factors as median (min-max) over the rounds and the
per-round ratios closed loop / MultibodyPlant and compiled / Drake engine in the same
form; the wall cost per simulated second per quad; each target (100x, 67x, 50x, 10x)
against the median. Then per-round ratios: the cost per quad of the larger cases against
the hover-to-hover triangle (flat means linear growth in n), and the ground-to-ground
triangle (take-off, landing, slack cables, floor contact) against the hover-to-hover one
(target <= 1.5). With --profile it also prints where the compiled engine's time goes in
the first timed round (cProfile, top functions by own time).

Usage: python benchmarks/bench_realtime.py [--duration S] [--repeats N] [--profile] [--skip16]
"""

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from repeat import (add_repeats, column, interleave, machine_line, ratio,  # benchmarks/
                    stats, summary)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the independent MultibodyPlant model lives there

from mbp_reference import MultibodyReference  # noqa: E402
from qpdrake import PayloadQuadsPlant  # noqa: E402
from qpdrake.design.analysis import gains_for  # noqa: E402
from qpdrake.flight import fly  # noqa: E402
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario  # noqa: E402
from qpdrake.resolve import resolve  # noqa: E402

# (label, scenario, extra YAML, target realtime factor); the 16-quad plate has 0.2 m sides
# (a 0.51 m circumradius) and flies in a vacuum. At the 0.117 m sides of bench_design.py the
# neighbours' rotor discs reach 0.063 m into each other and the crash rules end the flight;
# from 0.19 m they clear. On such a plate the design model's structured LQR stalls at
# -0.0245 1/s (every side from 0.19 to 0.3 m), so the row flies the hand-tuned baseline
# gains (gain_design.method: baseline): what is measured is the engine's cost per quad, not
# the design. Its 50 g on 16 cables leaves ~0.03 N per cable, so the hexagon's 2 m legs in
# 6 s slacken a cable (the taut-cable model's limit, not the engine's): it flies 1 m legs in
# 15 s instead.
GENTLE = ("pilot: {waypoints: [{time: 0, position: [0, 0, 1]}, {time: 2, position: [0, 0, 1]}, "
          "{time: 17, position: [1, 0, 1]}, {time: 32, position: [1, 1, 1]}]}")
# The triangle twice: hover to hover with taut cables (the #9 target, like for like), and
# as shipped, from the floor with take-off (slack cables, floor contact, FlightPhases): the
# hybrid physics may cost at most 1.5x (docs/flight_phases.md), so 100 / 1.5.
HOVER, GROUND = "triangle, hover to hover", "triangle, ground to ground"
CASES = [(HOVER, "three_quad_triangle_airborne", "", 100.0),
         (GROUND, "three_quad_triangle", "", 67.0),
         ("hexagon", "six_quad_hexagon", "", 50.0),
         ("16 quads", "six_quad_hexagon",
          "system: {polygon_sides: 16, polygon_side: 0.2, air_drag: false}, "
          "gain_design: {method: baseline}, " + GENTLE, 10.0)]
HYBRID_TARGET = 1.5
WARMUP_S = 1.0


def _scenario(name, extra, seconds, engine="compiled"):
    text = (f"{{simulation: {{duration: {seconds}, engine: {engine}}}"
            f"{', ' + extra if extra else ''}}}")
    return load_scenario(DEFAULT_SCENARIO_FILE, name, text)


def closed_loop(name, extra, duration, engine, gains, profiler=None):
    """One flight of the scenario on ``engine``: realtime factor, wall s per simulated s."""
    scenario = _scenario(name, extra, duration, engine)
    if profiler:
        profiler.enable()
    _, _, info = fly(resolve(scenario, gains=gains), progress=False)
    if profiler:
        profiler.disable()
    return dict(rtf=info["duration_s"] / info["wall_s"], cost=info["wall_s"] / info["duration_s"],
                crash=info["crash_reason"] if info["crashed"] else None)


def mbp_open_loop(params, config, duration):
    """Realtime factor of MultibodyPlant flying the mechanism at hover thrust, open loop
    (built afresh each time, untimed, so every run starts from the same state)."""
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
    return dict(rtf=duration / (time.perf_counter() - wall))


def profiled_first(run, profiler):
    """``run`` with ``profiler`` on its first call only (the first timed round)."""
    calls = []

    def wrapped():
        calls.append(None)
        return run(profiler if len(calls) == 1 else None)
    return wrapped


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per flight")
    add_repeats(parser)
    parser.add_argument("--profile", action="store_true",
                        help="cProfile the compiled engine's flights of the first timed round")
    parser.add_argument("--skip16", action="store_true", help="leave out the 16-quad case")
    args = parser.parse_args()
    print(machine_line())
    cases = CASES[:-1] if args.skip16 else CASES
    print(f"{args.duration:g} simulated s per flight; {args.repeats} interleaved rounds after a "
          f"{WARMUP_S:g} s warm-up flight of each; median (min-max) over the rounds\n", flush=True)

    measurements, warmups, profilers, quads = {}, {}, {}, {}
    for label, name, extra, _ in cases:
        scenario = _scenario(name, extra, args.duration)
        params = scenario.system.build()
        gains, _ = gains_for(scenario, params)            # designed here, not timed
        quads[label] = params.n
        config = scenario.simulation.simulator_config
        for engine in ("compiled", "drake"):
            def run(profiler=None, name=name, extra=extra, engine=engine, gains=gains):
                return closed_loop(name, extra, args.duration, engine, gains, profiler)
            if engine == "compiled" and args.profile:
                profilers[label] = cProfile.Profile()
                measurements[(label, engine)] = profiled_first(run, profilers[label])
            else:
                measurements[(label, engine)] = run
            warmups[(label, engine)] = (lambda name=name, extra=extra, engine=engine, g=gains:
                                        closed_loop(name, extra, WARMUP_S, engine, g))
        measurements[(label, "mbp")] = (lambda p=params, c=config:
                                        mbp_open_loop(p, c, args.duration))
        warmups[(label, "mbp")] = lambda p=params, c=config: mbp_open_loop(p, c, WARMUP_S)

    samples = interleave(measurements, args.repeats, warmups)

    def rtf(label, engine):
        return column(samples, (label, engine), "rtf")

    def cost_per_quad(label):           # wall s per simulated s per quad, compiled engine
        return column(samples, (label, "compiled"), "cost") / quads[label]

    for label, name, _, target in cases:
        compiled, drake, mbp = (rtf(label, e) for e in ("compiled", "drake", "mbp"))
        median = stats(compiled)["median"]
        print(f"{label} ({name}), n={quads[label]}:")
        print(f"  realtime factor: compiled {summary(compiled, '.2f')} x, Drake engine "
              f"{summary(drake, '.2f')} x, MultibodyPlant open loop {summary(mbp, '.1f')} x")
        print(f"  per round: closed loop / MultibodyPlant {summary(ratio(compiled, mbp), '.3f')}"
              f", compiled / Drake engine {summary(ratio(compiled, drake), '.2f')}")
        print(f"  {summary(1e3 * cost_per_quad(label), '.1f')} ms wall per simulated s per quad;"
              f" target {target:g}x: median {median:.2f}x = {median / target:.3f} of it: "
              + ("met" if median >= target else "missed"))
        crashes = {c for e in ("compiled", "drake") for r in samples[(label, e)]
                   if (c := r["crash"])}
        if crashes:
            print(f"  (crashed partway, so those flights time a shorter run: "
                  f"{'; '.join(sorted(crashes))})")
        if label in profilers:
            out = io.StringIO()
            pstats.Stats(profilers[label], stream=out).sort_stats("tottime").print_stats(12)
            print(f"  profile of the first timed compiled flight:\n{out.getvalue()}")
    print()
    for label, *_ in cases:
        if label not in (HOVER, GROUND):
            print(f"cost per quad per simulated s, {label} (n={quads[label]}) / {HOVER} "
                  f"(n={quads[HOVER]}), per round: "
                  f"{summary(ratio(cost_per_quad(label), cost_per_quad(HOVER)))} "
                  "(<= 1 means no worse than linear)")
    # Cost per simulated second = 1 / realtime factor, both from the same round.
    hybrid = ratio(rtf(HOVER, "compiled"), rtf(GROUND, "compiled"))
    verdict = "met" if stats(hybrid)["median"] <= HYBRID_TARGET else "missed"
    print(f"take-off and landing physics and phases: ground-to-ground / hover-to-hover cost per "
          f"simulated s, per round: {summary(hybrid)} (target <= {HYBRID_TARGET:g}, by the "
          f"median: {verdict})")


if __name__ == "__main__":
    main()
