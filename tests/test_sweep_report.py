"""The sweep report (qpdrake/sweep/report.py): the Wilson interval against independent
formulations, and a synthetic runs.parquet whose outcomes follow a known rule."""

import math
import re

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.optimize import brentq
from scipy.stats import binomtest

from qpdrake.sweep.report import wilson_interval, write_report

Z = 1.959963984540054
GAIN, LATENCY, MASS = "control.gain_scale", "mocap.latency_frames", "truth.payload_mass_scale"
SCHEMA = pa.schema([
    ("sample", pa.int64()), (GAIN, pa.float64()), (LATENCY, pa.int64()), (MASS, pa.float64()),
    ("crashed", pa.bool_()), ("crash_reason", pa.string()), ("error", pa.string()),
    ("max_cable_error", pa.float64()), ("max_payload_error", pa.float64()),
    ("final_cable_error", pa.float64()), ("final_payload_error", pa.float64()),
    ("min_tension_N", pa.float64()), ("max_tilt_deg", pa.float64()),
    ("duration_s", pa.float64()), ("crash_time_s", pa.float64()),
    ("wall_s", pa.float64()), ("worker", pa.string())])


def rerun(row):
    k = row["sample"]
    return f"qpdrake sweep sweep.yaml --only-sample {k} --out 'runs/s {k}'"


def _wilson_by_root(k, n, z=Z):
    """The interval's ends as the roots of |k/n - p| = z sqrt(p (1 - p) / n) on [0, 1]."""
    p_hat = k / n
    f = lambda p: abs(p_hat - p) - z * math.sqrt(p * (1 - p) / n)
    # p_hat itself is a root when k is 0 or n: bracket the other root just past it
    eps = 1e-12
    low = 0.0 if k == 0 else brentq(f, 0.0, p_hat - eps * (k == n), xtol=1e-15, rtol=1e-15)
    high = 1.0 if k == n else brentq(f, p_hat + eps * (k == 0), 1.0, xtol=1e-15, rtol=1e-15)
    return low, high


@pytest.mark.parametrize("k, n", [(0, 1), (1, 1), (0, 10), (3, 10), (10, 10), (1, 200),
                                  (100, 200), (199, 200), (0, 5000), (4321, 5000)])
def test_wilson_interval_matches_scipy_and_the_root_of_the_score_equation(k, n):
    low, high = wilson_interval(k, n)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert (low, high) == pytest.approx((ci.low, ci.high), abs=1e-12)
    assert (low, high) == pytest.approx(_wilson_by_root(k, n), abs=1e-10)
    assert 0.0 <= low <= k / n <= high <= 1.0


def test_wilson_interval_other_z_and_bad_input():
    # z = 1: the 68.3 % interval, narrower than the 95 % one around the same estimate
    assert wilson_interval(7, 20, z=1.0) == pytest.approx(_wilson_by_root(7, 20, z=1.0),
                                                          abs=1e-10)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    for bad in [(3, 2), (-1, 5), (0, -1)]:
        with pytest.raises(ValueError):
            wilson_interval(*bad)


def synthetic_rows(n=200, seed=7):
    """Grid gain x latency (4 x 5 cells, 10 samples each) with a uniform mass scale: a
    flight crashes when latency >= 3 and gain >= 1.5, or when mass > 1.4; every 37th
    sample (from 5) raises instead."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        gain, latency = [0.5, 1.0, 1.5, 2.0][k % 4], (k // 4) % 5
        mass = float(rng.uniform(0.5, 1.5))
        row = dict.fromkeys(SCHEMA.names)
        row.update(sample=k, **{GAIN: gain, LATENCY: latency, MASS: mass},
                   crashed=False, wall_s=1.0, worker="w0")
        if k % 37 == 5:
            row["error"] = f"RuntimeError: solver diverged at step {k}\nTraceback (...)"
        elif (latency >= 3 and gain >= 1.5) or mass > 1.4:
            row.update(crashed=True, crash_time_s=float(rng.uniform(0.1, 5.0)),
                       crash_reason=f"cable {k % 3} slack for {0.001 * k:.3f} s"
                       if mass <= 1.4 else f"tilt {40 + k % 7} deg")
        else:
            row.update(max_cable_error=float(rng.uniform(0, 0.3)), duration_s=10.0)
        rows.append(row)
    return rows


def write_runs(path, rows, schema=SCHEMA):
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)
    return path


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    rows = synthetic_rows()
    runs = write_runs(tmp / "runs.parquet", rows)
    summary = write_report(runs, tmp / "report", [GAIN, LATENCY, MASS], grids=[GAIN, LATENCY],
                           rerun_command=rerun, title="synthetic sweep")
    return rows, summary, tmp / "report", (tmp / "report" / "report.md").read_text()


def test_counts_and_overall_rate(synthetic):
    rows, summary, _, md = synthetic
    errored = [r for r in rows if r["error"] is not None]
    crashed = [r for r in rows if r["crashed"]]
    assert len(errored) == 6 and 30 < len(crashed) < 90     # the rule really splits them
    won = len(rows) - len(errored) - len(crashed)
    assert (summary["samples"], summary["succeeded"], summary["crashed"], summary["errored"]) \
        == (200, won, len(crashed), 6)
    assert summary["success_rate"] == pytest.approx(won / 194)
    assert summary["success_interval"] == pytest.approx(wilson_interval(won, 194))
    assert "# synthetic sweep" in md and "- errored: 6" in md
    assert f"Success rate: {100 * won / 194:.1f} % over the 194 samples" in md


def test_per_value_rates_of_a_grid_parameter(synthetic):
    rows, summary, _, md = synthetic
    ran = [r for r in rows if r["error"] is None]
    table = summary["by_parameter"][LATENCY]
    assert [g["label"] for g in table] == ["0", "1", "2", "3", "4"]
    for g in table:
        cell = [r for r in ran if r[LATENCY] == int(g["label"])]
        won = sum(not r["crashed"] for r in cell)
        assert (g["succeeded"], g["ran"]) == (won, len(cell))
        assert g["rate"] == pytest.approx(won / len(cell))
        assert g["interval"] == pytest.approx(wilson_interval(won, len(cell)))
        assert f"| {g['label']} | {100 * won / len(cell):.1f} % |" in md
        assert f"| {won} / {len(cell)} |" in md
    # high latency crashes half the gains: its rate is lower than no latency's
    assert table[4]["rate"] < table[0]["rate"] - 0.3


def test_the_uniform_parameter_is_cut_into_five_equal_count_bins(synthetic):
    rows, summary, _, md = synthetic
    masses = np.array([r[MASS] for r in rows if r["error"] is None])
    table = summary["by_parameter"][MASS]
    assert len(table) == 5 and sum(g["ran"] for g in table) == 194
    assert all(abs(g["ran"] - 194 / 5) <= 1 for g in table)
    edges = np.quantile(masses, np.linspace(0, 1, 6))
    assert "edges " + ", ".join(f"{e:.4g}" for e in edges) + "." in md
    # the top bin holds every mass > 1.4 (the crashing ones): its rate is the lowest
    top = masses >= edges[4]
    assert table[4]["ran"] == top.sum()
    assert table[4]["rate"] == min(g["rate"] for g in table)


def test_plots_exist_and_are_pngs(synthetic):
    _, _, out, md = synthetic
    heat = out / "heatmap_control_gain_scale__mocap_latency_frames.png"
    names = [heat.name] + [f"success_{p.replace('.', '_')}.png" for p in (GAIN, LATENCY, MASS)]
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(data) < 2_000_000, name
        assert f"]({name})" in md
    header = heat.read_bytes()[16:24]           # the IHDR chunk: width, height (big-endian)
    width, height = int.from_bytes(header[:4], "big"), int.from_bytes(header[4:], "big")
    assert width >= 300 and height >= 300


def test_worst_flights_are_the_earliest_crashes_with_their_rerun_commands(synthetic):
    rows, summary, _, md = synthetic
    crashed = sorted((r for r in rows if r["crashed"]), key=lambda r: r["crash_time_s"])
    assert summary["worst"] == [r["sample"] for r in crashed[:10]]
    for r in crashed[:10]:
        assert f"rerun: `{rerun(r)}`" in md
    listed = [int(s) for s in re.findall(r"^\d+\. sample (\d+)", md, flags=re.M)]
    assert listed == summary["worst"]


def test_crash_reasons_are_grouped_without_their_numbers(synthetic):
    rows, _, _, md = synthetic
    assert {r["crash_reason"][:7] for r in rows if r["crashed"]} >= {"cable 0", "cable 1",
                                                                    "cable 2"}
    assert "| cable 1 slack" not in md          # the cable's number is a number too
    n = sum(1 for r in rows if r["crashed"] and r["crash_reason"].startswith("cable"))
    assert f"| cable # slack for # s | {n} |" in md
    n = sum(1 for r in rows if r["crashed"] and r["crash_reason"].startswith("tilt"))
    assert f"| tilt # deg | {n} |" in md
    for r in rows:
        if r["error"] is not None:
            assert f"- sample {r['sample']} (" in md
            assert f"`RuntimeError: solver diverged at step {r['sample']}`" in md
    assert "Traceback" not in md


def _row(k, **fields):
    row = dict.fromkeys(SCHEMA.names)
    row.update({"sample": k, "crashed": False, "wall_s": 0.5, "worker": "w1", **fields})
    return row


def test_zero_rows(tmp_path):
    runs = write_runs(tmp_path / "runs.parquet", [])
    s = write_report(runs, tmp_path / "out", [GAIN, MASS], grids=[GAIN, MASS],
                     rerun_command=rerun)
    assert (s["samples"], s["succeeded"], s["crashed"], s["errored"]) == (0, 0, 0, 0)
    assert math.isnan(s["success_rate"]) and s["success_interval"] == (0.0, 1.0)
    assert s["worst"] == [] and s["by_parameter"] == {GAIN: [], MASS: []}
    md = (tmp_path / "out" / "report.md").read_text()
    assert "Success rate: n/a over the 0 samples" in md and "No flight ran." in md
    for name in ["success_control_gain_scale.png", "success_truth_payload_mass_scale.png",
                 "heatmap_control_gain_scale__truth_payload_mass_scale.png"]:
        assert (tmp_path / "out" / name).read_bytes()[:4] == b"\x89PNG"


def test_every_sample_errored(tmp_path):
    rows = [_row(k, **{GAIN: 1.0 + k, LATENCY: k % 2},
                 error=f"ValueError: bad scenario {k}\n  detail") for k in range(12)]
    s = write_report(write_runs(tmp_path / "runs.parquet", rows), tmp_path / "out",
                     [GAIN, LATENCY], grids=[GAIN, LATENCY])
    assert (s["samples"], s["succeeded"], s["crashed"], s["errored"]) == (12, 0, 0, 12)
    assert math.isnan(s["success_rate"]) and s["worst"] == []
    md = (tmp_path / "out" / "report.md").read_text()
    assert md.count("`ValueError: bad scenario") == 12 and "detail" not in md
    assert "No crash." in md and "rerun:" not in md


def test_null_column_string_choice_single_value_and_missing_column(tmp_path):
    schema = SCHEMA.append(pa.field("truth.airframe", pa.string()))
    rows = []
    for k in range(30):
        frame = ["plutox", "crazyflie", "x|y"][k % 3]
        crash = frame == "crazyflie" and k % 2 == 0
        rows.append(_row(k, **{GAIN: 1.0, "truth.airframe": frame}, crashed=crash,
                         crash_time_s=float(30 - k) if crash else None,
                         crash_reason="floor hit" if crash else None,
                         max_cable_error=None if k == 29 else 0.01 * k))
    params = [GAIN, MASS, "truth.airframe", "truth.not_in_file"]
    s = write_report(write_runs(tmp_path / "runs.parquet", rows, schema), tmp_path / "out",
                     params, grids=["truth.airframe", GAIN], rerun_command=rerun)
    by = s["by_parameter"]
    assert [(g["label"], g["succeeded"], g["ran"]) for g in by[GAIN]] == [("1", 25, 30)]
    assert [(g["label"], g["ran"]) for g in by[MASS]] == [("null", 30)]
    assert [(g["label"], g["ran"]) for g in by["truth.not_in_file"]] == [("null", 30)]
    assert [(g["label"], g["succeeded"], g["ran"]) for g in by["truth.airframe"]] == \
        [("crazyflie", 5, 10), ("plutox", 10, 10), ("x|y", 10, 10)]
    # 5 crashes, latest sample first (earliest crash), then the largest cable errors;
    # sample 29's null error goes after every real one, so past the tenth place
    assert s["worst"] == [28, 22, 16, 10, 4] + [27, 26, 25, 24, 23]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| x\\|y | 100.0 % |" in md and "| floor hit | 5 |" in md
    out = tmp_path / "out"
    assert (out / "heatmap_truth_airframe__control_gain_scale.png").stat().st_size > 5_000
    assert (out / "success_truth_not_in_file.png").stat().st_size > 5_000


def test_tied_numeric_values_give_fewer_wider_bins(tmp_path):
    # 21 distinct values, but 30 of 50 samples sit on 1.0: the 0, 20 and 40 % quantiles
    # merge, leaving edges 1, 1.02 (60 %), 1.51 (80 %), 2
    rows = [_row(k, **{MASS: 1.0 if k < 30 else 1.05 + 0.05 * (k - 30)}) for k in range(50)]
    s = write_report(write_runs(tmp_path / "runs.parquet", rows), tmp_path / "out", [MASS])
    table = s["by_parameter"][MASS]
    assert [(g["label"], g["ran"]) for g in table] == \
        [("[1, 1.02)", 30), ("[1.02, 1.51)", 10), ("[1.51, 2]", 10)]


def test_grids_must_be_parameters(tmp_path):
    with pytest.raises(ValueError, match="not among parameters"):
        write_report(write_runs(tmp_path / "runs.parquet", []), tmp_path / "out", [GAIN],
                     grids=[LATENCY])


def test_a_grid_of_many_values_is_reported_per_value(tmp_path):
    """An 11-value latency grid (delay_margin's) keeps one row per cell, each with its own
    rate; the same values as a plain numeric parameter are binned."""
    rows = [_row(k, **{LATENCY: k % 11}, crashed=k % 11 >= 7) for k in range(110)]
    runs = write_runs(tmp_path / "runs.parquet", rows)
    table = write_report(runs, tmp_path / "grid", [LATENCY], grids=[LATENCY])["by_parameter"]
    assert [(g["label"], g["ran"], g["succeeded"]) for g in table[LATENCY]] == \
        [(str(v), 10, 10 if v < 7 else 0) for v in range(11)]
    binned = write_report(runs, tmp_path / "plain", [LATENCY])["by_parameter"][LATENCY]
    assert len(binned) == 5


def test_a_choice_of_many_values_is_reported_per_value(tmp_path):
    """A choice of 12 options (the latency here; a wind seed in rod_robustness) is tabled
    per option, the crashing one standing out, not cut into ranges of options; a choice
    not among the parameters is refused."""
    rows = [_row(k, **{LATENCY: k % 12}, crashed=k % 12 == 5) for k in range(120)]
    runs = write_runs(tmp_path / "runs.parquet", rows)
    table = write_report(runs, tmp_path / "out", [LATENCY],
                         choices=[LATENCY])["by_parameter"][LATENCY]
    assert [(g["label"], g["ran"], g["succeeded"]) for g in table] == \
        [(str(v), 10, 0 if v == 5 else 10) for v in range(12)]
    with pytest.raises(ValueError, match="choices"):
        write_report(runs, tmp_path / "bad", [GAIN], choices=[LATENCY])
