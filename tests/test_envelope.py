"""Envelope protection: what the pilot may ask of the leader (control/envelope.py).

The envelope is a predictive filter on the closed loop's linear model
(design/envelope_model.py): inside the safe set commands pass bit for bit; a command that
would leave no way to brake within the limits is pulled back towards the braking command.
These tests drive the filter at chosen states, then fly it against full-stick and random
pilots on both engines and check the limits the flights kept.
"""

import math

import numpy as np
import pytest

from qpdrake.control.envelope import LIMITS, EnvelopeSettings
from qpdrake.control.envelope_filter import NO_FLOOR, protect
from qpdrake.design.analysis import gains_for
from qpdrake.design.envelope_model import envelope_model, output_slices
from qpdrake.flight import fly
from qpdrake.model.hover import hover_equilibrium
from qpdrake.pilot.human_input import write_recorded_input
from qpdrake.pilot.sticks import AxisMap, StickProfile, Sticks, shape_axis, sticks_to_command
from qpdrake.scenario import ScenarioError, load_scenario
from qpdrake.sim.metrics import flight_metrics
from qpdrake.sweep.report import limits_section
from qpdrake.resolve import resolve

S = EnvelopeSettings()
ROD = "two_quad_rod_airborne"
PAPER = (ROD, "three_quad_triangle_airborne", "two_quad_rod", "three_quad_triangle")
DT = 0.01


def flag(name):
    """Index of a limit in the envelope's flags."""
    return LIMITS.index(name)


@pytest.fixture(scope="module")
def rod():
    """(scenario, params, EnvelopeModel) of the paper's rod in the air."""
    scenario = load_scenario(scenario_name=ROD)
    params = scenario.system.build()
    model = envelope_model(params, gains_for(scenario, params)[0], scenario.envelope, DT,
                           scenario.target)
    return scenario, params, model


def _moving(model, params, v=(0.0, 0.0, 0.0), z=None):
    """The model's hover state with the whole mechanism moving at v (m/s, world) and, if
    given, the payload at height z (m)."""
    x = model.x_hover.copy()
    iv0 = 7 + 7 * params.n
    x[iv0:iv0 + 3] = v
    if z is not None:
        x[2] = z
    return x


def test_commands_inside_the_envelope_pass_as_the_same_floats(rod):
    """Near hover, small leans and throttles at the last command's heading: the same
    floats come back and no limit is reported acting."""
    _, params, model = rod
    rng = np.random.default_rng(0)
    for _ in range(200):
        cmd = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(-3, 3),
               model.hover_thrust * rng.uniform(0.98, 1.02))
        x = _moving(model, params, rng.uniform(-0.2, 0.2, 3) * [1, 1, 0.2])
        out, active, _ = protect(cmd, x, cmd, model, S, 0.0, DT)
        assert out == tuple(cmd) and not any(active), (cmd, active)


def test_lean_is_scaled_in_its_own_direction(rod):
    _, params, model = rod
    most = S.lean_limit()
    assert most == pytest.approx(min(math.radians(8.0), math.atan(1.5 / 9.81)))
    cmd = (0.3, -0.4, 0.2, model.hover_thrust)
    out, active, _ = protect(cmd, model.x_hover, None, model, S, 0.0, DT)
    assert active[flag("lean")] == 1.0
    assert math.hypot(out[0], out[1]) == pytest.approx(most, rel=1e-12)
    assert out[0] / out[1] == pytest.approx(0.3 / -0.4, rel=1e-12)
    assert out[2] == 0.2 and out[3] == model.hover_thrust


def test_a_slammed_stick_and_a_spun_heading_are_spread_over_frames(rod):
    """Full left to full right in one frame: at most 300 deg/s of lean, 3 deg a frame, each
    step the same way; a heading asked 1 rad away turns at 20 deg/s, 0.2 deg a frame, the
    short way round."""
    _, params, model = rod
    hover = model.hover_thrust
    start = -0.99 * S.lean_limit()
    prev, target = (start, 0.0, 0.0, hover), (-start, 0.0, 0.0, hover)
    rolls = []
    for _ in range(8):
        prev, active, _ = protect(target, model.x_hover, prev, model, S, 0.0, DT)
        rolls.append(prev[0])
    steps = np.diff(np.r_[start, rolls])
    assert np.all(steps >= 0) and steps.max() == pytest.approx(math.radians(3.0))
    assert rolls[-1] == target[0] and not any(active)
    prev = (0.0, 0.0, 3.1, hover)
    out, active, _ = protect((0.0, 0.0, -3.1, hover), model.x_hover, prev, model, S, 0.0, DT)
    assert out[2] == pytest.approx(3.1 + math.radians(0.2), rel=1e-12)   # through pi
    assert active[flag("yaw_rate")] == 1.0


def test_a_lean_that_would_leave_no_room_to_brake_is_pulled_back(rod):
    """Moving at the planned speed along +x, leaning on forward (+x is pitch > 0 at yaw 0) is
    cut back by the speed limit; leaning back at 0.9 of it, or the same forward lean at half
    of it, passes as it is."""
    _, params, model = rod
    lean = (0.0, 0.1, 0.0, model.hover_thrust)
    plan = (1 - S.model_margin) * S.max_speed_mps
    out, active, _ = protect(lean, _moving(model, params, (plan, 0, 0)), lean, model, S, 0.0, DT)
    assert active[flag("speed")] == 1.0 and out[1] < 0.5 * lean[1]
    back = (0.0, -0.1, 0.0, model.hover_thrust)
    out, active, _ = protect(back, _moving(model, params, (0.9 * plan, 0, 0)), back, model, S,
                             0.0, DT)
    assert out == back and not any(active)
    out, active, _ = protect(lean, _moving(model, params, (0.5 * plan, 0, 0)), lean, model, S,
                             0.0, DT)
    assert out == lean


def test_climb_ceiling_and_floor_hold_the_thrust(rod):
    """Full throttle while climbing at the planned rate, or with the payload 0.2 m under the
    ceiling rising at 0.3 m/s, is cut; full throttle down near the floor too; the same
    throttles far from every bound pass."""
    _, params, model = rod
    up = (0.0, 0.0, 0.0, 1.3 * model.hover_thrust)
    down = (0.0, 0.0, 0.0, 0.7 * model.hover_thrust)
    plan = (1 - S.model_margin) * S.max_climb_mps
    out, active, _ = protect(up, _moving(model, params, (0, 0, plan)), up, model, S, 0.0, DT)
    assert active[flag("climb")] == 1.0 and out[3] < up[3]
    out, active, _ = protect(up, _moving(model, params, (0, 0, 0.3), z=S.ceiling_m - 0.7),
                             up, model, S, 0.0, DT)
    assert active[flag("geofence")] == 1.0 and out[3] < up[3]
    out, active, _ = protect(down, _moving(model, params, (0, 0, -0.3), z=0.4), down, model,
                             S, 0.0, DT)
    assert active[flag("floor")] == 1.0 and out[3] > down[3]
    for cmd in (up, down):
        out, active, _ = protect(cmd, model.x_hover, cmd, model, S, 0.0, DT)
        assert out == cmd and not any(active)


def test_floor_references_rise_with_the_payload_and_never_fall(rod):
    """Below the clearance the floor a body is held above is the highest it has been (so no
    bound creeps down frame by frame), capped at the planned clearance."""
    _, params, model = rod
    hold = (0.0, 0.0, 0.0, model.hover_thrust)
    cap = S.floor_clearance_m + S.model_margin_m
    low = _moving(model, params, z=0.05)
    _, _, ref = protect(hold, low, hold, model, S, 0.0, DT)
    assert NO_FLOOR < ref.min() and ref.max() < cap
    higher = _moving(model, params, z=0.1)
    _, _, up = protect(hold, higher, hold, model, S, 0.0, DT, floor_ref=ref)
    np.testing.assert_allclose(up - ref, 0.05, atol=1e-12)
    _, _, again = protect(hold, low, hold, model, S, 0.0, DT, floor_ref=up)
    np.testing.assert_array_equal(again, up)
    _, _, top = protect(hold, model.x_hover, hold, model, S, 0.0, DT, floor_ref=up)
    assert np.all(top == cap)


@pytest.mark.parametrize("field, value", [("max_lean_deg", 50.0), ("max_speed_mps", -1.0),
                                          ("model_margin", 0.7), ("brake_rate", "fast"),
                                          ("max_yaw_rate_deg_s", 0.0),
                                          ("max_payload_rate_deg_s", -5.0),
                                          ("model_margin_m", 2.0)])
def test_bad_envelope_fields_are_named(field, value):
    with pytest.raises(ScenarioError, match=f"envelope.{field}"):
        resolve(load_scenario(scenario_name=ROD,
                      scenario_text=f"{{envelope: {{{field}: {value!r}}}}}".replace("'", "")))


def _stick_square(path, push, duration=30.0):
    """The gamepad square of test_fly.py (four 5 s sides: push, coast, brake, at ``push``
    of full stick) mapped through the default profile, written as a recorded flight."""
    scenario = load_scenario(scenario_name=ROD)
    hover = float(hover_equilibrium(scenario.system.build(),
                                    check_thrust_limits=False).thrusts[0])
    profile, yaw = StickProfile(), 0.0
    times, commands = np.arange(0.0, duration, DT), []
    sides = [("pitch", 1), ("roll", -1), ("pitch", -1), ("roll", 1)]
    for t in times:
        s = Sticks(deadman=True)
        k, u = int(t // 5), t % 5
        if k < 4:
            axis, sign = sides[k]
            raw = sign * push if u < 1.2 else (-sign * push if 3.5 < u < 4.7 else 0.0)
            setattr(s, axis, shape_axis(raw, AxisMap(deadband=0.05, expo=0.3)))
        roll, pitch, yaw, thrust = sticks_to_command(s, profile, yaw, DT, hover)
        commands.append((roll, pitch, yaw, thrust))
    write_recorded_input(path, times, commands)
    return path


def _fly(name, text):
    scenario = load_scenario(scenario_name=name, scenario_text=text)
    flight, logs, info = fly(scenario, progress=False)
    metrics = flight_metrics(flight.layout, flight.params, logs, info, flight.floor_z,
                             flight.envelope)
    return flight, logs, info, metrics


def _fly_sticks(path, envelope=True, engine="compiled"):
    return _fly(ROD, f"{{pilot: {{kind: recorded, recorded_file: '{path}'}}, "
                     f"envelope: {{enabled: {str(envelope).lower()}}}, "
                     f"simulation: {{duration: 30.0, engine: {engine}}}}}")


def _broken(metrics_rows):
    """The any_pilot report's verdict on these flights (sweep/report.py): how many broke a
    limit, and the summary."""
    rows = [dict(m, sample=k, error=None) for k, m in enumerate(metrics_rows)]
    _, summary = limits_section(rows, S)
    return summary["broken"], summary


def test_a_gentle_square_is_bit_for_bit_unchanged(tmp_path):
    """The gamepad square at the stick test_fly.py flies: the same trajectory, to the bit,
    with the envelope on and off, and the envelope never acted."""
    path = _stick_square(str(tmp_path / "gentle.csv"), 0.336)
    _, on, _, _ = _fly_sticks(path, True)
    _, off, _, _ = _fly_sticks(path, False)
    np.testing.assert_array_equal(on["true_state"][1], off["true_state"][1])
    assert not on["envelope"][1].any()


@pytest.mark.parametrize("push, engine", [(0.8, "compiled"), (0.9, "compiled"),
                                          (1.0, "compiled"), (1.0, "drake")])
def test_full_stick_flies_within_the_limits(tmp_path, push, engine):
    """The square at 0.8 to 1.0 of full stick (10 to 13 deg of lean asked): no crash, the
    lean sent within its limit, the centre of mass within 10 % of its speed limit (the
    any_pilot verdict), on both engines. Unprotected, full stick loses the rod."""
    path = _stick_square(str(tmp_path / "full.csv"), push)
    flight, logs, info, metrics = _fly_sticks(path, True, engine)
    assert not info["crashed"], info["crash_reason"]
    broken, summary = _broken([metrics])
    assert broken == 0, summary
    assert logs["envelope"][1][:, flag("lean")].any() == (push > 0.85)   # 8.4 deg and more
    print(push, engine, {k: v["largest"] for k, v in summary.items() if k != "broken"})
    if push == 1.0 and engine == "compiled":
        _, _, info, _ = _fly_sticks(path, False, engine)
        assert info["crashed"]


@pytest.mark.parametrize("name", PAPER)
def test_random_full_deflection_pilots_break_no_limit(name):
    """The any_pilot sweep's pilot (every stick slammed to full deflection or back, in
    random holds) on each paper scenario, three sequences each: no crash and no limit
    broken. The shipped sweep flies hundreds (docs/envelope.md)."""
    rows = []
    for seed in (11, 22, 33):
        _, _, info, metrics = _fly(name, f"{{pilot: {{kind: random_sticks, random_sticks: "
                                         f"{{seed: {seed}}}}}}}")
        assert not info["crashed"], (seed, info["crash_reason"])
        rows.append(metrics)
    broken, summary = _broken(rows)
    assert broken == 0, summary


def test_the_pilot_model_is_protected_too():
    """A pilot model asked to cross 3 m in 1.5 s (2 m/s) is held near the speed limit;
    the paper's own flights never touch the envelope (their metrics say 0 s for every
    limit)."""
    text = ("{pilot: {waypoints: [{time: 0.0, position: [0, 0, 1]}, {time: 1.5, position: "
            "[3, 0, 1]}]}, simulation: {duration: 12.0}}")
    _, logs, info, metrics = _fly(ROD, text)
    assert not info["crashed"], info["crash_reason"]
    assert metrics["max_com_speed_mps"] < 1.1 * S.max_speed_mps
    assert logs["envelope"][1][:, flag("speed")].any()
    for name in PAPER:
        _, _, _, metrics = _fly(name, None)
        assert metrics["envelope_active_s"] == {k: 0.0 for k in LIMITS}, (name, metrics)


@pytest.mark.parametrize("name", PAPER)
def test_verdicts_do_not_hang_on_rounding(name):
    """Each paper scenario with its start nudged by 1e-9 m (truth.initial_nudge_m) in
    three seeded directions flies as it does unnudged: same verdict, the same phase times
    to a frame, and the largest cable error to 1e-6 (the shipped `rounding` sweep flies 20
    per scenario)."""
    _, _, info, base = _fly(name, None)
    for seed in (1, 2, 3):
        _, _, other, metrics = _fly(name, f"{{truth: {{initial_nudge_m: 1.0e-9, seed: {seed}}}}}")
        assert other["crashed"] == info["crashed"]
        assert metrics["max_cable_error"] == pytest.approx(base["max_cable_error"], abs=1e-6)
        for phase, t in (base.get("phase_times_s") or {}).items():
            assert abs(metrics["phase_times_s"][phase] - t) <= DT + 1e-9, phase


def test_the_live_readout_names_the_limits_acting():
    """`qpdrake fly` prints, twice a second, whether the envelope holds the pilot and by
    which limit."""
    import io

    from pydrake.systems.analysis import Simulator

    from qpdrake import PayloadQuadsPlant
    from qpdrake.live_flight import LiveView, envelope_text
    off = [0.0] * len(LIMITS)
    assert envelope_text(off) == "envelope ok"
    on = list(off)
    on[flag("lean")] = on[flag("yaw_rate")] = 1.0
    assert envelope_text(on) == "envelope: LEAN YAW_RATE"
    params = load_scenario(scenario_name=ROD).system.build()
    stream = io.StringIO()
    view = LiveView(params, None, stream, envelope=True)
    context = view.CreateDefaultContext()
    plant = PayloadQuadsPlant(params)
    view.get_input_port(0).FixValue(context, plant.layout.pack(plant.HoverState()))
    view.get_input_port(1).FixValue(context, np.ones(2))
    acting = list(off)
    acting[flag("speed")] = acting[flag("climb")] = 1.0
    view.GetInputPort("envelope").FixValue(context, acting)
    Simulator(view, context).AdvanceTo(0.6)           # readouts at 0 and 0.5 s
    assert stream.getvalue().count("envelope: SPEED CLIMB") == 2


def test_the_centre_of_mass_velocity_is_the_plants_own_kinematics():
    """dynamics.com_velocity (what the envelope's model and the metrics call the mechanism's
    speed) is the time derivative of its centre of mass's position, taken by central
    differences along the plant kernel's own state derivative, at random states of n = 2,
    3, 5 (the position kinematics do not depend on the inputs)."""
    from helpers import hoverable_asymmetric_system, random_state

    from qpdrake.model import dynamics
    from qpdrake.model.state import StateLayout
    rng = np.random.default_rng(4)
    for n in (2, 3, 5):
        params = hoverable_asymmetric_system(n, seed=n)
        layout = StateLayout(n, quad_attitudes=True)
        p = params.arrays()

        def com(x):
            st = layout.unpack(x)
            return (p["m0"] * st.x0 + p["m"] @ dynamics.quad_positions(p, st)) / (
                p["m0"] + p["m"].sum())
        for _ in range(5):
            x = layout.pack(random_state(rng, n))
            xdot = dynamics.state_derivative(p, layout, x, np.zeros(4 * n), 0.0)
            h = 1e-6
            want = (com(x + h * xdot) - com(x - h * xdot)) / (2 * h)
            np.testing.assert_allclose(dynamics.com_velocity(p, layout.unpack(x)), want,
                                       rtol=0, atol=1e-8)


def test_the_model_outputs_what_it_says():
    """The model's output slices hold what envelope_model documents: at hover, the centre
    of mass at rest, the payload at the target, every quad above its attachment, the
    payload not turning; and the rod's own long axis is the one rate it does not limit."""
    scenario = load_scenario(scenario_name=ROD)
    params = scenario.system.build()
    model = envelope_model(params, gains_for(scenario, params)[0], S, DT, scenario.target)
    v, payload, attach, quads, rate = output_slices(params.n)
    np.testing.assert_allclose(model.y_hover[v], 0.0, atol=1e-12)
    np.testing.assert_allclose(model.y_hover[payload], scenario.target, atol=1e-12)
    assert np.all(model.y_hover[quads].reshape(-1, 3)[:, 2] > model.y_hover[attach])
    np.testing.assert_allclose(model.y_hover[rate], 0.0, atol=1e-12)
    assert model.rate_axes.tolist() == [0.0, 1.0, 1.0] and model.braking_radius < 1 + 1e-9
