"""The main job: the paper's experiments flown in the full nonlinear Diagram (mocap at 100 Hz).

Each scenario is flown once per test session (module fixture); the tests then
read what happened. Corners are the waypoint times where the pilot changes
direction; errors must peak right after them and die out before the next.
"""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from qpdrake.sim.metrics import performance
from qpdrake.flight import write_outputs
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.flight import fly


def _flown(name, tmp_path_factory, text=None):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, name, text)
    flight, logs, info = fly(scenario, progress=False)
    folder = tmp_path_factory.mktemp(name)
    metrics, _ = write_outputs(str(folder), scenario, name, flight, logs, info, replay=False)
    t, X = logs["true_state"]
    psi_q, psi_R, _, _ = performance(flight.layout, flight.params, X)
    corners = [w.time for w in scenario.pilot.waypoints[1:]]
    return dict(metrics=metrics, t=t, psi_q=psi_q.max(axis=1), psi_R=psi_R, corners=corners,
                folder=folder)


# The paper's simulation had no air: its corner-to-corner decay is checked on that model.
VACUUM = "{system: {air_drag: false}}"


@pytest.fixture(scope="module")
def rod(tmp_path_factory):
    return _flown("two_quad_rod_airborne", tmp_path_factory, VACUUM)


@pytest.fixture(scope="module")
def triangle(tmp_path_factory):
    return _flown("three_quad_triangle_airborne", tmp_path_factory, VACUUM)


@pytest.mark.parametrize("name", ["two_quad_rod_airborne", "three_quad_triangle_airborne"])
def test_in_air_the_errors_settle_to_a_small_lag_on_each_leg(name, tmp_path_factory):
    """With the air's drag (the default), a payload moving at a steady speed is pushed back
    by it, so between corners the errors settle to a small steady lag instead of to
    nothing: still peaking at the corners, then below 20 % of the peak and Psi_R 1.5e-3
    (a 3 deg lag; the rod's, measured 1.1e-3, is the larger: the delay-robust default gains
    hold its attitude more softly than the single-model design's 0.4e-3)."""
    run = _flown(name, tmp_path_factory)
    assert not run["metrics"]["crashed"]
    _check_corners(run, fraction=0.2)
    t, corners = run["t"], run["corners"]
    for c, end in zip(corners, corners[1:] + [t[-1]]):
        assert run["psi_R"][(t >= c + 4.0) & (t < end)].max() < 1.5e-3


def _check_corners(run, fraction=0.1, peak_window=3.0, settle=4.0):
    """Each error peaks within peak_window s after a corner, and is below `fraction` of that
    peak from `settle` s after the corner until the next corner (or the end)."""
    t = run["t"]
    corners = run["corners"]
    ends = corners[1:] + [t[-1]]
    for name in ("psi_q", "psi_R"):
        psi = run[name]
        global_peak_t = t[np.argmax(psi)]
        assert any(0 <= global_peak_t - c <= peak_window for c in corners), (name, global_peak_t)
        for c, end in zip(corners, ends):
            peak = psi[(t >= c) & (t <= c + peak_window)].max()
            later = psi[(t >= c + settle) & (t < end)]
            assert later.max() < fraction * peak, (name, c, later.max() / peak)


def test_two_quad_rod_flies_like_the_paper(rod):
    m = rod["metrics"]
    assert not m["crashed"], m["crash_reason"]
    # The follower trails the leader by the strip's length along e1, level in e2-e3
    # (the leader holds the +e1 end, so follower minus leader is -0.60 m in e1).
    np.testing.assert_allclose(m["leader_follower_offset_m"][0], [-0.60, 0.0, 0.0],
                               atol=0.005)               # measured 1.0 mm off
    assert "uncontrollable" in m["payload_error_note"]
    # The strip settles to 10 % of each corner's peak in 4.07 s with the default (delay-robust)
    # gains, 3.6 s with the single-model design; test_robust_gains.py holds the ratio to 1.25.
    _check_corners(rod, settle=4.5)
    for name in ("metrics.json", "trajectory.npz", "positions.png", "errors.png",
                 "attitudes.png", "path3d.png", "tensions.png", "diagram.dot",
                 "scenario.yaml"):
        assert (rod["folder"] / name).exists(), name
    # With Graphviz the picture is drawn; without it the run says so in the metrics.
    if shutil.which("dot"):
        assert (rod["folder"] / "diagram.svg").read_text().lstrip().startswith(("<?xml", "<svg"))
    else:
        assert "Graphviz" in m["diagram_note"]
    log = np.load(rod["folder"] / "trajectory.npz")
    assert log["true_state"].shape == (len(log["t"]), len(log["state_names"]))


def test_uncontrolled_rod_fails(rod, tmp_path_factory):
    """PAC/CAC off: the paper's hardware crashed. Report what the physics does here."""
    bad = _flown("two_quad_rod_uncontrolled", tmp_path_factory)
    m, good = bad["metrics"], rod["metrics"]
    if m["crashed"]:
        assert m["crash_reason"]
        return
    # Not crashed: then its oscillations do not decay. The rod swings round behind the
    # leader like a trailer (its yaw is left to itself) and the cables keep swinging.
    assert m["final_cable_error"] >= 10 * good["final_cable_error"], (m, good)
    assert m["final_payload_error"] >= 10 * good["final_payload_error"], (m, good)


def test_three_quad_triangle_errors_peak_at_corners_and_decay(triangle):
    m = triangle["metrics"]
    assert not m["crashed"], m["crash_reason"]
    _check_corners(triangle)
    assert m["min_tension_N"] > 0


def test_malformed_scenario_writes_nothing(tmp_path):
    out = tmp_path / "out"
    for text, field in [("{simulation: {duratoin: 3}}", "simulation.duratoin"),
                        ("{system: {preset: custom, custom: {payload: {mass: -1, "
                         "attachment_points: [[0, 0, 0]]}, quads: [{}], cables: [{}]}}}",
                         "system.custom.payload.mass"),
                        ("{simulation: {duration: fast}}", "simulation.duration")]:
        result = subprocess.run([sys.executable, "-m", "qpdrake.cli", "simulate",
                                 "--scenario_name", "two_quad_rod_airborne", "--scenario_text", text,
                                 "--output_dir", str(out)], capture_output=True, text=True)
        assert result.returncode == 2 and field in result.stderr, result.stderr
        assert not out.exists()


def test_recorded_flight_replays_exactly(tmp_path):
    """Record the leader's commands of a pilot-model flight, replay them: same flight."""
    from qpdrake.pilot.human_input import read_recorded_input, write_recorded_input
    short = "{simulation: {duration: 6.0}}"
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", short)
    _, logs, _ = fly(scenario, progress=False)
    t_cmd, commands = logs["commands"]
    # The ground samples its inputs at tau_j = j T + offset (T = 10 ms) and the drones hold
    # what it sent; the log row at t_k = k T (k >= 1) shows the command sampled at
    # tau_(k-1) = t_k - T + offset. The compiled engine samples at the frame (offset 0;
    # the answer reaches the drones compute_delay_s later), the Drake engine's link at
    # offset compute_delay_s. Record each row a little before the tick that sent it, so
    # the replayed link samples exactly the same commands.
    T = 1.0 / scenario.command_rate_hz
    delay = scenario.compute_delay_s if scenario.simulation.engine == "drake" else 0.0
    path = tmp_path / "sticks.csv"
    if delay > 0:
        sent_times = np.concatenate([[0.0], t_cmd[1:] - T + delay - 0.1 * T])
        sent = commands[:, :4]
    else:       # row 1 was sampled at t = 0 itself, so it is the first recorded row
        sent_times = np.concatenate([[0.0], t_cmd[2:] - T - 0.1 * T])
        sent = commands[1:, :4]
    write_recorded_input(path, sent_times, sent)
    times, back = read_recorded_input(path)
    np.testing.assert_array_equal(back, sent)
    replay = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne",
                           "{simulation: {duration: 6.0}, pilot: {kind: recorded, "
                           f"recorded_file: '{path}'}}}}")
    _, logs2, _ = fly(replay, progress=False)
    X1, X2 = logs["true_state"][1], logs2["true_state"][1]
    assert X1.shape == X2.shape
    moved = np.max(np.abs(X1[:, :3] - X1[0, :3]))
    assert moved > 0.1                                  # the flight went somewhere
    assert np.max(np.abs(X1 - X2)) < 1e-6, np.max(np.abs(X1 - X2))


def test_bad_recording_names_row_and_column(tmp_path):
    from qpdrake.pilot.human_input import RecordedInputError, read_recorded_input
    path = tmp_path / "bad.csv"
    path.write_text("t,roll,pitch,yaw,thrust\n0,0,0,0,0.6\n0.01,0,abc,0,0.6\n")
    with pytest.raises(RecordedInputError, match=r"bad.csv:3: column pitch"):
        read_recorded_input(path)
    path.write_text("t,roll,pitch,yaw,thrust\n0,0,0,0,0.6\n0,0,0,0,0.6\n")
    with pytest.raises(RecordedInputError, match="times must increase"):
        read_recorded_input(path)
    with pytest.raises(RecordedInputError, match="header"):
        path.write_text("time,roll\n")
        read_recorded_input(path)
