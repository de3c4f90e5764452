"""Envelope protection: what the pilot may ask of the leader (control/envelope.py).

Inside the envelope commands pass bit for bit; outside they are limited continuously; a
flight that crashes at full stick flies with the envelope on.
"""

import math

import numpy as np
import pytest

from qpdrake.control.envelope import EnvelopeSettings, limit_command
from qpdrake.flight import fly
from qpdrake.model.hover import hover_equilibrium
from qpdrake.pilot.human_input import write_recorded_input
from qpdrake.pilot.sticks import AxisMap, StickProfile, Sticks, shape_axis, sticks_to_command
from qpdrake.scenario import ScenarioError, load_scenario

S = EnvelopeSettings()
HOVER = 0.6


def _com_speed(flight, logs):
    """Horizontal speed (m/s) of the mechanism's centre of mass over the flight."""
    from qpdrake.model import dynamics
    p = flight.params.arrays()
    out = []
    for x in logs["true_state"][1]:
        st = flight.layout.unpack(x)
        v = (p["m0"] * st.v0 + p["m"] @ dynamics.quad_velocities(p, st)) / (p["m0"] + p["m"].sum())
        out.append(np.hypot(v[0], v[1]))
    return np.array(out)


def test_commands_inside_the_envelope_pass_as_the_same_floats():
    rng = np.random.default_rng(0)
    for _ in range(200):
        cmd = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-3, 3),
               HOVER * rng.uniform(0.9, 1.1))
        v = rng.uniform(-0.6, 0.6, 3) * [1, 1, 0.5]
        out, active = limit_command(cmd, cmd, v, S, HOVER, 0.01)
        assert out == tuple(cmd) and not any(active)


def test_lean_is_scaled_in_its_own_direction():
    most = S.lean_limit()
    assert most == pytest.approx(min(math.radians(8.0), math.atan(1.5 / 9.81)))
    out, active = limit_command((0.3, -0.4, 0.2, HOVER), None, np.zeros(3), S, HOVER, 0.01)
    assert active == [1.0, 0.0, 0.0, 0.0]
    assert math.hypot(out[0], out[1]) == pytest.approx(most)
    assert out[0] / out[1] == pytest.approx(0.3 / -0.4)
    assert out[2] == 0.2 and out[3] == HOVER


def test_a_slammed_stick_is_spread_over_frames():
    """From full left to full right (16 deg) in one frame: at most 300 deg/s, so 3 deg a
    frame, reaching the target in 6 frames, each step in the same direction."""
    prev = (-math.radians(8) * 0.99, 0.0, 0.0, HOVER)
    target = (math.radians(8) * 0.99, 0.0, 0.0, HOVER)
    rolls = []
    for _ in range(8):
        prev, active = limit_command(target, prev, np.zeros(3), S, HOVER, 0.01)
        rolls.append(prev[0])
    steps = np.diff(np.r_[-math.radians(8) * 0.99, rolls])
    assert np.all(steps >= 0) and steps.max() == pytest.approx(math.radians(3.0))
    assert rolls[-1] == target[0] and not any(active)


def test_speed_protection_fades_then_brakes():
    """Leaning forward (pitch > 0, +x at yaw 0) while moving along +x: untouched below 0.8
    of the limit, the forward part fading to nothing at the limit, a lean back beyond it;
    the sideways part and a lean against the motion are left alone."""
    lean = (0.02, 0.05, 0.0, HOVER)          # forward and to the right
    along = []
    for speed in np.linspace(0.0, 1.6, 33):
        out, active = limit_command(lean, lean, np.array([speed, 0.0, 0.0]), S, HOVER, 0.01)
        along.append(out[1])
        assert out[0] == pytest.approx(0.02)           # sideways untouched
        assert (active[2] == 1.0) == (speed > 0.8 * S.max_speed_mps)
    along = np.array(along)
    assert np.all(np.diff(along) <= 1e-15)              # never more as it speeds up
    at_limit = np.searchsorted(np.linspace(0.0, 1.6, 33), S.max_speed_mps)
    assert along[at_limit] == pytest.approx(0.0, abs=1e-12)
    assert along[-1] < 0                                # braking beyond the limit
    back = (0.0, -0.05, 0.0, HOVER)
    out, active = limit_command(back, back, np.array([1.1, 0.0, 0.0]), S, HOVER, 0.01)
    assert out == back


def test_climb_protection_holds_the_vertical_thrust_near_the_limit():
    up = (0.0, 0.0, 0.0, 1.3 * HOVER)
    out, active = limit_command(up, up, np.array([0.0, 0.0, 0.3]), S, HOVER, 0.01)
    assert out == up
    out, active = limit_command(up, up, np.array([0.0, 0.0, S.max_climb_mps]), S, HOVER, 0.01)
    assert out[3] == pytest.approx(HOVER) and active[3] == 1.0
    down = (0.0, 0.0, 0.0, 0.7 * HOVER)
    out, _ = limit_command(down, down, np.array([0.0, 0.0, -0.7]), S, HOVER, 0.01)
    assert out[3] > HOVER                               # pulls out of a fast sink


@pytest.mark.parametrize("field, value", [("max_lean_deg", 50.0), ("max_speed_mps", -1.0),
                                          ("fade_from", 1.0), ("brake_rate", "fast")])
def test_bad_envelope_fields_are_named(field, value):
    with pytest.raises(ScenarioError, match=f"envelope.{field}"):
        load_scenario(scenario_name="two_quad_rod_airborne",
                      scenario_text=f"{{envelope: {{{field}: {value!r}}}}}".replace("'", ""))


def _stick_square(path, push, duration=30.0):
    """The gamepad square of test_fly.py (four 5 s sides: push, coast, brake, at ``push``
    of full stick) mapped through the default profile, written as a recorded flight."""
    scenario = load_scenario(scenario_name="two_quad_rod_airborne")
    hover = float(hover_equilibrium(scenario.system.build(),
                                    check_thrust_limits=False).thrusts[0])
    profile, dt, yaw = StickProfile(), 0.01, 0.0
    times, commands = np.arange(0.0, duration, dt), []
    sides = [("pitch", 1), ("roll", -1), ("pitch", -1), ("roll", 1)]
    for t in times:
        s = Sticks(deadman=True)
        k, u = int(t // 5), t % 5
        if k < 4:
            axis, sign = sides[k]
            raw = sign * push if u < 1.2 else (-sign * push if 3.5 < u < 4.7 else 0.0)
            setattr(s, axis, shape_axis(raw, AxisMap(deadband=0.05, expo=0.3)))
        roll, pitch, yaw, thrust = sticks_to_command(s, profile, yaw, dt, hover)
        commands.append((roll, pitch, yaw, thrust))
    write_recorded_input(path, times, commands)
    return path


def _fly_sticks(path, envelope=True, engine="compiled", duration=30.0):
    scenario = load_scenario(
        scenario_name="two_quad_rod_airborne",
        scenario_text=f"{{pilot: {{kind: recorded, recorded_file: '{path}'}}, "
                      f"envelope: {{enabled: {str(envelope).lower()}}}, "
                      f"simulation: {{duration: {duration}, engine: {engine}}}}}")
    flight, logs, info = fly(scenario, progress=False)
    return flight, logs, info


def test_a_gentle_square_is_bit_for_bit_unchanged(tmp_path):
    """The gamepad square at the stick test_fly.py flies: the same trajectory, to the bit,
    with the envelope on and off, and the envelope never acted."""
    path = _stick_square(str(tmp_path / "gentle.csv"), 0.336)
    _, on, info_on = _fly_sticks(path, True)
    _, off, _ = _fly_sticks(path, False)
    np.testing.assert_array_equal(on["true_state"][1], off["true_state"][1])
    assert not on["envelope"][1].any()


@pytest.mark.parametrize("engine", ["compiled", "drake"])
def test_the_aggressive_square_flies(tmp_path, engine):
    """Issue 7's square at 0.43 of full stick (about 3 deg of lean), which the plain
    errors lost braking the third side on the Drake engine: it flies on both engines."""
    path = _stick_square(str(tmp_path / "aggressive.csv"), 0.43)
    _, logs, info = _fly_sticks(path, True, engine)
    assert not info["crashed"], info["crash_reason"]


def test_full_stick_crashes_without_the_envelope_and_flies_with_it(tmp_path):
    """Full stick for 1.2 s a side (10 deg of lean): the mechanism reaches 2.3 m/s and the
    follower loses it; with the rod's envelope (paper.yaml) the lean stays within its limit
    and the speed of the centre of mass within 30 % of its limit, and the square flies."""
    limits = load_scenario(scenario_name="two_quad_rod_airborne").envelope
    path = _stick_square(str(tmp_path / "full.csv"), 1.0)
    flight, logs, info = _fly_sticks(path, False, "drake")
    assert info["crashed"]
    flight, logs, info = _fly_sticks(path, True, "drake")
    assert not info["crashed"], info["crash_reason"]
    # It overshoots (measured 1.46 m/s): the followers keep pushing the payload on for a
    # moment after the leader eases off; still below the 1.66 m/s flown unprotected.
    assert _com_speed(flight, logs).max() < 1.3 * limits.max_speed_mps
    lean = np.hypot(logs["commands"][1][:, 0], logs["commands"][1][:, 1])
    assert lean.max() <= limits.lean_limit() + 1e-12
    active = logs["envelope"][1]
    assert active[:, 0].any() and active[:, 2].any()    # lean and speed both acted


def test_the_pilot_model_is_protected_too():
    """A pilot model asked to cross 3 m in 1.5 s (2 m/s) is held near the speed limit;
    the paper's own flights never touch the envelope (their metrics say 0 s)."""
    text = ("{pilot: {waypoints: [{time: 0.0, position: [0, 0, 1]}, {time: 1.5, position: "
            "[3, 0, 1]}]}, simulation: {duration: 12.0}}")
    scenario = load_scenario(scenario_name="two_quad_rod_airborne", scenario_text=text)
    flight, logs, info = fly(scenario, progress=False)
    assert not info["crashed"], info["crash_reason"]
    assert _com_speed(flight, logs).max() < 1.1 * scenario.envelope.max_speed_mps
    assert logs["envelope"][1][:, 2].any()
    from qpdrake.sim.metrics import flight_metrics
    for name in ("two_quad_rod_airborne", "three_quad_triangle_airborne", "two_quad_rod",
                 "three_quad_triangle"):
        sc = load_scenario(scenario_name=name)
        flight, logs, info = fly(sc, progress=False)
        m = flight_metrics(flight.layout, flight.params, logs, info)
        assert m["envelope_active_s"] == {"lean": 0.0, "lean_rate": 0.0, "speed": 0.0,
                                          "climb": 0.0}, (name, m["envelope_active_s"])


def test_the_live_readout_names_the_limits_acting():
    """`qpdrake fly` prints, twice a second, whether the envelope holds the pilot and by
    which limit."""
    import io
    from qpdrake.live_flight import LiveView, envelope_text
    assert envelope_text([0, 0, 0, 0]) == "envelope ok"
    assert envelope_text([1, 0, 1, 0]) == "envelope: LEAN SPEED"
    scenario = load_scenario(scenario_name="two_quad_rod_airborne")
    params = scenario.system.build()
    stream = io.StringIO()
    view = LiveView(params, None, stream, envelope=True)
    context = view.CreateDefaultContext()
    from qpdrake import PayloadQuadsPlant
    plant = PayloadQuadsPlant(params)
    view.get_input_port(0).FixValue(context, plant.layout.pack(plant.HoverState()))
    view.get_input_port(1).FixValue(context, np.ones(2))
    view.GetInputPort("envelope").FixValue(context, [0.0, 0.0, 1.0, 1.0])
    from pydrake.systems.analysis import Simulator
    Simulator(view, context).AdvanceTo(0.6)           # readouts at 0 and 0.5 s
    assert stream.getvalue().count("envelope: SPEED CLIMB") == 2


def test_the_centre_of_mass_velocity_is_the_plants_own_kinematics():
    """Envelope.velocity (a compiled scalar loop over the state vector) against the
    momentum summed from dynamics.quad_velocities, at random states of n = 2, 3, 5."""
    from helpers import hoverable_asymmetric_system, random_state
    from qpdrake.control.envelope import Envelope
    from qpdrake.model import dynamics
    rng = np.random.default_rng(4)
    for n in (2, 3, 5):
        params = hoverable_asymmetric_system(n, seed=n)
        env = Envelope(params, S, 0.01)
        p = params.arrays()
        for _ in range(5):
            st = random_state(rng, n)
            x = env.layout.pack(st)
            st = env.layout.unpack(x)
            want = (p["m0"] * st.v0 + p["m"] @ dynamics.quad_velocities(p, st)) / (
                p["m0"] + p["m"].sum())
            np.testing.assert_allclose(env.velocity(x), want, rtol=0, atol=1e-12)
