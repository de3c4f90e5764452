"""A sampled region of attraction: hover starts disturbed by growing tilts, recovered or not.

A sweep with a ``region_of_attraction`` section (diagrams/sweeps.yaml) grids one tilt field
(``truth.initial_cable_angle_deg``): at each level, ``samples`` flights from random
directions. A flight **recovered** when it did not crash and ended with its cable and payload
errors (metrics' final_*_error, Psi, docs/outputs.md) at most ``recovered_error``.

The largest level **recovered with 95 % confidence** is the largest at which, and at every
level below it, the 95 % Wilson lower bound of the recovery rate is at least ``rate``.
For example, with 20 flights a level and rate 0.8, that means 20 of 20 recovered (bound
0.839); 19 of 20 gives 0.764.
"""

import os
from dataclasses import dataclass

from .report import wilson_interval


@dataclass
class RegionSettings:
    """What the region-of-attraction analysis reads (a sweep file's section)."""

    parameter: str                 # the gridded tilt field, deg
    recovered_error: float = 0.01  # largest final Psi of a recovered flight
    rate: float = 0.8              # the recovery rate the Wilson lower bound must reach


def region_of_attraction(rows, settings):
    """{levels: [{level, recovered, flown, rate, interval}], largest: level or None} from
    the sweep's rows (dicts), errored samples left out."""
    by_level = {}
    for r in rows:
        if r.get("error") is not None or r.get(settings.parameter) is None:
            continue
        ok = not r["crashed"] and all(
            r.get(m) is not None and r[m] <= settings.recovered_error
            for m in ("final_cable_error", "final_payload_error"))
        level = float(r[settings.parameter])
        got, n = by_level.get(level, (0, 0))
        by_level[level] = (got + ok, n + 1)
    levels, largest, holding = [], None, True
    for level in sorted(by_level):
        got, n = by_level[level]
        low, high = wilson_interval(got, n)
        levels.append(dict(level=level, recovered=got, flown=n, rate=got / n,
                           interval=[low, high]))
        holding = holding and low >= settings.rate
        if holding:
            largest = level
    return dict(levels=levels, largest=largest)


def write_region(output_dir, rows, settings):
    """roa.png and the markdown section (returned, for report.md) of the analysis; returns
    (markdown text, result dict)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    result = region_of_attraction(rows, settings)
    lv = result["levels"]
    if lv:
        fig, ax = plt.subplots(figsize=(6, 3.5), constrained_layout=True)
        x = [d["level"] for d in lv]
        y = [d["rate"] for d in lv]
        err = [[d["rate"] - d["interval"][0] for d in lv],
               [d["interval"][1] - d["rate"] for d in lv]]
        ax.errorbar(x, y, yerr=err, fmt="o-", capsize=3)
        ax.axhline(settings.rate, color="0.6", ls=":")
        if result["largest"] is not None:
            ax.axvline(result["largest"], color="tab:green", ls="--")
        ax.set(xlabel=settings.parameter, ylabel="recovered", ylim=(-0.05, 1.05),
               title="region of attraction (95 % Wilson intervals)")
        fig.savefig(os.path.join(output_dir, "roa.png"), dpi=100)
        plt.close(fig)
    largest = "none" if result["largest"] is None else f"{result['largest']:g}"
    lines = ["", "## Region of attraction", "",
             f"Recovered: not crashed, final cable and payload errors <= "
             f"{settings.recovered_error:g}. Largest `{settings.parameter}` recovered with 95 % "
             f"confidence (Wilson lower bound >= {settings.rate:g} there and below): "
             f"**{largest}**.",
             "", "![region of attraction](roa.png)", "",
             "| level | recovered | rate | 95 % interval |", "|---|---|---|---|"]
    for d in lv:
        lines.append(f"| {d['level']:g} | {d['recovered']} / {d['flown']} | "
                     f"{100 * d['rate']:.0f} % | {100 * d['interval'][0]:.1f} to "
                     f"{100 * d['interval'][1]:.1f} % |")
    return "\n".join(lines) + "\n", result
