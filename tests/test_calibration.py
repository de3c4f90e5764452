"""Calibrated numbers in the model (model/calibration.py) and the calibration flights that
measure them (control/excitation.py, qpdrake/calibrate.py)."""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from qpdrake.calibrate import calibration_scenario
from qpdrake.control.excitation import ExcitationSettings
from qpdrake.flight import fly
from qpdrake.resolve import prepare, resolve
from qpdrake.scenario import ScenarioError, load_scenario

ROD = "two_quad_rod_airborne"


def _scenario(text="{}", name=ROD):
    return load_scenario(scenario_name=name, scenario_text=text)


def test_calibration_replaces_the_preset_numbers_and_names_bad_fields():
    plain = _scenario().system.build()
    cal = _scenario("{system: {calibration: {payload_mass: 0.03, cable_lengths: [0.49, 0.52], "
                    "thrust_scales: [0.9, 1.1], pid_gain_scales: [[1, 1, 1], [0.5, 0.6, 2]]}}}")
    p = cal.system.build()
    assert p.payload.mass == 0.03
    np.testing.assert_allclose(np.asarray(p.payload.inertia),
                               np.asarray(plain.payload.inertia) * 0.03 / plain.payload.mass)
    assert [c.length for c in p.cables] == [0.49, 0.52]
    assert [q.thrust_scale for q in p.quads] == [0.9, 1.1]
    np.testing.assert_allclose(p.quads[1].attitude_pid.kd,
                               np.multiply(plain.quads[1].attitude_pid.kd, [0.5, 0.6, 2]))
    assert p.quads[0].attitude_pid == plain.quads[0].attitude_pid
    for text, message in (
            ("{thrust_scales: [0.9]}", r"calibration\.thrust_scales: expected 2 numbers"),
            ("{cable_lengths: [0.5, -1]}", r"calibration\.cable_lengths\[1\]: must be positive"),
            ("{payload_mass: 0}", r"calibration\.payload_mass: must be a positive"),
            ("{pid_gain_scales: [[1, 1], [1, 1, 1]]}", r"pid_gain_scales\[0\]: expected 3")):
        with pytest.raises(ScenarioError, match=message):
            resolve(_scenario("{system: {calibration: %s}}" % text))


def _flight(text, engine="compiled"):
    sc = _scenario("{simulation: {duration: 3.0, engine: %s}, %s}" % (engine, text))
    _, logs, info = fly(prepare(sc), progress=False)
    assert not info["crashed"]
    return logs


@pytest.mark.parametrize("engine", ["compiled", "drake"])
def test_a_right_calibration_flies_weak_motors_as_the_nominal_flight(engine):
    # The model says the motors give 0.8 of the map and the world agrees (truth neutral):
    # the ground asks 1/0.8 of the map, so the bodies move exactly as on a right map.
    nominal = _flight("", engine)
    weak = _flight("system: {preset: paper_rod, cable_length: 0.5, calibration: "
                   "{thrust_scales: [0.8, 0.8]}}", engine)
    np.testing.assert_allclose(weak["true_state"][1], nominal["true_state"][1], atol=1e-9)
    # An uncalibrated model on the same weak motors (truth: 0.8 of what it believes) sags.
    sag = _flight("truth: {thrust_scale: 0.8}", "compiled")
    assert sag["true_state"][1][-1, 2] < nominal["true_state"][1][-1, 2] - 0.2


def test_the_ground_sends_the_calibrated_map_and_the_world_gives_its_own():
    # Model 0.8, world 0.8 x 1.25 = 1: the ground over-asks, the drones climb.
    nominal = _flight("")
    logs = _flight("system: {preset: paper_rod, cable_length: 0.5, calibration: "
                   "{thrust_scales: [0.8, 0.8]}}, truth: {thrust_scale: 1.25}")
    assert logs["true_state"][1][-1, 2] > nominal["true_state"][1][-1, 2] + 0.2
    # what the drones hold is the map's newtons: the wanted thrust / 0.8
    sent, held = logs["commands_sent"][1], logs["commands"][1]
    np.testing.assert_allclose(held[1:, 3::4], sent[:-1, 3::4], rtol=1e-12)


def test_the_excitation_is_zero_mean_bounded_and_ends():
    ex = ExcitationSettings(step="attitude", drone=1, lean_deg=2.5).validate(2, 8.0)
    t = np.arange(-1.0, ex.duration_s() + 1.0, 0.001)
    u = np.array([ex.offset(tau, 0.6) for tau in t])
    assert np.abs(u[:, 0]).max() == pytest.approx(np.radians(2.5))
    assert np.abs(u[:, 1]).max() == pytest.approx(np.radians(2.5))
    assert abs(u[:, 0].sum() * 0.001) < 1e-3 * np.radians(2.5)      # doublets: no net lean
    assert not u[(t < 0) | (t > ex.duration_s())].any()
    assert not u[:, 2:].any()
    thrust = ExcitationSettings(step="thrust", thrust_share=0.05)
    u = np.array([thrust.offset(tau, 0.6)[3] for tau in np.arange(0, thrust.duration_s(), 0.01)])
    assert u.max() == pytest.approx(0.03) and u.min() == pytest.approx(-0.03)
    for field, value, message in (("step", "spin", "excitation.step"),
                                  ("drone", 2, r"excitation\.drone"),
                                  ("lean_deg", 5.0, r"lean_deg: must be in \(0, 4\]")):
        with pytest.raises(ValueError, match=message):
            ExcitationSettings(**{field: value, "step": "attitude"} if field != "step"
                               else {"step": value}).validate(2, 8.0)


@pytest.mark.parametrize("step", ["attitude", "yaw", "thrust", "hover"])
def test_each_calibration_flight_flies_safely_and_moves_its_drone(step):
    sc = calibration_scenario(_scenario(), step, 1)
    flight, logs, info = fly(prepare(sc), progress=False)
    assert not info["crashed"]
    t, X = logs["true_state"]
    states = [flight.layout.unpack(x) for x in X]
    rpy = np.degrees([RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(s.R[1])).vector()
                      for s in states])
    ex = sc.excitation
    during = (t >= ex.start_s) & (t < ex.start_s + ex.duration_s())
    if step == "attitude":
        # drone 1 leans most of the doublet's 2.5 deg, and never past the envelope's 8
        assert np.abs(rpy[during, 0]).max() > 1.5 and np.abs(rpy[during, 1]).max() > 1.5
        assert np.abs(rpy[:, :2]).max() < 8.0
    elif step == "yaw":
        assert np.abs(rpy[during, 2]).max() > 7.0
    elif step == "thrust":
        z = np.array([s.x0[2] for s in states])
        assert np.ptp(z[during]) > 0.01
    else:
        z = np.array([s.x0[2] for s in states])
        assert np.ptp(z) > 0.35          # three held heights, 0.2 m apart


def test_calibrate_and_identify_name_what_is_wrong(tmp_path, capsys):
    from qpdrake.cli import main
    bad = tmp_path / "x.mcap"
    bad.write_text("not a log")
    assert main(["identify", str(bad), "--scenario_name", ROD,
                 "--output_dir", str(tmp_path / "id")]) == 2
    assert "x.mcap: not an MCAP file" in capsys.readouterr().err
    assert main(["calibrate", "--scenario_name", ROD, "--step", "attitude", "--drone", "7",
                 "--output_dir", str(tmp_path / "c")]) == 2
    assert "excitation.drone: expected a drone index in [0, 1], got 7" in capsys.readouterr().err
    assert not (tmp_path / "c").exists() and not (tmp_path / "id").exists()
