"""What the predictive envelope costs: the filter's microseconds per frame, and the realtime
factor a flight keeps with it on.

For the paper's rod and triangle in the air and the hexagon it times, per frame:

* ``filter``: one call of the compiled protect_kernel (control/envelope_filter.py) at a
  state moving at the planned speed with a full-stick command, so every row of the
  prediction is checked and kappa is solved for (the envelope's worst case);
* ``flight on`` and ``flight off``: the scenario's pilot-model flight (its `duration`, the
  compiled engine) with the envelope on and off; their ratio is what the envelope costs a
  whole flight, in the same round.

How (benchmarks/repeat.py): one untimed warm-up of each, then ``--repeats`` interleaved
rounds (5 by default); microseconds, realtime factors and the per-round ratio flight off /
flight on (> 1: the envelope slows it) as median (min-max).

Usage: python benchmarks/bench_envelope.py [--repeats N] [--calls N]
"""

import argparse
import time

import numpy as np

from repeat import (add_repeats, column, interleave, machine_line, ratio, summary,  # benchmarks/
                    timed_loop)

from qpdrake.control.envelope_filter import _compiled_protect, _model_args, out_size, pack_limits
from qpdrake.design.analysis import gains_for
from qpdrake.design.envelope_model import envelope_model
from qpdrake.flight import fly
from qpdrake.scenario import load_scenario

CASES = ("two_quad_rod_airborne", "three_quad_triangle_airborne", "six_quad_hexagon")


def _filter_call(name):
    """A function of no arguments calling the compiled filter once, at the case's worst."""
    scenario = load_scenario(scenario_name=name)
    params = scenario.system.build()
    period = 1.0 / scenario.command_rate_hz
    model = envelope_model(params, gains_for(scenario, params)[0], scenario.envelope,
                           period, scenario.target, scenario.thrust_map, scenario.pac_cac)
    x = model.x_hover.copy()
    x[7 + 7 * params.n] = (1 - scenario.envelope.model_margin) * scenario.envelope.max_speed_mps
    cmd = np.array([0.3, 0.3, 0.0, 1.3 * model.hover_thrust])
    prev = cmd.copy()
    ref = np.full(params.n + 1, -1e9)
    args = _model_args(model)
    lim = pack_limits(scenario.envelope, model, 0.0, period)
    seen, out = np.empty(len(x)), np.empty(out_size(params.n))
    kernel = _compiled_protect()
    return lambda: kernel(cmd, x, prev, True, ref, params.n, *args, lim, seen, out)


def _flight(name, enabled):
    """A function of no arguments flying the case, returning its realtime factor."""
    scenario = load_scenario(scenario_name=name,
                             scenario_text=f"{{envelope: {{enabled: {str(enabled).lower()}}}}}")

    def run():
        start = time.perf_counter()
        flight, logs, info = fly(scenario, progress=False)
        return scenario.simulation.duration / (time.perf_counter() - start)
    return run


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_repeats(parser)
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args()
    print(machine_line())
    print(f"{args.repeats} interleaved rounds after one untimed warm-up of each; median (min-max)")
    measurements = {}
    for name in CASES:
        call = _filter_call(name)
        measurements[f"{name} filter"] = lambda call=call: timed_loop(call, args.calls)
        measurements[f"{name} on"] = _flight(name, True)
        measurements[f"{name} off"] = _flight(name, False)
    samples = interleave(measurements, args.repeats)
    for name in CASES:
        filt = column(samples, f"{name} filter")
        on, off = column(samples, f"{name} on"), column(samples, f"{name} off")
        print(f"{name}: filter {summary(filt)} us a frame; flight {summary(on, '.1f')} x "
              f"realtime on, {summary(off, '.1f')} x off; cost per round (off / on) "
              f"{summary(ratio(off, on))}")


if __name__ == "__main__":
    main()
