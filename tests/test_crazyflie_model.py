"""The Crazyflie as qpdrake models it (qpdrake/model/crazyflie.py): profiles, thrust curve,
the firmware's PID cascade reduced to one loop, and the payload each airframe can carry."""

import dataclasses
import math

import numpy as np
import pytest

from qpdrake.cli import main
from qpdrake.model.crazyflie import (BUILT_IN, MAX_THRUST_UNITS, MIN_THRUST_UNITS,
                                     CrazyflieProfileError, load_crazyflie_profile)
from qpdrake.model.hover import HOVER_HEADROOM, hover_headroom_check, payload_capacity_kg
from qpdrake.model.presets import make_system, triangle_plate_payload

G = 9.81


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_built_in_profile_loads_and_gives_a_valid_quad(name):
    p = load_crazyflie_profile(name)
    q = p.quad_params()
    assert q.name == name and q.mass == p.mass_kg
    # The most a setpoint can ask is the firmware's 60000 of 65535 units.
    assert q.max_thrust == pytest.approx(p.thrust_curve[1] * MAX_THRUST_UNITS / 65535)
    # Every Crazyflie hovers alone with thrust to spare, at less than the clamp.
    assert p.mass_kg * G < 0.8 * q.max_thrust


def test_the_thrust_map_is_the_firmwares_and_its_inverse_is_exact():
    p = load_crazyflie_profile("crazyflie21")
    # Bitcraze's figure: a 34 g Crazyflie (with deck and markers) hovers near 45 500 units.
    assert 45000 < p.thrust_units(0.034 * G) < 46000
    for units in (MIN_THRUST_UNITS, 12345, 38842, MAX_THRUST_UNITS):
        assert p.thrust_units(p.thrust_newtons(units)) == units
    # The rpyt commander's rules: below 1000 is off, above 60000 is 60000.
    assert p.thrust_newtons(999) == 0.0 and p.thrust_newtons(500) == 0.0
    assert p.thrust_newtons(65000) == p.thrust_newtons(MAX_THRUST_UNITS)
    assert p.thrust_units(math.nan) == 0 and p.thrust_units(-1.0) == 0
    assert p.thrust_units(10.0) == MAX_THRUST_UNITS
    # A lab's quadratic fit inverts as exactly.
    fit = dataclasses.replace(p, thrust_curve=[0.002, 0.25, 0.22]).validate()
    for units in (2000, 30000, 59999):
        assert abs(fit.thrust_units(fit.thrust_newtons(units)) - units) <= 1


def test_bad_profiles_are_refused_by_field(tmp_path):
    good = load_crazyflie_profile("crazyflie21")
    for field, value, said in (("mass_kg", -0.03, "mass_kg"),
                               ("thrust_curve", [0.0, -0.48, 0.0], "thrust_curve"),
                               ("ground_link_timeout_s", 0.6, "ground_link_timeout_s"),
                               ("inertia_kg_m2", [1e-5, 0.0, 1e-5], "inertia_kg_m2")):
        with pytest.raises(CrazyflieProfileError, match=said):
            dataclasses.replace(good, **{field: value}).validate()
    bad = tmp_path / "cf.yaml"
    bad.write_text("name: cf\nmass_kgg: 0.03\n")
    with pytest.raises(CrazyflieProfileError, match="cf.yaml"):
        load_crazyflie_profile(str(bad))
    with pytest.raises(CrazyflieProfileError, match="cannot read"):
        load_crazyflie_profile(str(tmp_path / "missing.yaml"))


def _firmware_cascade_step(p, axis, step_rad, t_end, dt=0.002, sub=20):
    """One axis of the firmware's controller (controller_pid.c at 500 Hz, pid.c: attitude PID
    -> rate setpoint -> rate PID with its D term -> mixer units, int16-saturated) on the rigid
    body J w' = c u, integrated finely between the 2 ms samples; angle (rad) at each sample."""
    a, r = p.attitude_pid, p.rate_pid
    J = p.inertia_kg_m2[axis]
    c = p.moment_per_unit()[axis]
    theta = w = 0.0
    ia = ir = 0.0
    prev_w = 0.0
    rate_kd = 0.0
    out = []
    for _ in range(int(round(t_end / dt))):
        e = math.degrees(step_rad - theta)
        ia = min(max(ia + e * dt, -a.integration_limit[axis]), a.integration_limit[axis])
        rate_sp = a.kp[axis] * e + a.ki[axis] * ia - a.kd[axis] * math.degrees(w)
        re = rate_sp - math.degrees(w)
        ir = min(max(ir + re * dt, -r.integration_limit[axis]), r.integration_limit[axis])
        # pid.c differentiates the measurement, not the error (no kick on a step). The
        # rate loop's D acts through the motors' lag and its 2-pole filter, which this rigid
        # body has not: with a zero-order hold alone it rings, so it is left out here as it
        # is in the reduction (its docstring), and the test checks the rest of the cascade.
        u = r.kp[axis] * re + r.ki[axis] * ir - rate_kd * math.degrees(w - prev_w) / dt
        prev_w = w
        u = min(max(u, -32767.0), 32767.0)
        h = dt / sub
        for _ in range(sub):
            w += c * u / J * h
            theta += w * h
        out.append(theta)
    return np.array(out)


def _reduced_step(p, axis, step_rad, t_end, dt=0.002, sub=20):
    """The same body under the reduced one-loop PID (AttitudePidGains), continuous."""
    g = p.reduced_attitude_pid()
    J = p.inertia_kg_m2[axis]
    limit = p.moment_per_unit()[axis] * 32767.0
    theta = w = integ = 0.0
    out = []
    h = dt / sub
    for _ in range(int(round(t_end / dt))):
        for _ in range(sub):
            e = step_rad - theta
            integ = min(max(integ + e * h, -g.integral_limit[axis]), g.integral_limit[axis])
            m = g.kp[axis] * e + g.ki[axis] * integ - g.kd[axis] * w
            w += min(max(m, -limit), limit) / J * h
            theta += w * h
        out.append(theta)
    return np.array(out)


def _rise_and_settle(y, target, dt=0.002):
    """10-90 % rise time and the 5 % settling time, s."""
    t10 = np.argmax(y >= 0.1 * target) * dt
    t90 = np.argmax(y >= 0.9 * target) * dt
    outside = np.nonzero(np.abs(y - target) > 0.05 * target)[0]
    return t90 - t10, (outside[-1] + 1) * dt


@pytest.mark.parametrize("name,axis", [("crazyflie21", 0), ("crazyflie21_upgrade", 1),
                                       ("crazyflie21_brushless", 0), ("crazyflie21", 2)])
def test_the_reduced_pid_responds_as_the_firmwares_cascade(name, axis):
    """A 5 deg attitude step: the one-loop PID the model flies rises and settles as the
    firmware's discrete cascade does, within 10 %, and neither overshoots by over 10 %."""
    p = load_crazyflie_profile(name)
    step = math.radians(5.0)
    t_end = 3.0
    fw = _firmware_cascade_step(p, axis, step, t_end)
    red = _reduced_step(p, axis, step, t_end)
    rise_fw, settle_fw = _rise_and_settle(fw, step)
    rise_red, settle_red = _rise_and_settle(red, step)
    print(f"{name} axis {axis}: rise {1e3 * rise_fw:.1f} / {1e3 * rise_red:.1f} ms, settle "
          f"{1e3 * settle_fw:.0f} / {1e3 * settle_red:.0f} ms, peaks "
          f"{fw.max() / step:.3f} / {red.max() / step:.3f}")
    assert rise_red == pytest.approx(rise_fw, rel=0.1)
    assert settle_red == pytest.approx(settle_fw, rel=0.1)
    assert fw.max() < 1.1 * step and red.max() < 1.1 * step
    assert abs(fw[-1] - step) < 0.05 * step and abs(red[-1] - step) < 0.05 * step


def test_payload_capacity_is_where_the_headroom_check_flips():
    """The capacity each profile states is the payload share at which linearize's hover
    check starts to refuse: just below it passes, just above it fails."""
    for name, expected_g in (("crazyflie21", 3.3), ("crazyflie21_upgrade", 15.9),
                             ("crazyflie21_brushless", 14.5)):
        q = load_crazyflie_profile(name).quad_params()
        cap = payload_capacity_kg(q, 0.9, HOVER_HEADROOM)
        assert 1000 * cap == pytest.approx(expected_g, abs=0.05)
        for share, refused in ((cap - 1e-4, False), (cap + 1e-4, True)):
            params = make_system(triangle_plate_payload(mass=3 * share), q)
            assert bool(hover_headroom_check(params, 0.9)) == refused


def test_linearize_refuses_a_triangle_the_stock_crazyflie_cannot_carry(capsys):
    status = main(["linearize", "--scenario_name", "three_crazyflie_triangle",
                   "--scenario_text", "{system: {quad: crazyflie21}}"])
    err = capsys.readouterr().err
    assert status == 1
    assert "quads[0], quads[1], quads[2] (crazyflie21)" in err and "3.3 g" in err
