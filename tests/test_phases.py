"""Ground to ground in the loop (control.phases): take-off from the floor, flight, landing.

The shipped two_quad_rod and three_quad_triangle start on the floor, take off, fly and land;
these tests fly them and judge the physics of every phase from the true state.
"""

import numpy as np
import pytest

from qpdrake.control.phases import FLIGHT, PHASE_NAMES, PULL, floor_start_state
from qpdrake.flight import build_diagram, fly
from qpdrake.model import dynamics
from qpdrake.model.hover import hover_equilibrium
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario
from qpdrake.sim.metrics import flight_metrics
from qpdrake.resolve import prepare, resolve

# A short ground-to-ground flight: lift to 0.5 m, hover, land.
SHORT = ("{pilot: {waypoints: [{time: 0, position: [0, 0, 0]}, {time: 3, position: [0, 0, 0.5]}]},"
         " phases: {land_after_s: 1.0}, simulation: {duration: 22.0}}")


def _fly(name, text=None):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, name, text)
    flight = build_diagram(prepare(scenario))
    flight, logs, info = fly(scenario, flight=flight, progress=False)
    return scenario, flight, logs, info


@pytest.fixture(scope="module")
def rod():
    return _fly("two_quad_rod")


def _bodies(flight, logs, k):
    st = flight.layout.unpack(logs["true_state"][1][k], logs["cable_taut"][1][k])
    return st, dynamics.quad_positions(flight.params.arrays(), st)


def test_rod_takes_off_flies_the_square_and_lands(rod):
    scenario, flight, logs, info = rod
    assert not info["crashed"], info["crash_reason"]
    t, phase = logs["phase"][0], logs["phase"][1][:, 0].round().astype(int)
    seen = [PHASE_NAMES[p] for p in phase[np.flatnonzero(np.diff(phase, prepend=-1))]]
    assert seen == list(PHASE_NAMES), seen              # every phase once, in order
    a = flight.params.arrays()
    # At rest on the floor at the start: payload and quads down, motors off, cables slack.
    st, xq = _bodies(flight, logs, 0)
    assert abs(st.x0[2]) < 1e-3 and np.all(np.abs(xq[:, 2]) < 1e-3)
    assert np.all(logs["cable_taut"][1][0] == 0)
    # PAC/CAC engage with every cable taut, pulling the stated share of its hover tension
    # (the payload still on the floor: the floor carries the rest).
    engage = np.flatnonzero(phase == FLIGHT)[0]
    hover = hover_equilibrium(flight.params).tensions
    tension = logs["tension"][1][engage - 1]
    assert np.all(logs["cable_taut"][1][engage - 1] == 1)
    np.testing.assert_allclose(tension, scenario.phases.pull_share * hover, rtol=0.1)
    st, _ = _bodies(flight, logs, engage - 1)
    assert st.x0[2] < 2e-3                               # not yet lifted
    # Then it flies the square at 1 m (the pilot's waypoints count from the engagement).
    flying = phase == FLIGHT
    x0 = np.array([_bodies(flight, logs, k)[0].x0 for k in np.flatnonzero(flying)])
    assert x0[:, 0].max() > 1.9 and x0[:, 1].max() > 1.9 and x0[:, 2].max() > 0.95
    # And ends on the floor: payload at rest where it was set down, quads beside its ends at
    # the stated spacing, every command zero (disarmed).
    st, xq = _bodies(flight, logs, -1)
    before = _bodies(flight, logs, np.searchsorted(t, t[-1] - 3.0))[0]
    assert abs(st.x0[2]) < 1e-3 and np.linalg.norm(st.x0 - before.x0) < 2e-3   # 0.23 mm
    assert np.all(np.abs(xq[:, 2]) < 1e-3)
    attach = st.x0 + a["rho"] @ st.R0.T
    np.testing.assert_allclose(np.linalg.norm((xq - attach)[:, :2], axis=1),
                               scenario.phases.quad_spacing_m, atol=0.05)
    assert np.all(logs["commands"][1][-1] == 0.0)
    assert np.all(logs["cable_taut"][1][-1] == 0)


def test_rod_metrics_report_liftoff_jerks_and_touchdowns(rod):
    scenario, flight, logs, info = rod
    m = flight_metrics(flight.layout, flight.params, logs, info, scenario.simulation.floor_z)
    times = m["phase_times_s"]
    assert times["climb"] == pytest.approx(scenario.phases.takeoff_at_s, abs=0.02)
    assert times["pull"] < times["flight"] < m["liftoff_time_s"] < times["lower"]
    bodies = [d["body"] for d in m["touchdowns"]]
    assert bodies.count("payload") == 1 and bodies.count("quad 0") == 1 and \
        bodies.count("quad 1") == 1
    # The payload is set down at the lowering speed or less, the quads land near the
    # descent speed; all far below the crash speed.
    down = {d["body"]: d for d in m["touchdowns"]}
    assert 0.0 < down["payload"]["speed_mps"] <= scenario.phases.descent_speed_mps + 0.02
    for i in range(2):
        assert 0.1 < down[f"quad {i}"]["speed_mps"] < scenario.simulation.max_touchdown_speed
    assert down["payload"]["time_s"] < times["release"] < down["quad 0"]["time_s"]
    # The cables jerk taut at take-off only (the climb eases into them), gently.
    assert all(c >= 1 for c in m["jerks"])
    assert all(0 < j < 0.01 for j in m["max_jerk_impulse_Ns"])
    assert all(t < times["flight"] + 1.0 for t in m["last_jerk_time_s"])
    # ... and each is listed with its time and impulse
    events = m["jerk_events"]
    assert sum(e["count"] for e in events) == sum(m["jerks"])
    for i in range(2):
        mine = [e for e in events if e["cable"] == i]
        assert mine[-1]["time_s"] == pytest.approx(m["last_jerk_time_s"][i])
        assert max(e["impulse_Ns"] for e in mine) <= m["max_jerk_impulse_Ns"][i] + 1e-15
        assert all(times["climb"] < e["time_s"] < times["flight"] + 1.0 for e in mine)
    # PAC/CAC are judged in flight only: there the cables stay taut and near hover.
    assert m["min_tension_N"] > 0.05 and m["max_cable_error"] < 0.01
    # ... and so is the follower's offset: the strip's length behind the leader, as in the
    # air (test_simulate; -0.689 m when the time on the floor was averaged in).
    np.testing.assert_allclose(m["leader_follower_offset_m"][0], [-0.60, 0.0, 0.0], atol=0.01)


def test_triangle_starts_on_the_floor_at_O_as_the_paper_does():
    scenario, flight, logs, info = _fly("three_quad_triangle")
    assert not info["crashed"], info["crash_reason"]
    st, xq = _bodies(flight, logs, 0)
    np.testing.assert_allclose(st.x0, [0.0, 0.0, 0.0], atol=1e-3)
    phase = logs["phase"][1][:, 0].round().astype(int)
    assert phase[-1] == PHASE_NAMES.index("landed")
    # Lifted off the floor, and set down again to rest at the same height, level.
    lifted = max(_bodies(flight, logs, k)[0].x0[2] for k in range(0, len(phase), 50))
    assert lifted > 1.1
    end, before = _bodies(flight, logs, -1)[0], _bodies(flight, logs, len(phase) - 200)[0]
    # At rest: measured 5.5e-5 m from where it started, tilted 0.009 deg (1 - R0[2, 2] =
    # 1.2e-8), 0.19 mm moved in its last 2 s.
    assert abs(end.x0[2] - st.x0[2]) < 1e-3 and end.R0[2, 2] > 1.0 - 1e-6
    assert np.linalg.norm(end.x0 - before.x0) < 2e-3
    # The paper's corners A B C D at 1.2 m were flown (the PD pilot rounds them by ~0.2 m).
    x0 = np.array([_bodies(flight, logs, k)[0].x0 for k in np.flatnonzero(phase == FLIGHT)])
    for corner in ([0, 0, 1.2], [2, 0, 1.2], [2, 2, 1.2], [0, 2, 1.2]):
        assert np.linalg.norm(x0 - corner, axis=1).min() < 0.3, corner


def test_short_flight_alike_on_both_engines():
    """The Drake engine (witness functions, RK3) and the compiled one switch phases at the
    same frames and land alike."""
    seen, landed = {}, {}
    for engine in ("compiled", "drake"):
        text = SHORT.replace("simulation: {duration: 22.0}",
                             f"simulation: {{duration: 22.0, engine: {engine}}}")
        scenario, flight, logs, info = _fly("two_quad_rod", text)
        assert not info["crashed"], (engine, info["crash_reason"])
        seen[engine] = [(e["t"], e["phase"]) for e in info["phase_events"]]
        assert [p for _, p in seen[engine]] == list(PHASE_NAMES[1:]), (engine, seen[engine])
        landed[engine] = _bodies(flight, logs, -1)[1]
    # Each phase of the Drake engine lasts one frame longer than the compiled engine's
    # (measured: exactly one, every phase), since its link samples the controllers 2 ms
    # after the frame and so acts on a phase change a frame later; 0 to 2 frames allowed.
    assert abs(seen["compiled"][0][0] - seen["drake"][0][0]) < 1e-9, seen
    lasted = {e: np.round(np.diff([t for t, _ in seen[e]]) / 0.01) for e in seen}
    assert np.all((0 <= lasted["drake"] - lasted["compiled"]) &
                  (lasted["drake"] - lasted["compiled"] <= 2)), seen
    np.testing.assert_allclose(landed["compiled"], landed["drake"], atol=0.01)


def test_takeoff_that_times_out_goes_back_down():
    scenario, flight, logs, info = _fly("two_quad_rod", SHORT[:-1] + ", phases: {timeout_s: 1.0}}")
    assert not info["crashed"], info["crash_reason"]
    whats = [e["phase"] for e in info["phase_events"]]
    assert whats == ["climb", "release", "landed"], info["phase_events"]
    assert "take-off aborted" in info["phase_events"][1]["why"]
    st, xq = _bodies(flight, logs, -1)
    assert np.all(np.abs(xq[:, 2]) < 1e-3) and abs(st.x0[2]) < 1e-3


def test_floor_start_state_geometry():
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle")
    params = scenario.system.build()
    st = floor_start_state(params, scenario.phases, 0.2, xy=(1.0, -1.0))
    a = params.arrays()
    xq = dynamics.quad_positions(a, st)
    attach = st.x0 + a["rho"] @ st.R0.T
    np.testing.assert_allclose(xq[:, 2], 0.2)
    np.testing.assert_allclose(attach[:, 2], 0.2)
    np.testing.assert_allclose(np.linalg.norm(xq - attach, axis=1), scenario.phases.quad_spacing_m)
    # outward: each quad farther from the payload's centre than its attachment point
    assert np.all(np.linalg.norm((xq - st.x0)[:, :2], axis=1) >
                  np.linalg.norm((attach - st.x0)[:, :2], axis=1))


@pytest.mark.parametrize("text, field", [
    ("{phases: {quad_spacing_m: 0.6}}", "phases.quad_spacing_m: 0.6 m does not fit cable 0"),
    ("{system: {cable_length: 0.25}}", "phases.quad_spacing_m: 0.3 m does not fit cable 0"),
    ("{simulation: {cables: taut}}", "phases.enabled: take-off and landing need"),
    ("{simulation: {floor_contact: {enabled: false}}}", "phases.enabled: take-off and landing"),
    ("{phases: {pull_share: 1.5}}", "phases.pull_share"),
    ("{phases: {climb_speed_mps: -1}}", "phases.climb_speed_mps"),
])
def test_bad_phase_settings_name_the_field(text, field):
    with pytest.raises(ScenarioError, match=field.replace("(", r"\(")):
        resolve(load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod", text))
