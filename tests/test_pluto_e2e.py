"""The ground diagram through the PlutoX bridge and the mocap bridge, against hwsim's PlutoX.

Four processes on loopback, in realtime, as in a lab:

    ground (qpdrake simulate, vehicles: hardware)
      <- signed MAVLink ->  qpdrake pluto-bridge  <- MSP over TCP ->  qpdrake hwsim (PlutoX)
      <- signed MAVLink ->  qpdrake mocap-bridge  <- mock backend, fed by hwsim's poses

The ground diagram is the hardware one (link.ground), unchanged; only the scenario says where the
drones and the mocap are. Tolerances as in test_hardware_e2e.py.
"""

import pytest

from link_helpers import assert_like_pure, fly, link_text, pure_flight

PLAN_S = 10.0


@pytest.fixture(scope="module")
def pure():
    return pure_flight(PLAN_S)


def _assert_bridged_landing(f):
    assert not f.hwsim["crashed"], f.hwsim["crash_reason"]
    td = f.hwsim["touchdown"]
    assert td is not None and td["sink_speed_mps"] < 0.5, td
    # every drone down on hwsim's floor too, none faster than a gentle landing
    assert {d["body"] for d in f.hwsim["touchdowns"]} == {"payload", "quad 0", "quad 1"}
    assert f.hwsim["max_touchdown_speed_mps"] < 1.0, f.hwsim["touchdowns"]
    for d in f.hwsim["drones"]:
        assert not d["armed"] and any(e[2] == "disarmed (AUX4)" for e in d["events"]), d
        assert d["bad_checksum"] == 0 and d["rc_invalid"] == 0


def test_flies_two_quad_rod_through_the_bridges(tmp_path, pure):
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S, pluto=True),
            bridges=True)
    assert not f.metrics["crashed"]
    rms, angle, angle_pure = assert_like_pure(f, pure)
    print(f"payload path {rms * 100:.1f} cm RMS from the pure simulation; peak cable angle "
          f"{angle:.2f} deg (pure {angle_pure:.2f})")
    link = f.metrics["link"]
    assert link["rejected"] == dict.fromkeys(link["rejected"], 0)
    # After the plan: the controlled descent, the drones on their own weight once the payload
    # is down, each disarmed at its touchdown (what the drones say in between left out).
    actions = [e["action"] for e in f.metrics["safety_log"] if e["action"] != "drone says"]
    assert actions[-4:] == ["controlled descent", "descend on own weight", "disarm", "disarm"], \
        f.metrics["safety_log"]
    _assert_bridged_landing(f)
    for d in f.bridge["drones"]:
        # Sticks at the profile's 50 Hz (>= 45), none refused, one TCP connection for the
        # whole flight (hwsim closes it when it exits, before the bridges stop).
        assert d["rc_rate_hz"] >= 45 and d["rc_frames_refused"] == 0, d
        assert d["tcp_connects"] == 1 and d["landing"] is None
        assert 3.0 < d["battery_v"] <= 4.2
    assert [fw["connections"] for fw in f.hwsim["drones"]] == [1, 1]
    for i in range(2):       # the battery voltage read back reached the ground's health port
        assert 3.0 < f.health(f"drone {i}.battery_v")[-1] <= 4.2
    m = f.mocap
    assert m["frames"] > 100 * PLAN_S * 0.9 and not m["stale_periods"]
    assert all(b["missing"] == 0 and b["sent"] == m["frames"] for b in m["bodies"].values())


def test_tcp_drop_is_reconnected_within_the_failsafe_delay(tmp_path, pure):
    """hwsim closes drone 1's TCP connection at 4 s of flight (a WiFi drop): the bridge
    reconnects well inside the firmware's 0.5 s receiver-loss delay, says so to the ground,
    and the flight goes on as if nothing happened."""
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S, pluto=True),
            hwsim_args=["--cut_link", "1@4:tcp"], bridges=True)
    assert not f.metrics["crashed"]
    assert_like_pure(f, pure)
    d1 = f.bridge["drones"][1]
    # (A second drop comes when hwsim exits after the flight: no reconnect follows it.)
    assert d1["tcp_connects"] == 2
    assert len(d1["tcp_outages_s"]) == 1 and d1["tcp_outages_s"][0] < 0.3, d1
    fw1 = f.hwsim["drones"][1]
    assert fw1["connections"] == 2 and fw1["drops"] == 1
    assert not any("failsafe" in e[2] for e in fw1["events"]), fw1["events"]
    said = [e["reason"] for e in f.metrics["safety_log"] if e["action"] == "drone says"
            and e["drone"] == 1]
    assert any("dropped" in s for s in said) and any(s.startswith("reconnected") for s in said)
    assert f.bridge["drones"][0]["tcp_connects"] == 1
    _assert_bridged_landing(f)


def test_stale_mocap_lands_everyone(tmp_path):
    """The poses stop at 4 s of flight (hwsim's feed to the mocap bridge is cut): the mocap
    bridge logs the stale stream and sends nothing; the ground's 100 ms pose watchdog starts
    the controlled descent, blind (3 % below hover; below the drones' own weight after half its limit), and disarms after its 12 s limit; the
    bridges never land on their own, because the ground kept sending setpoints."""
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S, pluto=True),
            hwsim_args=["--cut_link", "mocap@4"], bridges=True)
    cut = f.hwsim["faults"]["cuts_started_unix_s"]["-1@4.0"]
    m = f.mocap
    assert m["stale_now"] or m["stale_periods"]
    stale = [e for e in m["events"] if e["what"].startswith("no frame from mock")]
    # 0.1 s after the last frame, which came one 10 ms frame before the first one dropped.
    assert len(stale) == 1 and 0.08 <= stale[0]["unix_s"] - cut < 0.25, (stale, cut)
    descent = f.events("controlled descent")[0]
    assert "pose" in descent["reason"] and 0.08 <= descent["unix_s"] - cut < 0.25, descent
    # Blind, the ground cannot see the touchdown: it disarms at the descent time limit.
    assert "descent time limit" in f.events("disarm")[0]["reason"]
    assert not f.hwsim["crashed"], f.hwsim["crash_reason"]
    td = f.hwsim["touchdown"]
    print(f"blind descent: touchdown {td['time_s'] - 4:.2f} s after the cut at "
          f"{td['sink_speed_mps']:.2f} m/s")
    assert td["sink_speed_mps"] < 1.0, td
    for d in f.bridge["drones"]:
        assert d["landing"] is None and not d["armed"]
        assert any(e[2] == "disarmed by the ground" for e in d["events"])
