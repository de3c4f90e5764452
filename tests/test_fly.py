"""A person on the leader: gamepad (SDL virtual joystick, headless), keyboard (pty), record/replay."""

import json
import os
import pty
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from qpdrake.live_flight import fly_live
from qpdrake.common.jit import COMPILING_NOTICE
from qpdrake.pilot.gamepad import Gamepad, GamepadError, sdl
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.flight import fly
from qpdrake.pilot.sticks import (AxisMap, StickProfile, StickProfileError, Sticks, load_stick_profile,
                            shape_axis, sticks_to_command)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, os.pardir)
DEADMAN = 5


# --- profiles ------------------------------------------------------------------------


def test_axis_shaping():
    a = AxisMap(deadband=0.1, expo=0.0)
    assert shape_axis(0.09, a) == 0.0 and shape_axis(-0.1, a) == 0.0
    assert shape_axis(1.0, a) == 1.0 and shape_axis(-1.0, a) == -1.0
    assert shape_axis(0.55, a) == pytest.approx(0.5)
    soft = AxisMap(deadband=0.0, expo=0.5)
    assert shape_axis(0.5, soft) == pytest.approx(0.5 * 0.5 + 0.5 * 0.125)
    assert shape_axis(0.5, AxisMap(invert=True, deadband=0.0, expo=0.0)) == -0.5
    assert shape_axis(float("nan"), a) == 0.0 and shape_axis(3.0, a) == 1.0


def test_sticks_to_command_signs_and_limits():
    p = StickProfile()
    hover = 0.63
    roll, pitch, yaw, thrust = sticks_to_command(Sticks(roll=1, pitch=1), p, 0.0, 0.01, hover)
    assert roll == pytest.approx(np.radians(10)) and pitch == pytest.approx(np.radians(10))
    assert thrust == pytest.approx(hover / np.cos(roll) ** 2)      # tilt compensation
    assert sticks_to_command(Sticks(), p, 0.3, 0.01, hover) == (0.0, 0.0, 0.3, hover)
    assert sticks_to_command(Sticks(throttle=1), p, 0, 0.01, hover)[3] == pytest.approx(1.3 * hover)
    assert sticks_to_command(Sticks(throttle=-1), p, 0, 0.01, hover)[3] == pytest.approx(0.7 * hover)
    # Stick right turns clockwise seen from above: yaw decreases at the full rate.
    assert sticks_to_command(Sticks(yaw=1), p, 0.0, 0.5, hover)[2] == pytest.approx(-np.radians(30))


def test_profile_file_and_errors(tmp_path):
    assert load_stick_profile(os.path.join(ROOT, "hardware", "gamepad_mode2.yaml")) == StickProfile()
    bad = tmp_path / "p.yaml"
    bad.write_text("pitch: {index: 4, deadband: 0.7}\n")
    with pytest.raises(StickProfileError, match=r"pitch\.deadband"):
        load_stick_profile(str(bad))
    bad.write_text("max_angle_deg: 45\n")
    with pytest.raises(StickProfileError, match="max_angle_deg"):
        load_stick_profile(str(bad))
    bad.write_text("rol: {index: 1}\n")
    with pytest.raises(StickProfileError, match="rol"):
        load_stick_profile(str(bad))
    with pytest.raises(StickProfileError, match="cannot read"):
        load_stick_profile(str(tmp_path / "missing.yaml"))


# --- the SDL virtual joystick ---------------------------------------------------------


class VirtualPad:
    """An SDL virtual joystick (6 axes, 12 buttons) and the real Gamepad reading it."""

    def __init__(self):
        self.sdl = s = sdl()
        self.index = s.SDL_JoystickAttachVirtual(s.SDL_JOYSTICK_TYPE_GAMECONTROLLER, 6, 12, 0)
        assert self.index >= 0, s.SDL_GetError()
        self.handle = s.SDL_JoystickOpen(self.index)
        self.pad = Gamepad(StickProfile(), index=self.index)

    def set(self, axes=(), deadman=True, buttons=()):
        """Axes (index, raw value) deflected, the rest centred; the deadman and the
        ``buttons`` (indexes) held, the rest released."""
        for i in range(6):
            self.sdl.SDL_JoystickSetVirtualAxis(self.handle, i, 0)
        for i, v in axes:
            self.sdl.SDL_JoystickSetVirtualAxis(self.handle, i, int(v))
        for b in range(12):
            held = (b == DEADMAN and deadman) or b in buttons
            self.sdl.SDL_JoystickSetVirtualButton(self.handle, b, 1 if held else 0)

    def detach(self):
        self.sdl.SDL_JoystickDetachVirtual(self.index)

    def close(self):
        self.pad.close()
        if self.sdl.SDL_JoystickGetAttached(self.handle):
            self.sdl.SDL_JoystickClose(self.handle)
            self.detach()


@pytest.fixture
def vpad():
    v = VirtualPad()
    yield v
    v.close()


class Script:
    """Sets the virtual sticks as a function of flight time, then reads the real Gamepad."""

    def __init__(self, vpad, plan):
        self.vpad, self.plan = vpad, plan

    def read(self, t):
        axes, deadman, detach, *buttons = self.plan(t)
        if detach and self.vpad.sdl.SDL_JoystickGetAttached(self.vpad.handle):
            self.vpad.detach()
        elif not detach:
            self.vpad.set(axes, deadman, buttons[0] if buttons else ())
        return self.vpad.pad.read(t)


def test_gamepad_reads_mode2_through_sdl(vpad):
    vpad.set([(3, 32767), (4, -32767), (0, -16000), (1, -32767)], deadman=True)
    s = vpad.pad.read()
    assert s.connected and s.deadman
    assert s.roll == pytest.approx(1.0) and s.pitch == pytest.approx(1.0, abs=1e-4)  # fwd
    assert s.throttle == pytest.approx(1.0, abs=1e-4) and s.yaw < -0.2
    vpad.set([], deadman=False)
    assert not vpad.pad.read().deadman
    vpad.detach()
    assert not vpad.pad.read().connected
    assert not vpad.pad.read().connected            # lost for good


def test_no_gamepad_is_a_clear_error():
    s = sdl()
    with pytest.raises(GamepadError, match="SDL sees"):
        Gamepad(StickProfile(), index=s.SDL_NumJoysticks() + 3)


def _square(t, push=11000):
    """Four 5 s sides: forward, left, back, right; push 1.2 s, coast, brake 1.2 s."""
    sides = [(4, -1), (3, -1), (4, +1), (3, +1)]
    k, u = int(t // 5), t % 5
    if k >= 4:
        return [], True, False
    axis, sign = sides[k]
    v = sign * push if u < 1.2 else (-sign * push if 3.5 < u < 4.7 else 0)
    return [(axis, v)], True, False


def test_virtual_joystick_flies_the_square_in_realtime_and_replays_exactly(vpad, tmp_path):
    """20 s in realtime through SDL -> profile -> leader; then `qpdrake simulate`'s replay of
    the recorded sticks gives the same trajectory to 1e-9 m (the same diagram, same inputs)."""
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne")
    out = str(tmp_path / "fly")
    metrics, info, events = fly_live(scenario, "gamepad", out, duration=20.0, meshcat=False,
                                     source=Script(vpad, _square), readout=None)
    assert not metrics["crashed"], metrics["crash_reason"]
    assert 0.9 < metrics["realtime_factor"] < 1.05
    log = np.load(os.path.join(out, "trajectory.npz"))
    x0 = log["true_state"][:, :3]
    # It went round a square (drag slows the coasts: the stick pushes for 1.2 s a side).
    assert x0[:, 0].max() > 0.6 and x0[:, 1].max() > 0.6, (x0[:, 0].max(), x0[:, 1].max())
    assert abs(x0[-1, 0]) < 0.6 and abs(x0[-1, 2] - 1.0) < 0.15     # and came back, level
    replay = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne",
                           "{pilot: {kind: recorded, recorded_file: '%s/sticks.csv'}, "
                           "simulation: {duration: 20}}" % out)
    _, logs, rinfo = fly(replay, progress=False)
    t, X = logs["true_state"]
    assert not rinfo["crashed"] and len(t) == len(log["t"])
    assert np.abs(X - log["true_state"]).max() < 1e-9


def _release_plan(detach_at=None):
    """Pitch forward a little, deadman released (or pad unplugged) at 2 s, held again at 5 s
    with the right stick pushed right."""
    def plan(t):
        if detach_at is not None and t >= detach_at:
            return [], False, True
        held = t < 2.0 or (detach_at is None and t >= 5.0)
        sticks = [(4, -8000)] if t < 1.0 else [(3, 12000)] if t >= 5.0 else []
        return sticks, held, False
    return plan


@pytest.mark.parametrize("lost", [False, True])
def test_deadman_release_and_device_loss_descend_gently(vpad, tmp_path, lost):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne")
    out = str(tmp_path / "fly")
    metrics, info, events = fly_live(
        scenario, "gamepad", out, duration=6.5, meshcat=False, readout=None, realtime_rate=0.0,
        source=Script(vpad, _release_plan(detach_at=2.0 if lost else None)))
    assert not metrics["crashed"], metrics["crash_reason"]
    whats = [(round(t, 2), w) for t, w in events]
    assert whats[0] == (0.0, "deadman held: sticks live")
    assert whats[1] == (2.0, "device lost" if lost else "deadman released")
    log = np.load(os.path.join(out, "trajectory.npz"))
    t, x = log["t"], log["true_state"]
    cmd_t, cmd = log["commands_t"], log["commands"]
    released = (cmd_t > 2.05) & (cmd_t < 5.0)
    assert np.all(cmd[released, 0] == 0.0) and np.all(cmd[released, 1] == 0.0)   # level
    vz = x[:, np.flatnonzero(log["state_names"] == "v0.z")[0]]
    late = (t > 4.0) & (t < 5.0)
    assert np.all(np.abs(vz[late] + 0.2) < 0.05), vz[late]        # sinking at 0.2 m/s
    # From about 5.4 s (the payload near 0.45 m) the envelope's floor limit takes over and
    # stops the sink above its clearance (docs/envelope.md).
    after = (cmd_t > 5.05) & (cmd_t < 5.35)
    if lost:
        assert len(whats) == 2                                   # stays released
        assert np.all(cmd[after, 0] == 0.0) and np.all(vz[(t > 5.0) & (t < 5.35)] < -0.1)
        assert metrics["envelope_active_s"]["floor"] > 0.0
        floor = scenario.envelope.floor_clearance_m + scenario.simulation.floor_z
        assert x[:, 2].min() > floor                             # held above the clearance
    else:
        # Sticks back: the leader banks right as the stick says (hands-off throttle holds
        # hover thrust, so the sink the release gave is the person's to stop).
        assert whats[2] == (5.0, "deadman held: sticks live")
        assert np.all(cmd[after, 0] > 0.01)


def _takeoff_plan(t):
    """A person from the floor: the take-off button (0) at 0.5 s; once PAC/CAC engage (near
    4.6 s) throttle up 1 s to lift the strip, down 1 s to stop it; right and back on the
    right stick; the landing button (1) at 16 s."""
    axes = [(1, -10000)] if 6.0 <= t < 7.0 else [(1, 10000)] if 8.0 <= t < 9.0 else \
        [(3, 9000)] if 10.0 <= t < 11.0 else [(3, -9000)] if 12.0 <= t < 13.0 else []
    buttons = (0,) if 0.5 <= t < 0.8 else (1,) if 16.0 <= t < 16.3 else ()
    return axes, True, False, buttons


def test_a_person_takes_off_flies_and_lands_with_the_gamepad(vpad, tmp_path):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod")
    out = str(tmp_path / "fly")
    metrics, info, events = fly_live(scenario, "gamepad", out, duration=32.0, meshcat=False,
                                     readout=None, realtime_rate=0.0,
                                     source=Script(vpad, _takeoff_plan))
    assert not metrics["crashed"], metrics["crash_reason"]
    whats = [w for _, w in events]
    assert whats.count("take-off button") == 1 and whats.count("landing button") == 1
    phases = [(round(e["t"], 1), e["phase"], e["why"]) for e in metrics["phase_events"]]
    assert [p for _, p, _ in phases] == ["climb", "pull", "flight", "lower", "release",
                                         "landed"], phases
    assert phases[0][0] == 0.5 and phases[0][2] == "take-off requested"
    assert phases[3][0] == 16.0 and phases[3][2] == "landing requested"
    log = np.load(os.path.join(out, "trajectory.npz"))
    x0 = log["true_state"][:, :3]
    assert x0[:, 2].max() > 0.3                       # the person's throttle lifted it
    assert abs(x0[-1, 2]) < 1e-3 and np.all(log["commands"][-1] == 0.0)   # down, disarmed
    assert metrics["max_touchdown_speed_mps"] < scenario.simulation.max_touchdown_speed


class _ScriptedKeys:
    """A terminal.Keyboard stand-in: ``schedule`` maps the n-th read of the flight's keys
    (one per command period) to the keys typed then."""

    def __init__(self, schedule):
        self.schedule, self.reads = schedule, {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass

    def keys(self, reader="default"):
        n = self.reads.get(reader, 0)
        self.reads[reader] = n + 1
        return self.schedule.get(n, "") if reader == "flight" else ""


def test_keyboard_takes_off_and_lands_on_t_and_l(tmp_path):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod")
    out = str(tmp_path / "kb")
    keys = _ScriptedKeys({50: "t", 700: "w", 1000: "c", 1400: "l"})    # at 0.5, 7, 10, 14 s
    metrics, info, events = fly_live(scenario, "keyboard", out, duration=30.0, meshcat=False,
                                     readout=None, realtime_rate=0.0, keyboard=keys)
    assert not metrics["crashed"], metrics["crash_reason"]
    phases = [(round(e["t"], 2), e["phase"]) for e in metrics["phase_events"]]
    assert [p for _, p in phases] == ["climb", "pull", "flight", "lower", "release", "landed"]
    # a key read at a frame acts at the next one (simultaneous events see the old state)
    assert phases[0][0] == pytest.approx(0.51) and phases[3][0] == pytest.approx(14.01)
    log = np.load(os.path.join(out, "trajectory.npz"))
    assert log["true_state"][:, 0].max() > 0.2        # flew forward on w (0.1 m/s for 3 s)
    assert abs(log["true_state"][-1, 2]) < 1e-3


# --- the keyboard, through a pseudo-terminal ------------------------------------------


def test_keys_pressed_before_the_flight_are_kept():
    """A key typed while the flight is still starting (the terminal not yet in cbreak mode)
    is read once it is: switching modes must not flush it. On a fresh clone's slow start
    the pilot's first 'w' was dropped that way."""
    from qpdrake.pilot.keyboard import Keyboard
    master, slave = pty.openpty()
    try:
        with os.fdopen(os.dup(slave), "r") as stream:
            os.write(master, b"w")
            time.sleep(0.05)
            keyboard = Keyboard(stream)
            assert keyboard.tty
            with keyboard:
                os.write(master, b"c")
                time.sleep(0.05)
                assert keyboard.keys() == "wc"
                assert keyboard.keys() == ""                  # each key read once
    finally:
        os.close(master)
        os.close(slave)


class FlightClock:
    """The flight time `qpdrake fly` shows on its readout ("\\r t   12.5 s | ..." on stderr,
    every 0.5 s), read in a thread: the keys are typed at flight times, not after wall-clock
    sleeps, which a slow start-up (a fresh clone, a busy machine) shifts."""

    def __init__(self, stream):
        self.t, self.text = None, []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for chunk in iter(lambda: stream.read(64), ""):
            self.text.append(chunk)
            # Popen's text mode reads the readout's "\r" as a newline.
            times = re.findall(r"[\r\n] t +([0-9.]+) s \|", "".join(self.text[-4:]))
            if times:
                self.t = float(times[-1])

    def wait_until(self, t, timeout=60.0):
        """Block until the readout shows flight time ``t`` s; returns the time it shows."""
        end = time.monotonic() + timeout
        while self.t is None or self.t < t:
            assert time.monotonic() < end, f"no flight time {t} s on the readout: " \
                                           f"{''.join(self.text)[-2000:]}"
            time.sleep(0.05)
        return self.t

    def stderr(self):
        self._thread.join(timeout=10)
        return "".join(self.text)


def test_keyboard_flight_through_a_pty(tmp_path):
    out = str(tmp_path / "kb")
    master, slave = pty.openpty()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-u", "-m", "qpdrake.cli", "fly", "--scenario_name",
                             "two_quad_rod_airborne", "--input", "keyboard", "--no_meshcat", "--duration",
                             "40", "--output_dir", out], stdin=slave, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    os.close(slave)
    try:
        line = proc.stderr.readline()
        if line.startswith(COMPILING_NOTICE):     # a fresh clone's first flight
            line = proc.stderr.readline()
        assert "keys w/s forward/back" in line, line
        clock = FlightClock(proc.stderr)
        clock.wait_until(1.0)                 # hover a moment
        for key in "www":                     # 0.3 m/s forward
            os.write(master, key.encode())
            time.sleep(0.1)
        clock.wait_until(clock.t + 5.0)
        os.write(master, b"c")                # stop
        clock.wait_until(clock.t + 3.0)
        os.write(master, b"q")
        proc.wait(timeout=60)            # stdout is one metrics summary, far under a pipe's 64 KB
        stdout, stderr = proc.stdout.read(), clock.stderr()
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert proc.returncode == 0, stderr[-2000:]
    metrics = json.loads(stdout[stdout.index("{"):])
    assert metrics["stopped_by"] == "key 'q'" and not metrics["crashed"]
    with open(os.path.join(out, "metrics.json")) as f:      # a realtime loop never compiles
        assert json.load(f)["kernels_compiled_in_flight"] == 0     # (common/jit.py)
    log = np.load(os.path.join(out, "trajectory.npz"))
    assert 1.0 < log["true_state"][-1, 0] < 2.2                    # ~5 s at 0.3 m/s forward
    events = json.load(open(os.path.join(out, "input_events.json")))
    assert [e["what"].split(":")[0] for e in events] == ["key 'w'"] * 3 + ["key 'c'"]
    assert os.path.getsize(os.path.join(out, "sticks.csv")) > 1000
