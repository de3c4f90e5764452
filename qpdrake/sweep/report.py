"""The sweep's report: success rates with Wilson intervals, overall and against each swept
parameter, crash reasons, errored samples and the worst flights, from runs.parquet.

    summary = write_report("runs.parquet", "report/", ["truth.payload_mass_scale"],
                           rerun_command=lambda row: f"qpdrake sweep --only {row['sample']}")

A sample that raised (``error`` set) is neither a success nor a crash: it is counted and
listed on its own and left out of every rate.
"""

import math
import os
import re

import numpy as np
import pyarrow.parquet as pq

Z95 = 1.959963984540054    # the standard normal's 97.5 % quantile: a two-sided 95 % interval
MAX_DISTINCT = 8           # a numeric parameter with more distinct values is binned ...
BINS = 5                   # ... into this many equal-count bins
MAX_WORST = 10
MAX_ERRORS_LISTED = 50     # a sweep whose every sample raised should not list thousands


def wilson_interval(successes, n, z=Z95):
    """Wilson score interval (low, high), both in [0, 1], for ``successes`` out of ``n``
    Bernoulli trials; z is the normal quantile (the default gives 95 %). n = 0: (0.0, 1.0)."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes}, {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2n = z * z / n
    center = (p + z2n / 2) / (1 + z2n)
    half = z / (1 + z2n) * math.sqrt(p * (1 - p) / n + z2n / (4 * n))
    # At k = 0 or n the closed form touches 0 or 1 exactly; rounding must not step past it.
    low = 0.0 if successes == 0 else max(0.0, center - half)
    high = 1.0 if successes == n else min(1.0, center + half)
    return low, high


def _is_null(v):
    return v is None or (isinstance(v, float) and math.isnan(v))


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _order(v):
    # Mixed columns (a choice of numbers and strings) still sort: numbers first.
    return (0, v, "") if _is_number(v) or isinstance(v, bool) else (1, 0, str(v))


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return "null" if v is None else str(v)


def _pct(x):
    return "n/a" if _is_null(x) else f"{100 * x:.1f} %"


def _code(text):
    """A Markdown code span around text, fenced longer than any backtick run inside it."""
    ticks = "`" * (1 + max((len(r) for r in re.findall("`+", text)), default=0))
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{ticks}{pad}{text}{pad}{ticks}"


def _cell(text):
    return text.replace("|", "\\|")


def _filename(name):
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


def _grouping(values, per_value=False):
    """(labels, each value's group index, bin edges or None): per distinct value, or
    BINS equal-count bins (quantile edges) for a numeric parameter with more than
    MAX_DISTINCT distinct values unless ``per_value`` (a grid's values are its cells, a
    choice's its options);
    null values form a last group "null"."""
    present = [v for v in values if not _is_null(v)]
    distinct = sorted(set(present), key=_order)
    edges = None
    if (not per_value and present and all(_is_number(v) for v in present)
            and len(distinct) > MAX_DISTINCT):
        # Ties can merge quantiles; fewer, wider bins then, never empty ones.
        edges = np.unique(np.quantile(np.asarray(present, float), np.linspace(0, 1, BINS + 1)))
        last = len(edges) - 2
        labels = [f"[{_fmt(float(a))}, {_fmt(float(b))}{']' if i == last else ')'}"
                  for i, (a, b) in enumerate(zip(edges[:-1], edges[1:]))]
        inner = edges[1:-1]

        def key(v):
            return int(np.searchsorted(inner, float(v), side="right"))
    else:
        labels = [_fmt(v) for v in distinct]
        key = {v: i for i, v in enumerate(distinct)}.__getitem__
    if len(present) < len(values):
        labels.append("null")
    index = [len(labels) - 1 if _is_null(v) else key(v) for v in values]
    return labels, index, edges


def _rates(labels, index, ok):
    """One dict per group: label, succeeded, ran, rate, interval (fractions)."""
    out = []
    for g, label in enumerate(labels):
        ran = sum(1 for i in index if i == g)
        won = sum(1 for i, s in zip(index, ok) if i == g and s)
        out.append({"label": label, "succeeded": won, "ran": ran,
                    "rate": won / ran if ran else math.nan,
                    "interval": wilson_interval(won, ran)})
    return out


def _plot_success(plt, path, param, groups):
    fig, ax = plt.subplots(figsize=(6, 4))
    if groups:
        x = np.arange(len(groups))
        rate = np.array([g["rate"] for g in groups])
        low, high = np.array([g["interval"] for g in groups]).T
        ax.errorbar(x, rate, yerr=[rate - low, high - rate], fmt="o", capsize=4)
        for xi, g in zip(x, groups):
            ax.annotate(f"n={g['ran']}", (xi, g["interval"][1]), textcoords="offset points",
                        xytext=(0, 4), ha="center", fontsize=8)
        ax.set_xticks(x, [g["label"] for g in groups], rotation=30 if len(groups) > 4 else 0)
    else:
        ax.text(0.5, 0.5, "no sample ran without error", ha="center", transform=ax.transAxes)
    ax.set_ylim(-0.05, 1.12)
    ax.set_xlabel(param)
    ax.set_ylabel("success rate (95 % Wilson interval)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_heatmap(plt, path, names, groupings, ok):
    (la, ia, _), (lb, ib, _) = groupings
    won, ran = np.zeros((len(lb), len(la))), np.zeros((len(lb), len(la)))
    for a, b, s in zip(ia, ib, ok):
        ran[b, a] += 1
        won[b, a] += s
    rate = np.divide(won, ran, out=np.full_like(won, np.nan), where=ran > 0)
    fig, ax = plt.subplots(figsize=(1.2 * len(la) + 2.5, 0.8 * len(lb) + 2))
    if not (la and lb):
        ax.text(0.5, 0.5, "no sample ran without error", ha="center", transform=ax.transAxes)
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return
    image = ax.imshow(np.ma.masked_invalid(rate), vmin=0, vmax=1, cmap="RdYlGn",
                      origin="lower", aspect="auto")
    for b in range(len(lb)):
        for a in range(len(la)):
            text = "no run" if ran[b, a] == 0 else f"{rate[b, a]:.2f}\nn={int(ran[b, a])}"
            ax.text(a, b, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(la)), la)
    ax.set_yticks(range(len(lb)), lb)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    fig.colorbar(image, ax=ax, label="success rate")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _strip_numbers(reason):
    if reason is None:
        return "(no reason given)"
    return re.sub(r"\d+(?:\.\d+)?|\.\d+", "#", reason)


def _worst(rows, outcome):
    """Up to MAX_WORST row indices: crashes by earliest crash time, then the samples that
    did not crash by largest max_cable_error (nulls last within each, ties by sample)."""
    def by(field, sign):
        def key(i):
            v = rows[i].get(field)
            sample = rows[i]["sample"]
            return (1, 0.0, sample) if _is_null(v) else (0, sign * v, sample)
        return key
    crashed = sorted((i for i, o in enumerate(outcome) if o == "crashed"),
                     key=by("crash_time_s", 1))
    rest = sorted((i for i, o in enumerate(outcome) if o == "succeeded"),
                  key=by("max_cable_error", -1))
    return (crashed + rest)[:MAX_WORST]


def _swept(row, parameters):
    return ", ".join(f"{p}={_fmt(row.get(p))}" for p in parameters)


def write_report(runs_path, output_dir, parameters, grids=(), rerun_command=None,
                 title="sweep", choices=()):
    """Write report.md, success_<param>.png per parameter and, with two or more grid
    parameters, heatmap_<a>__<b>.png for the first two, into output_dir (created).

    runs_path: runs.parquet, one row per sample (columns: sample, the swept field
    paths, crashed, crash_reason, error, metrics in SI units: s, N, deg). parameters: the
    swept field paths in order; grids: those of them that are grid parameters; choices:
    those that are choice parameters (like grids, tabled per value however many: their
    values are options, a wind seed say, and a range of them means nothing);
    rerun_command(row dict) -> the shell command rerunning that sample alone, or None.
    Returns a dict: samples, succeeded, crashed, errored (counts), success_rate (fraction
    of the samples that ran without error; nan if none did), success_interval (its 95 %
    Wilson interval), worst (sample ids, worst first) and by_parameter (parameter -> list
    of {label, succeeded, ran, rate, interval}, the report's table rows).
    """
    import matplotlib
    matplotlib.use("Agg")     # files only: no display, and safe off the main thread
    import matplotlib.pyplot as plt

    parameters, grids, choices = list(parameters), list(grids), list(choices)
    for name, given in (("grids", grids), ("choices", choices)):
        unknown = [g for g in given if g not in parameters]
        if unknown:
            raise ValueError(f"write_report: {name} {unknown} are not among parameters")
    os.makedirs(output_dir, exist_ok=True)
    rows = pq.read_table(runs_path).to_pylist()
    outcome = ["errored" if not _is_null(r.get("error"))
               else "crashed" if r.get("crashed") else "succeeded" for r in rows]
    counts = {o: outcome.count(o) for o in ("succeeded", "crashed", "errored")}
    ran = [i for i, o in enumerate(outcome) if o != "errored"]
    ok = [outcome[i] == "succeeded" for i in ran]
    n_ran = len(ran)
    rate = counts["succeeded"] / n_ran if n_ran else math.nan
    interval = wilson_interval(counts["succeeded"], n_ran)

    md = [f"# {title}", "",
          f"- samples: {len(rows)}", f"- succeeded: {counts['succeeded']}",
          f"- crashed: {counts['crashed']}",
          f"- errored: {counts['errored']} (raised: neither a success nor a crash, "
          "left out of every rate)", "",
          f"Success rate: {_pct(rate)} over the {n_ran} samples that ran without error "
          f"(95 % Wilson interval {_pct(interval[0])} to {_pct(interval[1])}).", "",
          "## Success rate against each parameter", ""]
    by_parameter, groupings = {}, {}
    for p in parameters:
        labels, index, edges = _grouping([rows[i].get(p) for i in ran],
                                         p in grids or p in choices)
        groups = _rates(labels, index, ok)
        by_parameter[p], groupings[p] = groups, (labels, index, edges)
        md += [f"### {_code(p)}" + (" (grid)" if p in grids else ""), ""]
        if edges is not None:
            md += [f"{len(edges) - 1} equal-count bins, edges "
                   + ", ".join(_fmt(float(e)) for e in edges) + ".", ""]
        md += ["| value | success rate | 95 % interval | succeeded / ran |",
               "|---|---|---|---|"]
        md += [f"| {_cell(g['label'])} | {_pct(g['rate'])} | {_pct(g['interval'][0])} to "
               f"{_pct(g['interval'][1])} | {g['succeeded']} / {g['ran']} |" for g in groups]
        png = f"success_{_filename(p)}.png"
        _plot_success(plt, os.path.join(output_dir, png), p, groups)
        md += ["", f"![success rate against {p}]({png})", ""]

    if len(grids) >= 2:
        a, b = grids[:2]
        png = f"heatmap_{_filename(a)}__{_filename(b)}.png"
        _plot_heatmap(plt, os.path.join(output_dir, png), (a, b),
                      (groupings[a], groupings[b]), ok)
        md += [f"## Success rate on the grid {_code(a)} x {_code(b)}", "",
               f"![success rate on {a} x {b}]({png})", ""]

    reasons = {}
    for r, o in zip(rows, outcome):
        if o == "crashed":
            reasons.setdefault(_strip_numbers(r.get("crash_reason")), []).append(r["sample"])
    md += ["## Crash reasons", ""]
    if reasons:
        md += ["| reason (numbers as #) | crashes | first samples |", "|---|---|---|"]
        md += [f"| {_cell(k)} | {len(v)} | {', '.join(map(str, v[:5]))} |"
               for k, v in sorted(reasons.items(), key=lambda kv: (-len(kv[1]), kv[0]))]
    else:
        md.append("No crash.")

    errored = [r for r, o in zip(rows, outcome) if o == "errored"]
    md += ["", "## Errored samples", ""]
    md += [f"- sample {r['sample']} ({_swept(r, parameters)}): "
           + _code((str(r["error"]).strip().splitlines() or ["(empty message)"])[0])
           for r in errored[:MAX_ERRORS_LISTED]] or ["None."]
    if len(errored) > MAX_ERRORS_LISTED:
        md.append(f"- ... and {len(errored) - MAX_ERRORS_LISTED} more")

    worst = _worst(rows, outcome)
    md += ["", "## Worst flights", "",
           "Crashes first, earliest first; then the largest max_cable_error.", ""]
    for rank, i in enumerate(worst, 1):
        r = rows[i]
        if outcome[i] == "crashed":
            what = f"crashed at {_fmt(r.get('crash_time_s'))} s: {r.get('crash_reason')}"
        else:
            what = f"succeeded, max_cable_error {_fmt(r.get('max_cable_error'))}"
        md.append(f"{rank}. sample {r['sample']} ({_swept(r, parameters)}): {what}")
        if rerun_command is not None:
            # a nested item: its own line under the flight, whatever the rank's width
            md.append(f"    - rerun: {_code(rerun_command(r))}")
    if not worst:
        md.append("No flight ran.")
    with open(os.path.join(output_dir, "report.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    return {"samples": len(rows), **counts, "success_rate": rate,
            "success_interval": tuple(float(x) for x in interval),
            "worst": [rows[i]["sample"] for i in worst], "by_parameter": by_parameter}


# The any_pilot sweep's verdict (diagrams/sweeps.yaml): a flight breaks a limit when its
# centre of mass goes more than SPEED_TOLERANCE over a speed limit, the leader is asked to
# lean past the lean limit, the payload loses more than FLOOR_TOLERANCE_M of the floor
# clearance it had reached, or any body leaves the geofence.
SPEED_TOLERANCE = 0.1
FLOOR_TOLERANCE_M = 0.01


def limits_section(rows, envelope):
    """(markdown, summary dict) of how near the flights came to the envelope's limits
    (EnvelopeSettings ``envelope``) and how many broke one (SPEED_TOLERANCE above)."""
    ran = [r for r in rows if _is_null(r.get("error")) and r.get("max_com_speed_mps") is not None]
    lean = math.degrees(envelope.lean_limit())
    checks = [("speed", "max_com_speed_mps", (1 + SPEED_TOLERANCE) * envelope.max_speed_mps,
               "m/s"),
              ("climb", "max_climb_mps", (1 + SPEED_TOLERANCE) * envelope.max_climb_mps, "m/s"),
              ("sink", "max_sink_mps", (1 + SPEED_TOLERANCE) * envelope.max_sink_mps, "m/s"),
              ("lean asked", "max_lean_asked_deg", lean + 1e-9, "deg"),
              ("floor clearance lost", "floor_clearance_lost_m", FLOOR_TOLERANCE_M, "m"),
              ("outside the geofence", "geofence_excess_m", 0.0, "m")]
    md = ["", "## Envelope limits", "",
          f"Over the {len(ran)} flights that ran: a limit is broken by a centre of mass more "
          f"than {round(100 * SPEED_TOLERANCE)} % over a speed limit, a lean asked past "
          f"{lean:.2f} deg, more than {100 * FLOOR_TOLERANCE_M:g} cm of the floor clearance "
          "lost, or a body outside the geofence.", "",
          "| limit | bound | largest reached | flights over it | first samples |",
          "|---|---|---|---|---|"]
    summary, broken = {}, set()
    for name, column, bound, unit in checks:
        values = [(r.get(column), r["sample"]) for r in ran if r.get(column) is not None]
        over = [k for v, k in values if v > bound]
        broken.update(over)
        largest = max((v for v, _ in values), default=None)
        summary[name] = dict(bound=bound, largest=largest, over=len(over))
        md.append(f"| {name} | {_fmt(bound)} {unit} | {_fmt(largest)} {unit} | {len(over)} | "
                  f"{', '.join(map(str, over[:5])) or '-'} |")
    tilt = [r.get("max_leader_tilt_deg") for r in ran if r.get("max_leader_tilt_deg") is not None]
    rate = [r.get("max_payload_rate_deg_s") for r in ran
            if r.get("max_payload_rate_deg_s") is not None]
    md += ["", f"Flights breaking any limit: **{len(broken)}** of {len(ran)}. The leader flew "
           f"a tilt of at most {_fmt(max(tilt, default=None))} deg (its onboard loop's answer "
           f"to the lean asked); the payload turned at most {_fmt(max(rate, default=None))} "
           f"deg/s about one of its axes (the envelope's {envelope.max_payload_rate_deg_s:g} "
           "deg/s keeps the prediction's model valid and is not a limit of the verdict).", ""]
    summary["broken"] = len(broken)
    return "\n".join(md), summary
