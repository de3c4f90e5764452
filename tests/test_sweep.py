"""Sweeps (qpdrake/sweep): sweep files, sampling, running on Dask, resuming, faults."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pyarrow.parquet as pq
import numpy as np
import pytest

from qpdrake.cli import main
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.sweep.main import DEFAULT_SWEEP_FILE
from qpdrake.flight import fly
from qpdrake.sim.metrics import flight_metrics
from qpdrake.sweep.run import run_sample, run_sweep, sample_text
from qpdrake.sweep.spec import SweepError, load_sweep, nest

SCENARIO = "two_quad_rod_airborne"
TINY = """
tiny:
  samples: 3
  seed: 7
  parameters:
    truth.payload_mass_scale: {uniform: [0.8, 1.2]}
    mocap.latency_frames: {grid: [0, 3]}
    truth.cable_length_scale: {normal: [1.0, 0.05]}
    leader.natural_frequency: {choice: [[1, 1, 1.5], [2, 2, 3]]}
    simulation.duration: {choice: [4.0]}
broken:
  samples: 4
  seed: 1
  parameters:
    truth.cable_length_scale: {choice: [1.0, -1.0]}
    simulation.duration: {choice: [2.0]}
"""
# What differs between two runs of one sample: when and where it ran.
RUN_ONLY = ("wall_s", "flight_wall_s", "worker", "traceback")


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweeps") / "sweeps.yaml"
    path.write_text(TINY)
    return str(path)


def _same(a, b):
    return {k: v for k, v in a.items() if k not in RUN_ONLY} == \
        {k: v for k, v in b.items() if k not in RUN_ONLY}


def test_samples_are_deterministic_and_grids_combine(sweep_file):
    spec = load_sweep(sweep_file, "tiny")
    assert spec.size == 3 * 2
    values = [spec.values(k) for k in range(spec.size)]
    assert values == [load_sweep(sweep_file, "tiny").values(k) for k in range(spec.size)]
    # sample k sits at grid point k // samples; random draws differ from sample to sample
    assert [v["mocap.latency_frames"] for v in values] == [0, 0, 0, 3, 3, 3]
    masses = [v["truth.payload_mass_scale"] for v in values]
    assert all(0.8 <= m <= 1.2 for m in masses) and len(set(masses)) == 6
    assert all(v["leader.natural_frequency"] in ([1, 1, 1.5], [2, 2, 3]) for v in values)
    assert nest(values[0])["truth"]["payload_mass_scale"] == masses[0]
    # --sweep_text lays fields over the entry
    assert load_sweep(sweep_file, "tiny", "{samples: 5}").size == 10
    with pytest.raises(SweepError, match="out of range"):
        spec.values(6)


@pytest.mark.parametrize("body, message", [
    ("{samples: 0, parameters: {a.b: {uniform: [0, 1]}}}", r"\[s\]\.samples: must be a whole"),
    ("{samples: 2, parameters: {a.b: {uniform: [1, 0]}}}", r"a\.b\.uniform: need lo < hi"),
    ("{samples: 2, parameters: {a.b: {normal: [1, -1]}}}", r"a\.b\.normal: the standard"),
    ("{samples: 2, parameters: {a.b: {beta: [1, 2]}}}", r"a\.b: expected one of"),
    ("{samples: 2, parameters: {a..b: {grid: [1]}}}", r"'a\.\.b' is not a scenario field path"),
    ("{samples: 2, parameters: {a.b: {grid: []}}}", r"a\.b\.grid: expected a non-empty list"),
    ("{samples: 2, seeds: 3, parameters: {a.b: {grid: [1]}}}", r"unknown field\(s\) \['seeds'\]"),
    ("{samples: 2}", r"\.parameters: expected a mapping"),
])
def test_bad_sweep_fields_are_named(tmp_path, body, message):
    path = tmp_path / "w.yaml"
    path.write_text(f"s: {body}\n")
    with pytest.raises(SweepError, match=message):
        load_sweep(str(path), "s")


@pytest.mark.parametrize("name, scenario", [
    ("rod_robustness", "two_quad_rod_airborne"), ("rod_robustness", "two_quad_rod"),
    ("triangle_robustness", "three_quad_triangle_airborne"),
    ("delay_margin", "two_quad_rod_airborne"),
    ("region_of_attraction", "two_quad_rod_airborne"),
    ("region_of_attraction", "three_quad_triangle_airborne")])
def test_shipped_sweeps_give_valid_scenarios(name, scenario):
    """Every shipped sweep on the scenarios its description names: 20 of its samples
    (first, last and between) load as valid scenarios, every swept field in place."""
    from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
    from qpdrake.sweep.run import sample_text
    spec = load_sweep(DEFAULT_SWEEP_FILE, name)
    assert spec.size >= 20
    for k in np.unique(np.linspace(0, spec.size - 1, 20).astype(int)):
        loaded = load_scenario(DEFAULT_SCENARIO_FILE, scenario, sample_text(spec, int(k)))
        for path, value in spec.values(int(k)).items():
            got = loaded
            for part in path.split("."):
                got = getattr(got, part)
            if path != "pilot.waypoints":
                assert np.allclose(got, value), (path, got, value)
    if name == "delay_margin":
        assert spec.size == 11 * 4 * 36 and len(spec.grids) == 2


@pytest.fixture(scope="module")
def local(sweep_file, tmp_path_factory):
    """The tiny sweep on the default local cluster (2 worker processes)."""
    out = str(tmp_path_factory.mktemp("local"))
    spec = load_sweep(sweep_file, "tiny")
    rows = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=2, progress=False)
    return out, spec, rows


def test_local_cluster_runs_every_sample_once_as_one_by_one(local):
    out, spec, rows = local
    table = pq.read_table(os.path.join(out, "runs.parquet")).to_pylist()
    assert [r["sample"] for r in table] == list(range(spec.size))
    assert len({r["worker"] for r in table}) == 2            # both workers flew
    assert not any(r["crashed"] or r["error"] for r in table)
    nominal = os.path.join(out, "nominal.yaml")
    for k in (0, spec.size - 1):                             # the same flight, alone, here
        assert _same(run_sample(nominal, SCENARIO, spec, k), rows[k])
    # the swept values are in the row, and reached the flight: sample 3 flown here with its
    # 3 frames of latency taken out flies otherwise (the delay-robust gains make 30 ms no
    # worse on the whole, so which way is not the point)
    assert table[3]["mocap.latency_frames"] == 3
    text = sample_text(spec, 3)
    assert "latency_frames: 3" in text
    scenario = load_scenario(nominal, SCENARIO, text.replace("latency_frames: 3",
                                                             "latency_frames: 0"))
    flight, logs, info = fly(scenario, progress=False)
    without = flight_metrics(flight.layout, flight.params, logs, info)["max_cable_error"]
    assert abs(without - table[3]["max_cable_error"]) > 1e-3 * without


def test_rerun_skips_finished_samples_and_finishes_an_interrupted_one(local, sweep_file,
                                                                      tmp_path):
    out, spec, rows = local
    journal = os.path.join(out, "runs.jsonl")
    before = open(journal).read()
    again = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=1, progress=False)
    assert open(journal).read() == before                    # nothing flown again
    assert all(_same(again[k], rows[k]) for k in rows)
    # Interrupted after two samples, mid-write of a third: the rerun flies the rest only.
    cut = str(tmp_path / "cut")
    os.makedirs(cut)
    for name in ("nominal.yaml", "sweep.json"):
        with open(os.path.join(out, name)) as f, open(os.path.join(cut, name), "w") as g:
            g.write(f.read())
    lines = before.splitlines()
    with open(os.path.join(cut, "runs.jsonl"), "w") as f:
        f.write("\n".join(lines[:2]) + "\n" + lines[2][:40])
    done = {json.loads(line)["sample"] for line in lines[:2]}
    resumed = run_sweep(cut, DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=1, progress=False)
    assert sorted(resumed) == list(range(spec.size))
    assert all(_same(resumed[k], rows[k]) for k in resumed)
    flown = [json.loads(line)["sample"] for line in
             open(os.path.join(cut, "runs.jsonl")).read().splitlines()[3:]]
    assert sorted(flown) == sorted(set(range(spec.size)) - done)
    # Other arguments into the same folder are refused, not mixed in.
    with pytest.raises(Exception, match="holds a sweep with other arguments"):
        run_sweep(cut, DEFAULT_SCENARIO_FILE, SCENARIO, load_sweep(sweep_file, "tiny",
                                                                   "{seed: 8}"),
                  workers=1, progress=False)


def test_a_sample_whose_scenario_is_invalid_is_recorded_with_the_field(sweep_file, tmp_path):
    spec = load_sweep(sweep_file, "broken")
    rows = run_sweep(str(tmp_path), DEFAULT_SCENARIO_FILE, SCENARIO, spec, workers=1,
                     progress=False)
    assert sorted(rows) == list(range(4))
    for k, row in rows.items():
        if row["truth.cable_length_scale"] < 0:
            assert "truth.cable_length_scale: must be a positive number" in row["error"]
            assert not row["crashed"] and row["max_cable_error"] is None
        else:
            assert row["error"] is None and row["max_cable_error"] is not None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args, log):
    return subprocess.Popen([sys.executable, "-m", *args], stdout=log, stderr=subprocess.STDOUT,
                            env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))


def test_real_scheduler_and_workers_on_loopback_survive_a_killed_worker(local, sweep_file,
                                                                        tmp_path):
    """`dask scheduler` and two `dask worker` processes started here on loopback; one worker
    is killed (SIGKILL, by its pid) once the first flights are in: Dask gives its tasks to
    the other, no sample is lost, and every row equals the local cluster's."""
    out_local, spec, rows = local
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = open(tmp_path / "dask.log", "w")
    procs = [_start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                     str(port), "--no-dashboard"], log)]
    try:
        time.sleep(2.0)
        for _ in range(2):
            procs.append(_start(["distributed.cli.dask_worker", address, "--nthreads", "1",
                                 "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"], log))
        out = str(tmp_path / "remote")
        journal = os.path.join(out, "runs.jsonl")
        killed = {}

        def kill_one():
            while not (os.path.exists(journal) and len(open(journal).readlines()) >= 1):
                time.sleep(0.02)
            procs[2].send_signal(signal.SIGKILL)
            killed["at"] = len(open(journal).readlines())

        spec_long = load_sweep(sweep_file, "tiny")
        killer = threading.Thread(target=kill_one, daemon=True)
        killer.start()
        remote = run_sweep(out, DEFAULT_SCENARIO_FILE, SCENARIO, spec_long, scheduler=address,
                           progress=False)
        killer.join(timeout=5)
        assert "at" in killed and killed["at"] < spec_long.size     # killed mid-sweep
        assert procs[2].wait(timeout=5) == -signal.SIGKILL
        assert sorted(remote) == list(range(spec_long.size))
        assert not any(r["error"] for r in remote.values())
        assert all(_same(remote[k], rows[k]) for k in remote)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()


def test_cli_writes_the_report_and_names_bad_arguments(sweep_file, tmp_path, capsys):
    out = str(tmp_path / "cli")
    assert main(["sweep", "--scenario_name", SCENARIO, "--sweep_file", sweep_file,
                 "--sweep_name", "tiny", "--sweep_text", "{samples: 1}", "--workers", "1",
                 "--output_dir", out, "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 2 and summary["succeeded"] == 2
    report = open(os.path.join(out, "report.md")).read()
    assert "qpdrake simulate --scenario_file" in report
    assert main(["sweep", "--scenario_name", SCENARIO, "--sweep_file", sweep_file,
                 "--sweep_name", "nope", "--output_dir", out]) == 2
    assert "no sweep 'nope'" in capsys.readouterr().err


def test_region_of_attraction_finds_the_largest_level_recovered_with_confidence():
    from qpdrake.sweep.roa import RegionSettings, region_of_attraction
    p = "truth.initial_cable_angle_deg"

    def rows(level, recovered, flown):
        return [dict({p: level}, crashed=k >= recovered, error=None,
                     final_cable_error=0.001, final_payload_error=0.002) for k in range(flown)]

    # 20 of 20 (Wilson lower bound 0.839) passes a 0.8 rate, 19 of 20 (0.764) does not;
    # a level above a failed one never counts, however well it did.
    data = rows(5, 20, 20) + rows(10, 20, 20) + rows(15, 19, 20) + rows(20, 20, 20)
    data += [dict({p: 5}, crashed=False, error="ScenarioError: x")]      # left out
    got = region_of_attraction(data, RegionSettings(parameter=p, rate=0.8))
    assert [d["recovered"] for d in got["levels"]] == [20, 20, 19, 20]
    assert got["levels"][0]["flown"] == 20 and got["largest"] == 10
    assert got["levels"][2]["interval"][0] == pytest.approx(0.7639, abs=1e-4)
    # not crashed but not settled is not recovered
    late = [dict(r, final_cable_error=0.5) for r in rows(5, 20, 20)]
    assert region_of_attraction(late, RegionSettings(parameter=p))["largest"] is None


def test_region_of_attraction_section_must_name_a_grid_parameter(tmp_path):
    path = tmp_path / "w.yaml"
    path.write_text("s: {samples: 2, parameters: {truth.initial_cable_angle_deg: "
                    "{uniform: [0, 10]}}, region_of_attraction: "
                    "{parameter: truth.initial_cable_angle_deg}}\n")
    with pytest.raises(SweepError, match=r"region_of_attraction\.parameter: must name one of"):
        load_sweep(str(path), "s")
