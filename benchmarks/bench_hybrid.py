"""What hybrid cables and floor contact cost: the same work with the taut model and with
the hybrid one, interleaved in the same run (target: hybrid within 1.5x of taut).

What is measured:

1. The plant's derivative on the Drake engine (PayloadQuadsPlant, thrust-moment mode, at
   a random state of the paper's triangle): microseconds per state write +
   CalcTimeDerivatives over a loop of 2000 calls, for the taut kernel (the baseline), the
   hybrid kernel with every cable taut, and the hybrid kernel with the floor on.
2. Whole flights of three_quad_triangle (``--duration`` simulated s, gains designed
   first and not timed) on both engines: taut (the baseline), then hybrid cables with
   floor contact (nothing goes slack in this flight, so the cost is the model's own).

How (benchmarks/repeat.py): one untimed warm-up of each (a loop of calls; a 1 s flight),
then ``--repeats`` rounds (5 by default), each running all seven measurements in turn.
Every cost is divided by its taut baseline of the same round, and printed as median
(min-max) over the rounds beside the absolute figures in the same form; the target is
judged on the median.

Usage: python benchmarks/bench_hybrid.py [--duration S] [--repeats N]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from repeat import (add_repeats, column, interleave, machine_line, ratio,  # benchmarks/
                    stats, summary, timed_loop)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from helpers import random_state  # noqa: E402
from qpdrake.design.analysis import gains_for  # noqa: E402
from qpdrake.flight import fly  # noqa: E402
from qpdrake.model.floor import FloorContact  # noqa: E402
from qpdrake.model.plant import PayloadQuadsPlant  # noqa: E402
from qpdrake.model.presets import paper_triangle_system  # noqa: E402
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario  # noqa: E402
from qpdrake.resolve import resolve  # noqa: E402

TARGET = 1.5
CALLS = 2000
WARMUP_S = 1.0
PLANTS = {"taut": {}, "hybrid, all taut": dict(hybrid=True),
          "hybrid + floor": dict(hybrid=True, floor=FloorContact())}
HYBRID = "cables: hybrid, floor_contact: {enabled: true}"


def derivative_call(**physics):
    """One derivative evaluation of the triangle's plant at a random state (a closure)."""
    params = paper_triangle_system()
    plant = PayloadQuadsPlant(params, **physics)
    context = plant.CreateDefaultContext()
    plant.SetState(context, random_state(np.random.default_rng(0), params.n))
    plant.get_input_port().FixValue(context, plant.HoverInput())
    derivatives = plant.AllocateTimeDerivatives()
    x = context.get_continuous_state_vector().CopyToVector()

    def call():
        context.SetContinuousState(x)   # invalidates the caches, as an integrator's step does
        plant.CalcTimeDerivatives(context, derivatives)
    return call


def flight(engine, extra, duration, gains):
    """Realtime factor of one flight of three_quad_triangle."""
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle",
                             f"{{simulation: {{duration: {duration}, engine: {engine}"
                             f"{', ' + extra if extra else ''}}}}}")
    _, _, info = fly(resolve(scenario, gains=gains), progress=False)
    assert not info["crashed"], info["crash_reason"]
    return info["duration_s"] / info["wall_s"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per flight")
    add_repeats(parser)
    args = parser.parse_args()
    print(machine_line())
    print(f"derivative: {CALLS} calls per loop; flights: {args.duration:g} simulated s after a "
          f"{WARMUP_S:g} s warm-up; {args.repeats} interleaved rounds; median (min-max) over "
          "the rounds\n", flush=True)
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle")
    gains, _ = gains_for(scenario, scenario.system.build())   # designed here, not timed

    measurements, warmups = {}, {}
    for label, physics in PLANTS.items():
        measurements[label] = lambda c=derivative_call(**physics): timed_loop(c, CALLS)
    for engine in ("compiled", "drake"):
        for model, extra in (("taut", ""), ("hybrid", HYBRID)):
            key = (engine, model)
            measurements[key] = lambda e=engine, x=extra: flight(e, x, args.duration, gains)
            warmups[key] = lambda e=engine, x=extra: flight(e, x, WARMUP_S, gains)
    samples = interleave(measurements, args.repeats, warmups)

    taut = column(samples, "taut")
    for label in list(PLANTS)[1:]:
        cost = column(samples, label)
        r = ratio(cost, taut)
        print(f"derivative: taut {summary(taut)} us, {label} {summary(cost)} us; per round "
              f"x{summary(r)} (target <= {TARGET:g}: "
              f"{'met' if stats(r)['median'] <= TARGET else 'missed'} by the median)")
    for engine in ("compiled", "drake"):
        a, b = column(samples, (engine, "taut")), column(samples, (engine, "hybrid"))
        r = ratio(a, b)             # cost per simulated s = 1 / realtime factor
        print(f"flight, {engine:8s} engine: taut {summary(a, '.1f')} x realtime, hybrid + "
              f"floor {summary(b, '.1f')} x; cost per round x{summary(r)} (target <= "
              f"{TARGET:g}: {'met' if stats(r)['median'] <= TARGET else 'missed'} by the median)")


if __name__ == "__main__":
    main()
