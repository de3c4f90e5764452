"""What ``qpdrake identify`` writes: the scenario patch and its report.

The patch is a ``--scenario_text`` (patch.yaml) over the scenario the flights flew: the
measured numbers go into ``system.calibration`` (model/calibration.py) and the link's delay
into the gain design's delays, so ``qpdrake linearize`` / ``simulate`` with it redesign the
gains on the identified model. Scales multiply what the flights' model already believed
(the fits measure the truth over what the ground sent). Only numbers whose interval is
bounded are written; report.md lists every one (old -> new, 95 % interval) and what the
fits warned about, and residuals.png plots each fit's residuals.
"""

import json
import os

import numpy as np

from .estimate import Estimate

# The robust design's delays around the loop's: from the identified command-to-motion
# delay's low end (less 5 ms) to its high end plus the ground's own sampling (below) and
# 20 ms of the link's jitter and what calibration did not fly.
_DELAY_BELOW_S = 0.005
_DELAY_ABOVE_S = 0.02
# The loop's delay beyond the command's: the mocap frame's sample-and-hold and the rates
# differenced over two frames, about 1.5 frames (design/gains.py, design_delay_s).
SAMPLING_FRAMES = 1.5
# The robust design's spread of payload mass and cable length: three standard errors of the
# worse of them, between these.
_SPREAD_RANGE = (0.05, 0.2)


def _fmt(x, unit):
    return f"{x:.5g} {unit}".strip() if unit != "1" else f"{x:.5g}"


def scenario_patch(result, params, design, mocap_rate_hz=100.0):
    """(patch dict for scenario_text, rows [(field, old, new, Estimate)]) from a
    flights.Result on the model ``params`` (SystemParams the flights flew), its ``design``
    (GainDesignSettings) and its mocap's frame rate (Hz)."""
    pooled = result.pooled
    n = params.n
    cal, rows = {}, []

    def bounded(name):
        e = pooled.get(name)
        return e if e is not None and e.bounded else None

    e = bounded("payload.mass")
    if e is not None:
        cal["payload_mass"] = round(e.value, 6)
        rows.append(("system.calibration.payload_mass", params.payload.mass, e.value, e))
    lengths = [bounded(f"cable[{i}].length") for i in range(n)]
    if all(lengths):
        cal["cable_lengths"] = [round(e.value, 5) for e in lengths]
        for i, e in enumerate(lengths):
            rows.append((f"system.calibration.cable_lengths[{i}]", params.cables[i].length,
                         e.value, e))
    scales = [bounded(f"quad[{i}].thrust_scale") for i in range(n)]
    if any(scales):
        new = []
        for i, (q, e) in enumerate(zip(params.quads, scales)):
            new.append(round(q.thrust_scale * (e.value if e else 1.0), 5))
            if e:
                rows.append((f"system.calibration.thrust_scales[{i}]", q.thrust_scale, new[-1],
                             _scaled(e, q.thrust_scale)))
        cal["thrust_scales"] = new
    gains = [[bounded(f"quad[{i}].{a}.gain_scale") for a in ("roll", "pitch", "yaw")]
             for i in range(n)]
    if any(any(row) for row in gains):
        out = []
        for i, row in enumerate(gains):
            out.append([round(e.value, 4) if e else 1.0 for e in row])
            for a, e in zip(("roll", "pitch", "yaw"), row):
                if e:
                    rows.append((f"system.calibration.pid_gain_scales[{i}].{a}", 1.0, e.value, e))
        cal["pid_gain_scales"] = out
    patch = {}
    if cal:
        patch["system"] = {"calibration": cal}
    delay = bounded("link_delay")
    gd = {}
    if delay is not None:
        sampling = SAMPLING_FRAMES / mocap_rate_hz
        loop = delay.value + sampling
        gd["design_delay_s"] = round(loop, 4)
        delays = sorted({round(max(0.0, delay.low - _DELAY_BELOW_S), 4), round(loop, 4),
                         round(delay.high + sampling + _DELAY_ABOVE_S, 4)})
        gd["robust_delays_s"] = delays
        rows.append(("gain_design.design_delay_s", design.design_delay_s, loop,
                     _shifted(delay, sampling)))
        rows.append(("gain_design.robust_delays_s", design.robust_delays_s, delays, delay))
    rel = [e.std / abs(e.value) for e in [bounded("payload.mass"), *lengths] if e]
    if rel:
        spread = float(np.clip(3 * max(rel), *_SPREAD_RANGE))
        gd["robust_spread"] = round(spread, 3)
        rows.append(("gain_design.robust_spread", design.robust_spread, spread, None))
    if gd:
        patch["gain_design"] = gd
    return patch, rows


def _shifted(e, offset):
    """An Estimate plus a known offset (its interval moved with it)."""
    return Estimate(e.name, e.value + offset, e.low + offset, e.high + offset, e.unit, e.std)


def _scaled(e, factor):
    """An Estimate of a ratio times the old value (its interval scaled with it)."""
    return Estimate(e.name, e.value * factor, e.low * factor, e.high * factor, e.unit,
                    e.std * factor)


def _residual_plot(path, residuals):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    k = max(len(residuals), 1)
    fig, ax = plt.subplots(k, 1, figsize=(9, 1.8 * k + 1), squeeze=False,
                           constrained_layout=True)
    for a, r in zip(ax[:, 0], residuals):
        a.plot(r.t, np.asarray(r.residual).reshape(len(r.t), -1), lw=0.7)
        a.set_ylabel(r.unit)
        a.set_title(r.name, fontsize=8)
    ax[-1, 0].set_xlabel("t [s]")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_identification(folder, result, params, design, logs, mocap_rate_hz=100.0):
    """patch.yaml, report.md, estimates.json and residuals.png into ``folder``; returns the
    patch dict. ``logs``: the log files the flights came from (named in the report); the
    rest as scenario_patch takes them."""
    os.makedirs(folder, exist_ok=True)
    patch, rows = scenario_patch(result, params, design, mocap_rate_hz)
    with open(os.path.join(folder, "patch.yaml"), "w") as f:
        # JSON is YAML: one line for --scenario_text, and exact numbers.
        f.write(json.dumps(patch) + "\n")
    est = {name: dict(value=e.value, low=e.low, high=e.high, std=e.std, unit=e.unit)
           for name, e in result.pooled.items()}
    with open(os.path.join(folder, "estimates.json"), "w") as f:
        json.dump(dict(pooled=est, warnings=result.warnings,
                       per_flight=[dict(name=e.name, value=e.value, low=e.low, high=e.high,
                                        unit=e.unit)
                                   for e in result.identification.estimates]), f, indent=2)
    lines = ["# Identification", "", "Flights: " + ", ".join(f"`{p}`" for p in logs), "",
             "## The patch (patch.yaml)", "",
             "| field | old | new | 95 % interval |", "|---|---|---|---|"]
    for field, old, new, e in rows:
        interval = "" if e is None else f"[{e.low:.5g}, {e.high:.5g}]"
        new_text = new if isinstance(new, list) else f"{new:.5g}"
        lines.append(f"| `{field}` | {old} | {new_text} | {interval} |")
    lines += ["", "## Every estimate, pooled over the flights", "",
              "| parameter | estimate | 95 % interval |", "|---|---|---|"]
    for name, e in sorted(result.pooled.items()):
        lines.append(f"| {name} | {_fmt(e.value, e.unit)} | [{e.low:.5g}, {e.high:.5g}] |")
    if result.warnings:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in result.warnings]
    lines += ["", "Residuals of every fit: residuals.png. Apply the patch with "
              "`--scenario_text \"$(cat patch.yaml)\"`.", ""]
    with open(os.path.join(folder, "report.md"), "w") as f:
        f.write("\n".join(lines))
    _residual_plot(os.path.join(folder, "residuals.png"), result.identification.residuals)
    return patch
