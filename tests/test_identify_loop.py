"""The calibration loop closed on a hidden world (docs/identification.md): calibration
flights on it, `identify` on their flight.mcap files, the gains designed again on the patch,
and the paper's square flown on the same world by both designs."""

import dataclasses
import json

import numpy as np
import pytest

from qpdrake.calibrate import calibration_scenario
from qpdrake.flight import fly, write_outputs
from qpdrake.identify.compare import tracking
from qpdrake.identify.flights import identify_logs
from qpdrake.identify.patch import write_identification
from qpdrake.resolve import prepare
from qpdrake.scenario import load_scenario

ROD = "two_quad_rod_airborne"
MOCAP = "mocap: {position_noise_m: 0.0005, orientation_noise_rad: 0.001, seed: 3}"
# The hidden world: motors 15 % strong, onboard gains at 0.7, two frames (20 ms) more link
# latency, a 20 % heavier payload.
TRUTH = "truth: {thrust_scale: 1.15, pid_gain_scale: 0.7, command_latency_frames: 2, " \
        "payload_mass_scale: 1.2}"


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    folder = tmp_path_factory.mktemp("calibration")
    base = load_scenario(scenario_name=ROD, scenario_text="{%s, %s}" % (TRUTH, MOCAP))
    logs = []
    for step, drone in (("attitude", 0), ("attitude", 1), ("hover", 0)):
        sc = calibration_scenario(base, step, drone)
        flight, run_logs, info = fly(prepare(sc), progress=False)
        assert not info["crashed"], (step, drone, info["crash_reason"])
        out = folder / f"{step}{drone}"
        write_outputs(str(out), sc, f"{step}{drone}", flight, run_logs, info, replay=False)
        logs.append(str(out / "flight.mcap"))
    result, params = identify_logs(logs, base)
    patch = write_identification(str(folder / "id"), result, params, base.gain_design, logs,
                                 base.mocap.rate_hz)
    return base, result, patch, folder


def test_identify_recovers_the_hidden_world_within_its_intervals(identified):
    base, result, patch, _ = identified
    nominal = base.system.build()
    truth = {"quad[0].thrust_scale": 1.15, "quad[1].thrust_scale": 1.15,
             "payload.mass": 1.2 * nominal.payload.mass,
             "cable[0].length": 0.5, "cable[1].length": 0.5,
             # compute_delay_s and the two frames of latency
             "link_delay": base.compute_delay_s + 2 / base.mocap.rate_hz,
             "mocap.position_noise": 0.0005}
    for i in range(2):
        for axis in ("roll", "pitch"):
            truth[f"quad[{i}].{axis}.gain_scale"] = 0.7
    # One draw of thirteen 95 % intervals misses one in two runs by design: here each
    # truth must lie within its 99.9 % interval (3.29 / 1.96 the 95 % half-width, so no
    # verdict hangs on the draw); that the 95 % ones hold 19 in 20 is for many seeds to
    # show (tests/test_identify_fits.py, and the 20-seed runs in docs/identification.md).
    wide = 3.29 / 1.96
    for name, value in truth.items():
        e = result.pooled[name]
        assert abs(e.value - value) < wide * e.half_width, (name, value, str(e))
        # and informative: 3 % of the value, the delay within 2 ms, the noise 10 % (it is
        # measured on the still hover before each excitation only)
        limit = {"link_delay": 0.002, "mocap.position_noise": 0.1 * value}.get(
            name, 0.03 * abs(value))
        assert e.half_width < limit, str(e)
    cal = patch["system"]["calibration"]
    np.testing.assert_allclose(cal["thrust_scales"], 1.15, rtol=0.01)
    np.testing.assert_allclose(cal["payload_mass"], 0.0288, rtol=0.03)
    # the loop's delay the design holds on: the link's plus the ground's 1.5 frames
    assert patch["gain_design"]["design_delay_s"] == pytest.approx(0.022 + 0.015, abs=0.002)


def test_the_redesign_flies_the_same_world_closer_to_its_design(identified):
    base, _, patch, folder = identified
    # The same true world for both: the nominal scenario's, whatever each model believes.
    nominal = prepare(base)
    text = json.dumps(patch)[:-1] + ', "truth": {"command_latency_frames": 2}}'
    redesigned = prepare(load_scenario(scenario_name=ROD, scenario_text=text))
    redesigned = dataclasses.replace(redesigned, world=nominal.world)
    assert redesigned.world.quads[0].thrust_scale == pytest.approx(1.15)
    assert redesigned.nominal.quads[0].thrust_scale == pytest.approx(1.15, rel=0.01)
    longer = "{simulation: {duration: 40}}"
    _, reference, _ = fly(prepare(load_scenario(scenario_name=ROD, scenario_text=longer)),
                          progress=False)
    out = {}
    for label, setup in (("nominal", nominal), ("redesigned", redesigned)):
        setup.scenario.simulation.duration = 40.0
        flight, logs, info = fly(setup, progress=False)
        assert not info["crashed"], label
        out[label] = tracking(setup.scenario, logs, reference, flight.layout)
    (folder / "comparison.json").write_text(json.dumps(out, indent=2))
    nom, red = out["nominal"], out["redesigned"]
    # measured: RMS 23.7 cm -> 0.6 cm; the nominal gains never settle (the strong motors
    # hold the payload 24 cm high), the redesign within 2 cm in about 5 s
    assert red["rms_m"] < 0.25 * nom["rms_m"], out
    assert red["final_m"] < 0.02 < nom["final_m"], out
    assert red["settling_s"] < nom["settling_s"], out
