"""Scenario files, overrides, error messages, saved gains, and the linearize CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from qpdrake.cli import main
from qpdrake.resolve import resolve
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario, scenario_names


def test_named_scenarios_load():
    names = scenario_names(DEFAULT_SCENARIO_FILE)
    assert {"two_quad_rod", "two_quad_rod_uncontrolled", "three_quad_triangle"} <= set(names)
    rod = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod")
    assert rod.system.build().n == 2 and rod.pac_cac
    tri = load_scenario(DEFAULT_SCENARIO_FILE, "three_quad_triangle",
                        "{system: {cable_length: 0.7}, thrust_map: exact}")
    assert tri.system.build().cables[2].length == 0.7 and tri.thrust_map == "exact"
    assert tri.leader.natural_frequency == [1.0, 1.0, 1.5]      # untouched by the override


@pytest.mark.parametrize("text, message", [
    ("{leader: {dampin: [1, 1, 1]}}", r"leader\.dampin: unknown field"),
    ("{system: {cable_length: abc}}", r"system\.cable_length: expected a number"),
    ("{system: {preset: custom, custom: {payload: {mass: -1, attachment_points: [[0, 0, 0]]},"
     " quads: [{}], cables: [{}]}}}", r"system\.custom\.payload\.mass: must be positive"),
    ("{system: {preset: blimp}}", r"system\.preset"),
    ("{target: [0, 0]}", r"target: expected 3 numbers"),
    ("{leader: {feedback: eyes}}", r"leader\.feedback"),
    ("{gains: {K_eta0: [[[1, 0, 0]]]}}", r"gains\.K_eta0"),
    ("{pac_cac: maybe}", r"pac_cac: expected true or false"),
    ("{pilot: {kind: recorded, recorded_file: nope.csv}}", r"pilot\.recorded_file: no such file"),
    ("{pilot: {waypoints: [{time: 0, position: [0, 0, 1]}, {time: 0, position: [1, 0, 1]}]}}",
     r"pilot\.waypoints\[1\]\.time: must increase"),
    ("{simulation: {duration: -1}}", r"simulation\.duration: must be positive"),
    ("{mocap: {rate_hz: 0}}", r"mocap\.rate_hz: must be positive"),
])
def test_bad_fields_are_named(text, message):
    # Fields alone (load_scenario) or what needs the mechanism built (resolve).
    with pytest.raises(ScenarioError, match=message):
        resolve(load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod", text))


def test_bad_file_and_name(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(str(tmp_path / "missing.yaml"), "x")
    with pytest.raises(ScenarioError, match=r"'nope' is not in .* \(it has two_quad_rod"):
        load_scenario(DEFAULT_SCENARIO_FILE, "nope")


def test_linearize_json_and_saved_gains_reproduce(tmp_path, capsys):
    saved = tmp_path / "rod.yaml"
    assert main(["linearize", "--scenario_name", "two_quad_rod", "--json",
                 "--save_scenario", str(saved)]) == 0
    first = json.loads(capsys.readouterr().out)
    for key in ["open_loop_eigenvalues", "closed_loop_eigenvalues", "spectral_abscissa",
                "uncontrollable_modes", "gains"]:
        assert key in first
    assert all(len(pair) == 2 for pair in first["closed_loop_eigenvalues"])
    assert main(["linearize", "--scenario_file", str(saved), "--scenario_name", "two_quad_rod",
                 "--json"]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["gain_source"] == "scenario"
    np.testing.assert_allclose(second["gains"]["K_xi"], first["gains"]["K_xi"], rtol=1e-12)
    assert second["spectral_abscissa"] == pytest.approx(first["spectral_abscissa"], rel=1e-9)


def test_linearize_cli_errors():
    result = subprocess.run([sys.executable, "-m", "qpdrake.cli", "linearize", "--scenario_name",
                             "two_quad_rod", "--scenario_text", "{leader: {kp: 1}}"],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "leader.kp: unknown field" in result.stderr
