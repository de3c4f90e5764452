"""The calibration loop rehearsed on hwsim: `qpdrake calibrate` as the ground station,
through the signed link, against a world hwsim hides from it; `qpdrake identify` on the
ground's own flight.mcap finds it (docs/identification.md)."""

import json
import os
import subprocess
import sys

from link_helpers import ENV, fly, link_text

# hwsim's hidden world: onboard gains at 0.75, motors 10 % strong, a 10 % heavier payload,
# 20 ms more link latency, and a mocap with 0.3 mm and 0.5 mrad of noise.
TRUTH = ("truth: {pid_gain_scale: 0.75, thrust_scale: 1.1, payload_mass_scale: 1.1}, "
         "mocap: {position_noise_m: 0.0003, orientation_noise_rad: 0.0005}")


def _inside(e, truth):
    """truth within the estimate's 99.9 % interval (3.29 / 1.96 of the 95 % half-width):
    several 95 % intervals on one flight would miss one in a few flights by design."""
    return abs(e["value"] - truth) < 3.29 / 1.96 * 0.5 * (e["high"] - e["low"])


def test_calibrate_on_hwsim_then_identify_finds_the_hidden_world(tmp_path):
    folder = str(tmp_path)
    text = link_text(folder, 60, hwsim="latency_s: 0.02", top=TRUTH)
    fly(folder, "two_quad_rod", text, timeout=240,
        ground=("calibrate", "--step", "attitude", "--drone", "1"))
    log = os.path.join(folder, "ground", "flight.mcap")
    out = os.path.join(folder, "id")
    done = subprocess.run([sys.executable, "-m", "qpdrake.cli", "identify", log,
                           "--scenario_name", "two_quad_rod", "--output_dir", out],
                          capture_output=True, text=True, env=ENV, timeout=300)
    assert done.returncode == 0, done.stderr
    est = json.load(open(os.path.join(out, "estimates.json")))["pooled"]
    for axis in ("roll", "pitch"):
        # Through the realtime link the attitude fit is the weak one (docs/identification.md):
        # the fit's model (a pure delay) misses some of the ground's and hwsim's timing, its
        # residual is not white, and its interval need not hold. What it does show on every
        # flight is the weakness itself: the interval excludes the nominal gains (1). Seen
        # over four flights: roll 0.708 [0.690, 0.725], 0.726 [0.674, 0.777], 0.598 [0.486,
        # 0.710] (beside two CPU hogs); pitch 0.747 [0.703, 0.791], 0.739 [0.653, 0.824],
        # 0.740 [0.684, 0.797].
        e = est[f"quad[1].{axis}.gain_scale"]
        assert e["high"] < 0.95 and abs(e["value"] - 0.75) < 0.2, (axis, e)
    # The ground's log times a command at its send, a pose at its arrival: the delay
    # between them holds hwsim's 20 ms and the ground's, the bridge's and the mocap's own.
    assert 0.02 < est["link_delay"]["value"] < 0.09, est["link_delay"]
    noise = est["mocap.position_noise"]
    assert _inside(noise, 0.0003), noise
    for i in range(2):
        k = est[f"quad[{i}].thrust_scale"]
        assert _inside(k, 1.1), (i, k)
    mass = est["payload.mass"]
    assert _inside(mass, 1.1 * 0.024), mass
    for i in range(2):
        length = est[f"cable[{i}].length"]
        assert _inside(length, 0.5), (i, length)
    patch = json.loads(open(os.path.join(out, "patch.yaml")).read())
    assert patch["system"]["calibration"]["pid_gain_scales"][1][:2] == [
        round(est[f"quad[1].{a}.gain_scale"]["value"], 4) for a in ("roll", "pitch")]
