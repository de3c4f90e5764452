"""The ground diagram against `qpdrake hwsim`, two processes, realtime, loopback only.

Tolerances (link_helpers.assert_like_pure, measured there): over the 10 s plan, the payload
path seen by the ground station within 1 cm RMS of the pure simulation's at the same
ground times, and the peak cable angle within 0.15 deg of it; realtime links and pacing
make the runs differ by some ms of timing, never by behaviour.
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


# How long a person reads the prompt before typing 'arm' twice, counted from the prompt's
# appearing (not from launch: the ground's start-up takes 2 s here and longer elsewhere).
# Meanwhile hwsim streams ~400 datagrams a second, which the ground keeps reading.
ARMING_WAIT_S = 30.0
PROMPT = "arming step 1 of 2"


def _arm_after_a_wait(folder):
    def during(ground):
        log = os.path.join(folder, "ground.log")
        end = time.monotonic() + 120.0
        while PROMPT not in (open(log).read() if os.path.exists(log) else ""):
            assert ground.poll() is None and time.monotonic() < end, open(log).read()[-2000:]
            time.sleep(0.05)
        during.prompted = time.monotonic()
        time.sleep(ARMING_WAIT_S)              # the person, reading
        ground.stdin.write(b"arm\narm\n")
        ground.stdin.flush()
    return during


def test_flies_two_quad_rod_like_the_simulation(tmp_path, pure):
    # Armed at the prompt after 30 s: the ground read the link all the while, so no frame is
    # lost before the flight or in it, and its own socket dropped nothing; the wait counts
    # against neither the link health nor the realtime factor (docs/hardware.md, "Known
    # issues": the frame loss after a prompt arming).
    during = _arm_after_a_wait(str(tmp_path))
    f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), PLAN_S, arming="prompt"),
            stdin=subprocess.PIPE, during=during, check=_descended_at_the_plans_end)
    _assert_like_pure(f, pure)
    link = f.metrics["link"]
    assert link["rejected"] == dict.fromkeys(link["rejected"], 0)
    # No overrun: the ground's own work between two ticks never took a period. A miss that
    # found it waiting for the CPU is the machine's (the suite's flight report counts them).
    assert link["overruns"] == 0, link
    # hwsim captures each frame on the 100 Hz grid (its physics follows the tick schedule),
    # so even starved of CPU it delivers frames late, never off the grid: none is lost.
    assert max(link["frames_lost"]) == 0, (link, f.hwsim["max_lateness_s"])
    assert min(link["frames"]) > 100 * PLAN_S * 0.95, link
    assert link["frames_lost_before_flight"] == [0, 0, 0], link
    assert min(link["frames_before_flight"]) > 100 * ARMING_WAIT_S * 0.95, link
    assert link["dropped_at_socket"] == link["dropped_at_socket_before_flight"] == 0, link
    for i, body in enumerate(("payload", "quad 0", "quad 1")):
        assert f.health(f"{body}.frames_lost").max() <= link["frames_lost"][i], body
    assert f.metrics["preflight_wall_s"] > ARMING_WAIT_S, f.metrics["preflight_wall_s"]
    assert 0.85 < f.metrics["realtime_factor"] < 1.05, f.metrics["realtime_factor"]


def _descended_at_the_plans_end(f):
    """After the plan: the controlled descent; the payload down, the drones on their own
    weight; each disarmed at its own touchdown (checked on every flight flown)."""
    actions = [e["action"] for e in f.metrics["safety_log"]]
    assert actions[-4:] == ["controlled descent", "descend on own weight", "disarm", "disarm"], \
        f.metrics["safety_log"]
    assert "end of the flight plan" in f.events("controlled descent")[0]["reason"]
    _assert_landed_gently(f)


def _took_off_and_landed(f):
    """The phase sequence of a take-off and landing, checked on every flight flown."""
    assert f.hwsim["started_on_floor"]
    assert [e["phase"] for e in f.metrics["phase_events"]] == [
        "climb", "pull", "flight", "lower", "release", "landed"], f.metrics["phase_events"]


def test_takes_off_from_the_floor_and_lands_on_it(tmp_path):
    """two_quad_rod as shipped (take-off and landing): hwsim starts the drones on its floor
    with the cables slack; the ground's FlightPhases climbs, pulls, engages PAC/CAC, lifts the
    strip to 0.5 m, lowers it, lands the drones beside it and disarms them there."""
    top = ("pilot: {waypoints: [{time: 0, position: [0, 0, 0]}, "
           "{time: 3, position: [0, 0, 0.5]}]}, phases: {land_after_s: 1.0}")
    f = fly(str(tmp_path), "two_quad_rod", link_text(str(tmp_path), 40.0, top=top),
            check=_took_off_and_landed)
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


def test_twenty_percent_loss_and_50ms_jitter(tmp_path):
    """With the default (robust) gains the loop does not crash; the loss is on the health
    port; if the 100 ms pose watchdog fires (a run of four or five lost frames on top of the
    jitter does it), the landing is controlled. The single-model gains refined for 30 ms
    went unstable on this link. This flight loses frames by design: it is never flown
    again for them (link_helpers.fly)."""
    text = link_text(str(tmp_path), PLAN_S, hwsim="loss: 0.2, jitter_s: 0.05")
    f = fly(str(tmp_path), "two_quad_rod_airborne", text, check=_assert_landed_gently)
    out = f.hwsim["faults"]["dropped_out"]
    assert out > 0.15 * (out + f.metrics["link"]["datagrams_received"]), f.hwsim["faults"]
    for body in ("payload", "quad 0", "quad 1"):
        # Each datagram is dropped with probability 0.2: over ~1000 frames the lost share has
        # a standard deviation of 1.3 %, so 0.2 +- 0.05 holds at nearly 4 of them. Frames
        # that arrive out of order are stale (not lost), the rest are in order.
        frames, lost, stale = (f.health(f"{body}.{k}")[-1]
                               for k in ("frames", "frames_lost", "frames_stale"))
        assert 0.15 < lost / (frames + lost + stale) < 0.25, (body, frames, lost, stale)
        assert stale > 0                    # jitter reorders; late ones dropped
    assert f.metrics["link"]["dropped_at_socket"] == 0, f.metrics["link"]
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


@pytest.mark.parametrize("how", ["signal", "key"])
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
        # Disarmed in the air, the drones and the strip fall: hwsim may call that a crash.
        f = fly(str(tmp_path), "two_quad_rod_airborne", link_text(str(tmp_path), 30.0), during=press,
                stdin=slave, crash_ok=True)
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
