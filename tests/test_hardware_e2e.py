"""The ground diagram against `qpdrake hwsim`, two processes, realtime, loopback only.

Tolerances (docs/hardware.md): over the 10 s plan, the payload path seen by the ground
station within 5 cm RMS of the pure simulation's at the same ground times, and the peak
cable angle within 3 deg of it; realtime links and pacing make the runs differ by some
ms of timing, never by behaviour.
"""

import os
import pty
import signal
import subprocess
import time

import pytest

from link_helpers import (assert_like_pure as _assert_like_pure, fly, link_text, pure_flight,
                          wait_for_arming)

PLAN_S = 10.0


@pytest.fixture(scope="module")
def pure():
    return pure_flight(PLAN_S)


def _assert_landed_gently(flight):
    """The payload set down, then every drone down on the floor beside it and disarmed
    there (hwsim's physics has the floor): each touchdown slower than 0.5 m/s."""
    td = flight.hwsim["touchdown"]
    assert not flight.hwsim["crashed"], flight.hwsim["crash_reason"]
    assert td is not None and td["sink_speed_mps"] < 0.5, td
    down = {d["body"]: d for d in flight.hwsim["touchdowns"]}
    print("hwsim touchdowns:", {b: round(d["speed_mps"], 3) for b, d in down.items()})
    assert set(down) == {"payload", "quad 0", "quad 1"}, flight.hwsim["touchdowns"]
    assert flight.hwsim["max_touchdown_speed_mps"] < 0.8, flight.hwsim["touchdowns"]
    assert down["payload"]["time_s"] < min(down["quad 0"]["time_s"], down["quad 1"]["time_s"])
    assert flight.events("disarm"), flight.metrics["safety_events"]
    for d in flight.hwsim["drones"]:
        assert not d["armed"] and any(e[2] == "disarmed by command" for e in d["events"])


# From the ground's start: its start-up (imports, gain design, link) takes about 2 s of it.
ARMING_WAIT_S = 5.0


def _arm_after_a_wait(ground):
    """A person reading the prompt for a while, then typing 'arm' twice."""
    time.sleep(ARMING_WAIT_S)
    ground.stdin.write(b"arm\narm\n")
    ground.stdin.flush()


def test_flies_two_quad_rod_like_the_simulation(tmp_path, pure):
    # Armed at the prompt after a wait, while hwsim streams poses nobody reads: none of
    # that counts against the flight's link health or its realtime factor.
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S, arming="prompt"),
            stdin=subprocess.PIPE, during=_arm_after_a_wait)
    assert not f.metrics["crashed"] and not f.hwsim["crashed"]
    _assert_like_pure(f, pure)
    link = f.metrics["link"]
    assert link["rejected"] == dict.fromkeys(link["rejected"], 0)
    assert link["deadline_misses"] == 0
    # hwsim captures each frame on the 100 Hz grid (its physics follows the tick schedule),
    # so even starved of CPU it delivers frames late, never off the grid: none is lost.
    assert max(link["frames_lost"]) == 0, (link, f.hwsim["max_lateness_s"])
    assert min(link["frames"]) > 100 * PLAN_S * 0.95, link
    assert len(link["frames_lost_before_flight"]) == 3       # reported on its own
    for i, body in enumerate(("payload", "quad 0", "quad 1")):
        assert f.health(f"{body}.frames_lost").max() <= link["frames_lost"][i], body
    assert f.metrics["preflight_wall_s"] > 1.0
    assert 0.85 < f.metrics["realtime_factor"] < 1.05, f.metrics["realtime_factor"]
    # After the plan: the controlled descent; the payload down, the drones on their own
    # weight; each disarmed at its own touchdown.
    actions = [e["action"] for e in f.metrics["safety_log"]]
    assert actions[-4:] == ["controlled descent", "descend on own weight", "disarm", "disarm"], \
        f.metrics["safety_log"]
    assert "end of the flight plan" in f.events("controlled descent")[0]["reason"]
    _assert_landed_gently(f)


def test_takes_off_from_the_floor_and_lands_on_it(tmp_path):
    """two_quad_rod as shipped (take-off and landing): hwsim starts the drones on its floor
    with the cables slack; the ground's FlightPhases climbs, pulls, engages PAC/CAC, lifts the
    strip to 0.5 m, lowers it, lands the drones beside it and disarms them there."""
    top = ("pilot: {waypoints: [{time: 0, position: [0, 0, 0]}, "
           "{time: 3, position: [0, 0, 0.5]}]}, phases: {land_after_s: 1.0}")
    f = fly(str(tmp_path), "two_quad_rod", link_text(str(tmp_path), 40.0, top=top))
    assert not f.metrics["crashed"], f.metrics["crash_reason"]
    assert f.hwsim["started_on_floor"] and not f.hwsim["crashed"], f.hwsim["crash_reason"]
    assert [e["phase"] for e in f.metrics["phase_events"]] == [
        "climb", "pull", "flight", "lower", "release", "landed"], f.metrics["phase_events"]
    # The ground's phases landed them, not the safety layer's descent.
    assert not f.events("controlled descent"), f.metrics["safety_log"]
    assert "every quad down" in f.events("disarm")[-1]["reason"]
    # hwsim saw the strip lift off its floor and come back, then each drone land.
    down = [d["body"] for d in f.hwsim["touchdowns"]]
    assert down.count("payload") == 1 and {"quad 0", "quad 1"} <= set(down), down
    assert f.hwsim["max_touchdown_speed_mps"] < 0.8, f.hwsim["touchdowns"]
    print("hwsim touchdowns:", [(d["body"], round(d["time_s"], 2), round(d["speed_mps"], 3))
                                for d in f.hwsim["touchdowns"]])
    for d in f.hwsim["drones"]:
        assert not d["armed"] and any(e[2] == "disarmed by command" for e in d["events"])
    assert f.metrics["duration_s"] < 35.0             # ended at the landing, not the plan


# Slow (~25 s of realtime flight on a lossy link): run with -m slow before resolving.
@pytest.mark.slow
def test_twenty_percent_loss_and_50ms_jitter(tmp_path):
    """With the default (robust) gains the loop does not crash; the loss is on the health
    port; if the 100 ms pose watchdog fires (a run of four or five lost frames on top of the
    jitter does it), the landing is controlled. The single-model gains refined for 30 ms
    went unstable on this link."""
    text = link_text(str(tmp_path), PLAN_S, hwsim="loss: 0.2, jitter_s: 0.05")
    f = fly(str(tmp_path), "two_quad_rod_airborne", text)
    assert not f.metrics["crashed"] and not f.hwsim["crashed"], f.hwsim["crash_reason"]
    assert f.hwsim["faults"]["dropped_out"] > 0.15 * f.metrics["link"]["datagrams_received"]
    for body in ("payload", "quad 0", "quad 1"):
        frames, lost = f.health(f"{body}.frames")[-1], f.health(f"{body}.frames_lost")[-1]
        assert lost > 0.1 * frames, (body, frames, lost)
        assert f.health(f"{body}.frames_stale")[-1] > 0     # jitter reorders; late ones dropped
    early = [e for e in f.events("controlled descent") if "old" in e["reason"]]
    if early:
        assert "pose of" in early[0]["reason"]
    _assert_landed_gently(f)


def test_a_silent_drone_lands_everyone(tmp_path):
    """Drone 1's telemetry stops at 4 s of flight: 0.3 s (the link limit) after the last frame
    heard, which came up to one 20 ms telemetry period before the cut, checked on the ground's
    10 ms tick, every drone descends; then they land and disarm."""
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S),
            hwsim_args=["--cut_link", "1@4:telemetry"])
    cut = f.hwsim["faults"]["cuts_started_unix_s"]["1@4.0"]
    descent = f.events("controlled descent")[0]
    assert "drone 1 silent" in descent["reason"]
    assert 0.3 - 0.025 <= descent["unix_s"] - cut <= 0.3 + 0.04, descent["unix_s"] - cut
    disarm = f.events("disarm")[0]
    assert "touched down" in disarm["reason"]
    assert disarm["unix_s"] - descent["unix_s"] < 8.0
    _assert_landed_gently(f)


def test_attacks_are_rejected_counted_and_change_nothing(tmp_path, pure):
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S),
            hwsim_args=["--attacks_hz", "40"])
    sent, rejected = f.hwsim["attacks_sent"], f.metrics["link"]["rejected"]
    assert min(sent.values()) >= 50, sent
    # Every one is refused under its own name; hwsim stops attacking when the flight ends,
    # but one may still be in flight as the ground closes its socket.
    for kind in ("unsigned", "bad_signature", "foreign_address", "replayed"):
        assert sent[kind] - 1 <= rejected[kind] <= sent[kind], (kind, sent, rejected)
    assert rejected["malformed"] == rejected["spoofed_source"] == 0
    assert not f.metrics["crashed"] and not f.hwsim["crashed"]
    _assert_like_pure(f, pure)


# The key's path through a pty is the slow one of the two (~20 s of flight); both run with
# -m "slow or not slow" before resolving.
@pytest.mark.parametrize("how", ["signal", pytest.param("key", marks=pytest.mark.slow)])
def test_emergency_stop_disarms_every_drone_at_once(tmp_path, how):
    master = slave = None
    if how == "key":
        master, slave = pty.openpty()

    def press(ground):
        wait_for_arming(os.path.join(str(tmp_path), "ground.log"), 2)
        time.sleep(5.0)          # a few s of flight
        if how == "signal":
            ground.send_signal(signal.SIGUSR1)
        else:
            os.write(master, b"x")
        press.at = time.time()

    try:
        f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), 30.0), during=press,
                stdin=slave)
    finally:
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)
    stop = f.events("EMERGENCY STOP: disarm")
    assert stop and ("SIGUSR1" in stop[0]["reason"] if how == "signal" else "key" in
                     stop[0]["reason"]), f.metrics["safety_events"]
    assert stop[0]["unix_s"] - press.at < 0.05
    for d in f.hwsim["drones"]:
        off = [e for e in d["events"] if e[2] == "disarmed by command"]
        assert off and off[0][1] - press.at < 0.1, d["events"]
    assert f.metrics["duration_s"] < 30.0


def test_q_on_the_keyboard_lands_real_drones_before_ending(tmp_path):
    """`qpdrake fly --input keyboard` on hardware: q must land, not cut the motors mid-air."""
    import json
    import subprocess
    import sys
    from link_helpers import ENV
    text = link_text(str(tmp_path), 60.0)
    scenario = ["--scenario_name", "two_quad_rod_airborne", "--scenario_text", text]
    sim = subprocess.Popen([sys.executable, "-u", "-m", "qpdrake.cli", "hwsim", *scenario,
                            "--duration", "120", "--output_dir", str(tmp_path / "sim")],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV)
    master, slave = pty.openpty()
    ground = None
    log = open(tmp_path / "ground.log", "w")
    try:
        assert sim.stdout.readline().startswith("hwsim: ready")
        ground = subprocess.Popen([sys.executable, "-u", "-m", "qpdrake.cli", "fly", *scenario,
                                   "--input", "keyboard", "--no_meshcat", "--output_dir",
                                   str(tmp_path / "ground")], stdin=slave,
                                  stdout=subprocess.PIPE, stderr=log, text=True, env=ENV)
        wait_for_arming(log.name, 2)
        time.sleep(5.0)                   # a few seconds of hover
        os.write(master, b"q")
        ground.communicate(timeout=60)
        sim.wait(timeout=30)
    finally:
        for p in (ground, sim):
            if p is not None and p.poll() is None:
                p.kill()
        os.close(master)
        os.close(slave)
        log.close()
    metrics = json.load(open(tmp_path / "ground" / "metrics.json"))
    hw = json.load(open(tmp_path / "sim" / "hwsim.json"))
    actions = [e["action"] for e in metrics["safety_log"]]
    assert "controlled descent" in actions and "key 'q'" in metrics["safety_log"][
        actions.index("controlled descent")]["reason"]
    assert not hw["crashed"] and hw["touchdown"]["sink_speed_mps"] < 0.5, hw
