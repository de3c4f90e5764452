"""The ground diagram through the Crazyflie bridge and the stock cflib client, against hwsim's
Crazyflies, from the floor to the floor.

Three processes on loopback, in realtime, as in a lab:

    ground (qpdrake simulate, vehicles: hardware, forward_poses)
      <- signed MAVLink ->  qpdrake crazyflie-bridge  <- cflib, CRTP over UDP ->  qpdrake hwsim
      <- signed MAVLink (the mocap's poses) ------------------------------------  (firmware: crazyflie)

The scenario is three_crazyflie_triangle with a shorter square (0.6 m sides at 0.8 m), so a
flight is about 30 s. The watchdogs' tests act on the flight's own news (the ground's log, hwsim's
events), never after a wall-clock sleep.
"""

import os
import signal
import time

import numpy as np
import pytest

from link_helpers import PROCESSES, compare_with_pure, fly, link_text, wait_for_arming

SCENARIO = "three_crazyflie_triangle"
# The paper's square shrunk to 0.6 m sides at 0.8 m, 3 s a side; then 2 s and the landing.
TOP = ("pilot: {waypoints: [{time: 0, position: [0, 0, 0]}, {time: 4, position: [0, 0, 0.8]}, "
       "{time: 7, position: [0.6, 0, 0.8]}, {time: 10, position: [0.6, 0.6, 0.8]}, "
       "{time: 13, position: [0, 0.6, 0.8]}, {time: 16, position: [0, 0, 0.8]}]}, "
       "phases: {land_after_s: 2.0}")
# The plan from the release (take-off, the square, the lowering) that is compared with the
# pure simulation; after it the drones land beside the payload.
PLAN_S = 26.0


@pytest.fixture(scope="module")
def pure():
    """The same scenario simulated without any link: (plan s, times, true states, layout, params)."""
    from qpdrake.flight import fly as simulate
    from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, SCENARIO,
                             f"{{{TOP}, simulation: {{duration: {PLAN_S}}}}}")
    flight, logs, _ = simulate(scenario, progress=False)
    t, X = logs["true_state"]
    return PLAN_S, t, X, flight.layout, flight.params


def _took_off_and_landed(f):
    """The phase sequence of a take-off and landing, checked on every flight flown."""
    assert f.hwsim["started_on_floor"]
    assert [e["phase"] for e in f.metrics["phase_events"]] == [
        "climb", "pull", "flight", "lower", "release", "landed"], f.metrics["phase_events"]


def _peak_cable_angles(f, pure):
    """Peak cable angle (deg) from the flight phase's start to the lowering's, on the ground's
    log and on the pure simulation."""
    from qpdrake.sim.metrics import performance
    _, t_p, X_p, layout, params = pure
    times = {e["phase"]: e["t"] for e in f.metrics["phase_events"]}
    out = []
    for t, X in ((f.ground_log["t"], f.ground_log["true_state"]), (t_p, X_p)):
        keep = (t >= times["flight"]) & (t <= times["lower"])
        psi = performance(layout, params, X[keep])[0].max()
        out.append(float(np.degrees(np.arccos(1 - psi))))
    return out


def test_flies_the_triangle_from_the_floor_through_the_bridge(tmp_path, pure):
    f = fly(str(tmp_path), SCENARIO, link_text(str(tmp_path), 45.0, n=3, top=TOP, crazyflie=True),
            bridges="crazyflie", check=_took_off_and_landed)
    # Against the pure simulation of the same scenario: the payload's path over the plan,
    # and the peak cable angle while PAC + CAC fly (from the floor the cables start slack).
    rms, _, _ = compare_with_pure(f, pure)
    angle_g, angle_p = _peak_cable_angles(f, pure)
    print(f"payload path {100 * rms:.2f} cm RMS from the pure simulation; peak cable angle in "
          f"flight {angle_g:.2f} deg (pure {angle_p:.2f})")
    assert rms < 0.02 and abs(angle_g - angle_p) < 0.3, (rms, angle_g, angle_p)
    # The ground's phases landed them, not a watchdog; nothing rejected on the wire.
    assert not f.events("controlled descent"), f.metrics["safety_log"]
    link = f.metrics["link"]
    assert link["rejected"] == dict.fromkeys(link["rejected"], 0)
    lost = sum(link["frames_lost"])
    assert lost <= 3, link["frames_lost"]
    assert link["poses_forwarded"] > 3 * 100 * 20
    # hwsim saw the triangle lift off its floor and come back, then each drone land softly.
    down = {d["body"] for d in f.hwsim["touchdowns"]}
    assert {"payload", "quad 0", "quad 1", "quad 2"} <= down, f.hwsim["touchdowns"]
    assert f.hwsim["max_touchdown_speed_mps"] < 0.8, f.hwsim["touchdowns"]
    for d in f.hwsim["drones"]:
        assert not d["armed"] and d["lock_reason"] is None, d
        # The ground's poses reached each estimator, and nothing malformed came in. Gaps:
        # 0.03-0.11 s measured (the bridge's sender threads share two cores with three
        # realtime loops); the estimator is given 1 s before hwsim calls its pose stale.
        assert d["extpose"] > 100 * 20 and d["extpose_max_gap_s"] < 0.25, d
        assert d["setpoints_invalid"] == 0 and d["malformed"] == 0, d
    print("bridge:", [(d["drone"], d["send_rate_hz"], d["send_cost_p50_s"], d["send_cost_p99_s"],
                       d["command_latency_p50_s"], d["command_latency_p99_s"], d["connects"])
                      for d in f.bridge["drones"]])
    for d in f.bridge["drones"]:
        # What the machine gives the bridge's threads (measured: 100 Hz and a p99 of 4-6 ms
        # alone; 90 Hz and 20-25 ms with the suite's other worker computing beside the three
        # loops); the flight's own needs are far below: a setpoint every 0.5 s for the
        # firmware's watchdog, and the tracking asserted above.
        assert d["send_rate_hz"] > 50, d
        assert not d["descents"] and not d["emergency_stop_latched"], d
        assert d["telemetry_rejected"] == 0, d
        # One radio link for the whole flight: hwsim closes when it exits after the flight,
        # before the bridge stops, and only then is the link lost.
        disarmed = [e[1] for e in d["events"] if e[2] == "disarmed by the ground"]
        lost = [e[1] for e in d["events"] if e[2].startswith("link to the Crazyflie lost")]
        assert len(d["connects"]) == 1 and disarmed and all(t > disarmed[0] for t in lost), d
        assert d["command_latency_p99_s"] < 0.1, d
        assert 3.0 < d["battery_v"] <= 4.2, d
    print("loops:", {k: (f.metrics["link"].get("deadline_misses"), ) for k in ("ground",)},
          "hwsim misses", f.hwsim["deadline_misses"], "bridge misses", f.bridge["deadline_misses"])


def _when_flying(act):
    """A ``during`` that calls ``act()`` a few seconds into the flight (the triangle climbing
    on taut cables), records its unix time in ``during.at`` and what ``act`` returns."""
    def during(ground):
        wait_for_arming(os.path.join(during.folder, "ground.log"), 3)
        time.sleep(8.0)          # picks the moment only: every check is against during.at
        during.at = time.time()
        act()
    return during


def test_ground_killed_the_bridge_descends_each_drone_within_its_timeout(tmp_path):
    """SIGKILL on the ground mid-flight (it cannot land anything itself): within the
    profile's 0.3 s without a setpoint the bridge descends every drone on its own, before the
    firmware's 0.5 s level-out, level, at 0.3 m/s on the drone's own vertical speed: the
    triangle lands once (no drone climbs when it loses its share of the payload), then each
    drone, and the bridge stops its motors when it can sink no further."""
    during = _when_flying(lambda: PROCESSES["ground"].send_signal(signal.SIGKILL))
    during.folder, during.kills_ground = str(tmp_path), True
    f = fly(str(tmp_path), SCENARIO, link_text(str(tmp_path), 45.0, n=3, top=TOP, crazyflie=True),
            bridges="crazyflie", during=during)
    assert f.metrics is None            # the ground wrote nothing: it was killed
    for d in f.bridge["drones"]:
        started = [e for e in d["events"] if e[2].startswith("descending: no setpoint")]
        assert started, d["events"]
        after = started[0][0] - during.at
        print(f"drone {d['drone']}: own descent {1e3 * after:.0f} ms after the ground's kill")
        # The last setpoint left the ground up to one 10 ms command period before the kill.
        assert 0.28 <= after <= 0.34, (after, d["events"])
        assert len(d["descents"]) == 1
        descent = d["descents"][0]
        # Ended by a touchdown rule, well before the 12 s backstop.
        assert descent["end"].startswith("landed:") and "after 12 s" not in descent["end"], descent
        assert descent["end_t"] - descent["t"] < 8.0, descent
    for fw in f.hwsim["drones"]:
        said = [e[2] for e in fw["events"]]
        # The bridge kept the setpoints coming: the firmware's own watchdog never fired.
        assert not any("level out" in s or "no setpoint" in s for s in said), said
    down = [d["body"] for d in f.hwsim["touchdowns"]]
    print("touchdowns:", [(d["body"], round(d["speed_mps"], 2)) for d in f.hwsim["touchdowns"]])
    assert sorted(down) == ["payload", "quad 0", "quad 1", "quad 2"], f.hwsim["touchdowns"]
    assert f.hwsim["max_touchdown_speed_mps"] < 0.6, f.hwsim["touchdowns"]
    assert not f.hwsim["crashed"], f.hwsim["crash_reason"]


def test_bridge_killed_the_crazyflies_level_out_at_half_a_second_and_stop_at_two(tmp_path):
    """SIGKILL on the bridge mid-flight: no more setpoints reach the Crazyflies. Each levels
    out 0.5 s after its last setpoint keeping its thrust, and stops its motors at 2 s,
    locked until reboot (supervisor.c); the ground, hearing none of them, descends and
    disarms on its own. What a lost radio does to a shared payload: it falls."""
    during = _when_flying(lambda: PROCESSES["crazyflie_bridge"].send_signal(signal.SIGKILL))
    during.folder = str(tmp_path)
    f = fly(str(tmp_path), SCENARIO, link_text(str(tmp_path), 45.0, n=3, top=TOP, crazyflie=True),
            bridges="crazyflie", during=during, crash_ok=True)
    assert f.bridge is None             # killed: no summary
    for fw in f.hwsim["drones"]:
        events = {e[2]: e[1] for e in fw["events"]}
        level = [t for what, t in events.items() if "no setpoint for 0.5 s" in what]
        cut = [t for what, t in events.items() if "no setpoint for 2 s" in what]
        assert level and cut, fw["events"]
        print(f"level out {1e3 * (level[0] - during.at):.0f} ms, motors stopped "
              f"{1e3 * (cut[0] - during.at):.0f} ms after the bridge's kill")
        # The last setpoint went out up to one 10 ms send period before the kill.
        assert 0.48 <= level[0] - during.at <= 0.54
        assert 1.98 <= cut[0] - during.at <= 2.04
        assert not fw["armed"] and fw["lock_reason"] == "commander watchdog"
    assert any(e["action"] == "controlled descent" and "silent" in e["reason"]
               for e in f.metrics["safety_log"]), f.metrics["safety_log"]
