"""ThrustToAttitude: exact round trip, small-angle agreement, tilt and thrust clamps, scalars."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.math import RollPitchYaw, RotationMatrix

from qpdrake import paper_triangle_system
from qpdrake.control.thrust_map import ThrustToAttitude, ThrustToAttitude_

HOVER = [0.60, 0.65, 0.70]  # N, different per quad so a mixed-up index shows


def _system(mode, yaw_d=None):
    return ThrustToAttitude(paper_triangle_system().quads, HOVER, mode=mode, yaw_d=yaw_d)


def _commands(system, u):
    context = system.CreateDefaultContext()
    system.get_input_port().FixValue(context, np.ravel(u))
    return system.get_output_port().Eval(context).reshape(-1, 4)


def _b3(roll, pitch, yaw):
    """The brief's closed form of R e3, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.array([np.cos(roll) * np.sin(pitch) * np.cos(yaw) + np.sin(roll) * np.sin(yaw),
                     np.cos(roll) * np.sin(pitch) * np.sin(yaw) - np.sin(roll) * np.cos(yaw),
                     np.cos(roll) * np.cos(pitch)])


def _directions(rng, k, tilt_lo, tilt_hi):
    tilt = rng.uniform(tilt_lo, tilt_hi, k)
    az = rng.uniform(-np.pi, np.pi, k)
    return np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], 1)


def test_ports_and_feedthrough():
    for mode in ("small_angle", "exact"):
        system = _system(mode)
        assert system.get_input_port().get_name() == "thrust_vectors"
        assert system.get_input_port().size() == 9
        assert system.get_output_port().get_name() == "commands"
        assert system.get_output_port().size() == 12
        assert system.num_continuous_states() == 0
        assert system.HasDirectFeedthrough(0, 0)
    with pytest.raises(ValueError, match="mode"):
        _system("linear")
    with pytest.raises(ValueError, match="hover_thrusts"):
        ThrustToAttitude(paper_triangle_system().quads, [0.6, 0.6])


def test_b3_formula_is_drakes_roll_pitch_yaw():
    rng = np.random.default_rng(0)
    for rpy in rng.uniform(-1.5, 1.5, (10, 3)):
        R = RotationMatrix(RollPitchYaw(rpy)).matrix()
        np.testing.assert_allclose(_b3(*rpy), R[:, 2], atol=1e-15)


def test_hover_gives_level_hover_commands():
    for mode in ("small_angle", "exact"):
        out = _commands(_system(mode), np.column_stack([np.zeros((3, 2)), HOVER]))
        np.testing.assert_array_equal(out[:, :3], 0.0)
        np.testing.assert_allclose(out[:, 3], HOVER, rtol=1e-15)


def test_exact_round_trip_with_yaw():
    rng = np.random.default_rng(1)
    max_tilt = np.radians(paper_triangle_system().quads[0].max_tilt_deg)
    for _ in range(20):
        yaw = rng.uniform(-np.pi, np.pi, 3)
        system = _system("exact", yaw_d=yaw)
        b = _directions(rng, 3, 0.0, 0.99 * max_tilt)
        magnitude = rng.uniform(0.1, 0.9, 3)
        out = _commands(system, b * magnitude[:, None])
        np.testing.assert_allclose(out[:, 2], yaw, atol=0)
        np.testing.assert_allclose(out[:, 3], magnitude, rtol=1e-14)
        for i in range(3):
            np.testing.assert_allclose(_b3(*out[i, :3]), b[i], atol=1e-14)


def test_small_angle_formula_and_first_order_agreement_with_exact():
    yaw = np.array([0.0, 0.7, -2.0])
    small, exact = _system("small_angle", yaw), _system("exact", yaw)
    # The linear map itself, yaw 0 on quad 0: pitch = u_x / f_ie, roll = -u_y / f_ie.
    u = np.array([[0.02, 0.03, 0.55], [0.0, 0.0, 0.6], [0.0, 0.0, 0.6]])
    out = _commands(small, u)
    np.testing.assert_allclose(out[0], [-0.03 / HOVER[0], 0.02 / HOVER[0], 0.0, 0.55],
                               rtol=1e-14)
    # At the hover-thrust magnitude the two maps agree to first order: the thrust
    # differs by f_ie (1 - cos a) (second order), the angles by O(a^3).
    azimuth = np.array([0.3, 2.0, -1.2])
    errors = []
    for a in (0.1, 0.05, 0.025):
        b = np.stack([np.sin(a) * np.cos(azimuth), np.sin(a) * np.sin(azimuth),
                      np.full(3, np.cos(a))], 1)
        u = b * np.array(HOVER)[:, None]
        d = _commands(small, u) - _commands(exact, u)
        np.testing.assert_allclose(d[:, 3], -np.array(HOVER) * (1 - np.cos(a)), rtol=1e-10)
        errors.append(np.max(np.abs(d[:, :2])))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert errors[0] < 0.1 ** 3  # the angles' difference is third order
    np.testing.assert_allclose(ratios, 8.0, rtol=0.02)


@pytest.mark.parametrize("mode", ["small_angle", "exact"])
def test_steep_request_is_clamped_to_max_tilt_in_the_same_direction(mode):
    yaw = np.array([0.0, 0.4, 2.5])
    system = _system(mode, yaw)
    max_tilt = np.radians(paper_triangle_system().quads[0].max_tilt_deg)
    rng = np.random.default_rng(2)
    for _ in range(10):
        b = _directions(rng, 3, np.radians(60), np.radians(60))
        out = _commands(system, b * np.array(HOVER)[:, None])
        for i in range(3):
            b3 = _b3(*out[i, :3])
            tilt = np.arccos(np.clip(b3[2], -1, 1))
            np.testing.assert_allclose(tilt, max_tilt, rtol=1e-12)
            heading = b3[:2] / np.linalg.norm(b3[:2])
            np.testing.assert_allclose(heading, b[i, :2] / np.linalg.norm(b[i, :2]),
                                       atol=1e-12)
    # A pure pitch request is clamped on pitch alone, exactly to the limit.
    out = _commands(system, [[1.0, 0.0, 0.2], [0, 0, 0.6], [0, 0, 0.6]])
    np.testing.assert_allclose(out[0, :2], [0.0, max_tilt], atol=1e-15)


def test_thrust_clamps_and_degenerate_requests():
    max_thrust = paper_triangle_system().quads[0].max_thrust
    exact, small = _system("exact"), _system("small_angle")
    u = [[0.0, 0.0, 5.0], [0.0, 0.0, 0.0], [0.0, 0.0, -0.5]]
    out = _commands(exact, u)
    np.testing.assert_array_equal(out[:, 3], [max_thrust, 0.0, 0.5])
    np.testing.assert_array_equal(out[:, :3], 0.0)  # zero and straight down: level
    out = _commands(small, u)
    np.testing.assert_array_equal(out[:, 3], [max_thrust, 0.0, 0.0])
    np.testing.assert_array_equal(out[:, :3], 0.0)
    # A huge horizontal request in small-angle mode: still the limit, same direction.
    out = _commands(small, [[-50.0, 0.0, 0.6], [0, 0, 0.6], [0, 0, 0.6]])
    max_tilt = np.radians(paper_triangle_system().quads[0].max_tilt_deg)
    np.testing.assert_allclose(out[0, :2], [0.0, -max_tilt], atol=1e-15)


@pytest.mark.parametrize("mode", ["small_angle", "exact"])
def test_autodiff_matches_float_and_central_differences(mode):
    yaw = np.array([0.3, -1.0, 2.0])
    system = _system(mode, yaw)
    ad = system.ToAutoDiffXd()
    assert isinstance(ad, ThrustToAttitude_[AutoDiffXd])
    assert ad.mode == mode
    # Quad 0 within the tilt limit, quad 1 clamped on tilt, quad 2 within it.
    u = np.array([[0.05, -0.08, 0.6], [0.5, 0.3, 0.4], [-0.1, 0.02, 0.7]])
    out = _commands(system, u)
    out_ad = _commands(ad, InitializeAutoDiff(u.ravel()).ravel())
    np.testing.assert_allclose(ExtractValue(out_ad.ravel()).ravel(), out.ravel(),
                               rtol=1e-14, atol=1e-15)
    jac = ExtractGradient(out_ad.ravel())
    h = 1e-6
    fd = np.array([(_commands(system, u.ravel() + h * e) - _commands(system, u.ravel() - h * e))
                   .ravel() / (2 * h) for e in np.identity(9)]).T
    assert np.max(np.abs(jac)) > 0.5
    np.testing.assert_allclose(jac, fd, atol=1e-7)
