"""The default gains hold on the lab's link: the robust multi-model design (issue 16, part 3).

Every check flies or linearizes the default design against the single-model design it
replaced (``gain_design: {models: single}``, refined for 30 ms), in the same run.
"""

import dataclasses

import numpy as np
import pytest

from qpdrake.control.follower import error_gain
from qpdrake.control.loop import build_closed_loop
from qpdrake.design.analysis import gains_for
from qpdrake.design.full_loop import linearize_closed_loop, linearize_vehicles
from qpdrake.design.loop_design import refinement_problem
from qpdrake.design.robust_design import design_points
from qpdrake.flight import fly
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario
from qpdrake.sim.metrics import performance
from qpdrake.resolve import resolve

ROD, TRIANGLE = "two_quad_rod_airborne", "three_quad_triangle_airborne"
SINGLE = "{gain_design: {models: single}}"


def _scenario(name, text=""):
    return load_scenario(DEFAULT_SCENARIO_FILE, name, text or None)


def _gains(name, text=""):
    scenario = _scenario(name, text)
    return gains_for(scenario, scenario.system.build())


def test_robust_design_is_hurwitz_on_every_design_point():
    """Each design point's loop (delay as its Pade model, perturbed mechanism) is Hurwitz
    with the design margin, by a plain eigenvalue solve of the whole matrix; the zero-delay
    points also by Drake's linearization of the nonlinear loop built on that mechanism.
    The single-model design fails the same check at 80 ms, so the check can fail."""
    scenario = _scenario(ROD)
    params = scenario.system.build()
    gains, report = gains_for(scenario, params)
    single, _ = _gains(ROD, SINGLE)
    points = design_points(params, scenario.gain_design)
    assert len(points) == 15 and len(report["robust"]["models"]) == 15
    for p in points:
        settings = dataclasses.replace(scenario.gain_design, design_delay_s=p.delay_s)
        A, B, C, *_ = refinement_problem(scenario, gains, p.params, settings)
        worst = {}
        for label, g in (("robust", gains), ("single", single)):
            K = error_gain(g, params.n)
            worst[label] = np.max(np.linalg.eigvals(A - B @ K @ C).real)
        assert worst["robust"] < -0.05, (p.label, worst)
        if p.delay_s == 0.08 and p.label.endswith("nominal"):
            assert worst["single"] > 0, (p.label, worst)
        if p.delay_s == 0:
            loop = build_closed_loop(scenario, p.params, gains)
            A_loop, _ = linearize_closed_loop(loop, scenario.target)
            dec = linearize_vehicles(p.params, scenario.target).decomposition
            assert np.max(np.linalg.eigvals(dec.restrict(A_loop)).real) < -0.05, p.label


def _angles(flight, X):
    """The largest of the cable angles and the payload's attitude error, deg, per frame."""
    psi_q, psi_R, _, _ = performance(flight.layout, flight.params, X)
    return np.degrees(np.arccos(np.clip(1.0 - np.column_stack([psi_q, psi_R]), -1, 1))).max(axis=1)


# Measured, 0 to 60 ms of latency: the largest angle of the flight 8.17 to 8.60 deg (rod) and
# 6.11 to 6.60 deg (triangle), growing ~0.15 deg per 20 ms; within 1 deg for good from
# 4.84-4.88 s (rod) and 2.73-2.89 s (triangle) after the last waypoint.
PEAK_DEG = {ROD: 9.5, TRIANGLE: 7.5}
SETTLED_AFTER_S = {ROD: 6.0, TRIANGLE: 4.0}


@pytest.mark.parametrize("name", [ROD, TRIANGLE])
def test_default_gains_fly_0_to_60_ms_of_mocap_latency(name):
    """0, 20, 40 and 60 ms of mocap latency on top of the loop's own: the pilot model's
    square does not crash, no cable or payload angle passes PEAK_DEG, and after the last
    waypoint every one settles within 1 deg in SETTLED_AFTER_S and stays there for the 5 s
    after that. The single-model design crashes at 60 ms on the same flight."""
    gains, _ = _gains(name)
    single, _ = _gains(name, SINGLE)
    for frames in (0, 2, 4, 6):
        last = _scenario(name).pilot.waypoints[-1].time
        scenario = _scenario(name, "{mocap: {latency_frames: %d}, simulation: {duration: %g}}"
                             % (frames, last + SETTLED_AFTER_S[name] + 5.0))
        flight, logs, info = fly(resolve(scenario, gains=gains), progress=False)
        assert not info["crashed"], (frames, info["crash_reason"])
        t, X = logs["true_state"]
        angle = _angles(flight, X)
        outside = t[angle > 1.0]
        print(f"{name}, {10 * frames} ms: largest angle {angle.max():.2f} deg, within 1 deg "
              f"from {outside[-1] - last:.2f} s after the last waypoint")
        assert angle.max() < PEAK_DEG[name], (frames, angle.max())
        settled = t >= last + SETTLED_AFTER_S[name]
        assert angle[settled].max() < 1.0, (frames, angle[settled].max())
    scenario = _scenario(name, "{mocap: {latency_frames: 6}}")
    assert fly(resolve(scenario, gains=single), progress=False)[2]["crashed"]


def _recovery_time(name, gains):
    """s until every cable and the payload stay within 1 deg of hover, from a hover with
    every cable tilted by 10 deg and the payload by 5 deg."""
    scenario = _scenario(name, "{pilot: {waypoints: []}, simulation: {duration: 15.0}, "
                         "truth: {initial_cable_angle_deg: 10, initial_payload_angle_deg: 5, "
                         "seed: 3}}")
    flight, logs, info = fly(resolve(scenario, gains=gains), progress=False)
    assert not info["crashed"], info["crash_reason"]
    t, X = logs["true_state"]
    angle = _angles(flight, X)
    assert angle[0] > 9.0                    # the start really is disturbed
    outside = np.nonzero(angle > 1.0)[0]
    assert outside[-1] < len(t) - 1          # it settles within the flight
    return float(t[outside[-1] + 1])


def _corner_settling(name, gains):
    """The paper's square (vacuum, as the paper): for the cables (worst Psi_q) and the
    payload (Psi_R), the longest time after a corner until the error stays below 10 % of
    that leg's peak, s."""
    scenario = _scenario(name, "{system: {air_drag: false}}")
    flight, logs, info = fly(resolve(scenario, gains=gains), progress=False)
    assert not info["crashed"], info["crash_reason"]
    t, X = logs["true_state"]
    psi_q, psi_R, _, _ = performance(flight.layout, flight.params, X)
    corners = [w.time for w in scenario.pilot.waypoints[1:]]
    out = {}
    for what, psi in (("cables", psi_q.max(axis=1)), ("payload", psi_R)):
        worst = 0.0
        for c, end in zip(corners, corners[1:] + [t[-1]]):
            leg = (t >= c) & (t < end)
            above = np.nonzero(leg & (psi > 0.1 * psi[leg].max()))[0]
            assert t[above[-1]] < end - 0.5      # it settles within the leg
            worst = max(worst, float(t[above[-1]]) - c)
        out[what] = worst
    return out


@pytest.mark.parametrize("name", [ROD, TRIANGLE])
def test_robust_gains_settle_within_1_25x_of_the_single_design(name):
    """At zero latency, measured on both designs in this run: recovering from a disturbed
    hover, and settling after the paper square's corners, cables and payload."""
    robust, single = _gains(name)[0], _gains(name, SINGLE)[0]
    times = dict(recovery=(_recovery_time(name, robust), _recovery_time(name, single)))
    corners = _corner_settling(name, robust), _corner_settling(name, single)
    for what in ("cables", "payload"):
        times[f"corner, {what}"] = (corners[0][what], corners[1][what])
    print(name, {k: f"{r:.2f} s robust, {s:.2f} s single" for k, (r, s) in times.items()})
    for what, (r, s) in times.items():
        assert r <= 1.25 * s, (what, r, s)


@pytest.mark.parametrize("truth", ["payload_mass_scale: 1.2", "payload_mass_scale: 0.8",
                                   "cable_length_scale: 0.8", "cable_length_scale: 1.2",
                                   "command_loss: 0.2, command_jitter_s: 0.005"])
def test_rod_flies_60_ms_with_the_mechanism_off_or_a_lossy_link(truth):
    """The robust design's perturbations, and 20 % loss with jitter, at 60 ms of latency."""
    scenario = _scenario(ROD, "{mocap: {latency_frames: 6}, truth: {%s, seed: 4}}" % truth)
    info = fly(resolve(scenario, gains=_gains(ROD)[0]), progress=False)[2]
    assert not info["crashed"], (truth, info["crash_reason"])


@pytest.mark.parametrize("text, message", [
    ("{gain_design: {models: best}}", r"gain_design\.models: expected 'robust' or 'single'"),
    ("{gain_design: {robust_delays_s: []}}", r"gain_design\.robust_delays_s: expected a non-empty"),
    ("{gain_design: {robust_delays_s: [0.0, -0.1]}}", r"gain_design\.robust_delays_s"),
    ("{gain_design: {robust_spread: 1.5}}", r"gain_design\.robust_spread: must be in \[0, 0\.9\]"),
    ("{gain_design: {method: fancy}}", r"gain_design\.method: expected"),
])
def test_bad_gain_design_settings_are_named(text, message):
    with pytest.raises(ScenarioError, match=message):
        _scenario(ROD, text)


def test_a_delay_no_gain_holds_is_a_clear_error(monkeypatch):
    """Asked to hold 300 ms of latency (it cannot: the short cables' model stays unstable,
    0.08 1/s after 30 rounds), the design stops with an error that names each model left
    unstable and the fields to change, and remembers nothing. Two rounds (30 take 14 s)
    show it, with more models still unstable by then."""
    from qpdrake.design import analysis, robust_design
    monkeypatch.setattr(robust_design, "MAX_ROUNDS", 2)
    remembered = len(analysis._DESIGNED)
    scenario = _scenario(ROD, "{gain_design: {robust_delays_s: [0, 0.3]}}")
    with pytest.raises(RuntimeError, match=r"could not stabilise every model: .*delay 300 ms, "
                       r"cable length x0\.8 \(-?[0-9.e-]+ 1/s\); "
                       r"narrow gain_design\.robust_delays_s or robust_spread$"):
        gains_for(scenario, scenario.system.build())
    assert len(analysis._DESIGNED) == remembered


def test_designs_are_remembered_by_what_they_depend_on():
    """A second resolve of the same scenario returns equal gains without designing again
    (a copy: changing it changes nothing held); another mechanism gets its own design."""
    first, report = _gains(ROD)
    first.K_xi[0][0][0] += 1.0
    again, _ = _gains(ROD)
    assert again.K_xi[0][0][0] == pytest.approx(first.K_xi[0][0][0] - 1.0)
    heavier, _ = _gains(ROD, "{system: {preset: paper_rod, cable_length: 0.6}}")
    assert not np.allclose(heavier.K_xi, again.K_xi)


def test_linearize_prints_the_design_points(capsys):
    """`qpdrake linearize` says the gains were designed on 15 models and the slowest one's
    decay, which the report's own models agree with; the single design says nothing of it."""
    from qpdrake.cli import main
    assert main(["linearize", "--scenario_name", ROD]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("designed on"))
    assert "15 models" in line and "delays 0, 40, 80 ms" in line and "+-20 %" in line
    worst = max(m["spectral_abscissa"] for m in _gains(ROD)[1]["robust"]["models"])
    assert f"the slowest {worst:.4g} 1/s" in line and worst < -0.05
    assert main(["linearize", "--scenario_name", ROD, "--scenario_text", SINGLE]) == 0
    assert "designed on" not in capsys.readouterr().out


def test_designs_are_remembered_on_disk_by_inputs_and_source(monkeypatch, tmp_path):
    """A design made in one process is read back in another (here: the process's memory
    emptied) from QPDRAKE_CACHE_DIR, equal to the float; an unreadable entry or another
    version of the package's source is designed afresh, never trusted."""
    from qpdrake.design import analysis
    monkeypatch.setenv("QPDRAKE_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(analysis, "_DESIGNED", {})
    designs = []
    real = analysis._make_gains
    monkeypatch.setattr(analysis, "_make_gains",
                        lambda *a: designs.append(1) or real(*a))
    first, report = _gains(ROD)
    (entry,) = list((tmp_path / "designs").glob("*.json"))
    assert len(designs) == 1
    monkeypatch.setattr(analysis, "_DESIGNED", {})           # a new process
    again, again_report = _gains(ROD)
    assert len(designs) == 1 and again == first and again_report == report
    entry.write_text("{not json")                            # torn or edited by hand
    monkeypatch.setattr(analysis, "_DESIGNED", {})
    assert _gains(ROD)[0] == first and len(designs) == 2
    monkeypatch.setattr(analysis, "_source_digest", lambda: "another version")
    monkeypatch.setattr(analysis, "_DESIGNED", {})
    assert _gains(ROD)[0] == first and len(designs) == 3
    assert len(list((tmp_path / "designs").glob("*.json"))) == 2
