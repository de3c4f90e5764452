"""What hybrid cables and floor contact cost: the same flights with the taut model and with
the hybrid one, measured in the same run (target: hybrid within 1.5x of taut).

1. The plant's derivative on the Drake engine (PayloadQuadsPlant, thrust-moment mode, at a
   random state): taut kernel, hybrid kernel with every cable taut, and with the floor on.
2. Whole flights of three_quad_triangle on both engines: taut, then hybrid cables with
   floor contact (nothing goes slack in this flight, so the cost is the model's own).

Usage: python benchmarks/bench_hybrid.py [--duration S]
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from helpers import random_state  # noqa: E402
from qpdrake.design.analysis import resolve_gains  # noqa: E402
from qpdrake.flight import fly  # noqa: E402
from qpdrake.model.floor import FloorContact  # noqa: E402
from qpdrake.model.plant import PayloadQuadsPlant  # noqa: E402
from qpdrake.model.presets import paper_triangle_system  # noqa: E402
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario  # noqa: E402


def derivative_cost(**physics):
    """Seconds per derivative evaluation of the plant (best of 5 runs of 2000)."""
    params = paper_triangle_system()
    plant = PayloadQuadsPlant(params, **physics)
    context = plant.CreateDefaultContext()
    st = random_state(np.random.default_rng(0), params.n)
    plant.SetState(context, st)
    plant.get_input_port().FixValue(context, plant.HoverInput())
    derivatives = plant.AllocateTimeDerivatives()
    best = np.inf
    for _ in range(5):
        wall = time.perf_counter()
        for _ in range(2000):
            context.SetContinuousState(context.get_continuous_state_vector().CopyToVector())
            plant.CalcTimeDerivatives(context, derivatives)
        best = min(best, (time.perf_counter() - wall) / 2000)
    return best


def flight_rate(engine, extra, duration):
    """Realtime factor of three_quad_triangle after a 1 s warm-up flight."""
    for seconds in (1.0, duration):
        scenario = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle",
                                 f"{{simulation: {{duration: {seconds}, engine: {engine}"
                                 f"{', ' + extra if extra else ''}}}}}")
        params = scenario.system.build()
        gains, _ = resolve_gains(scenario, params)
        _, _, info = fly(scenario, gains=gains, progress=False)
        assert not info["crashed"], info["crash_reason"]
    return info["duration_s"] / info["wall_s"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per flight")
    args = parser.parse_args()
    taut = derivative_cost()
    for label, physics in (("hybrid, all taut", dict(hybrid=True)),
                           ("hybrid + floor", dict(hybrid=True, floor=FloorContact()))):
        cost = derivative_cost(**physics)
        print(f"derivative: taut {1e6 * taut:6.2f} us, {label} {1e6 * cost:6.2f} us: "
              f"x{cost / taut:.2f} (target <= 1.5)", flush=True)
    hybrid = "cables: hybrid, floor_contact: {enabled: true}"
    for engine in ("compiled", "drake"):
        a = flight_rate(engine, "", args.duration)
        b = flight_rate(engine, hybrid, args.duration)
        print(f"flight, {engine:8s} engine: taut {a:6.1f} x realtime, hybrid + floor {b:6.1f} x: "
              f"cost x{a / b:.2f} (target <= 1.5)", flush=True)


if __name__ == "__main__":
    main()
