"""The main job's plant demonstration and the CLI, end to end on a short run."""

import base64
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from qpdrake.cli import main


def test_demo_writes_its_outputs(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--output_dir", str(out), "--duration", "2"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["duration_s"] == pytest.approx(2.0)
    assert metrics["conserved_quantity_drift_rel"] < 1e-6
    assert metrics["swing_energy_J"] > 1e-3
    assert metrics["min_tension_N"] > 0 and metrics["slack_events"] == []
    log = np.load(out / "trajectory.npz")
    assert log["state"].shape == (len(log["t"]), len(log["state_names"]))
    assert (out / "demo.png").stat().st_size > 10_000
    # Meshcat inlines the scene as base64 msgpack: decode it to see what was drawn.
    html = (out / "replay.html").read_text()
    blobs = re.findall(r'"([A-Za-z0-9+/=]{2000,})"|base64,([A-Za-z0-9+/=]{200,})', html)
    blobs = [a or b for a, b in blobs]
    scene = b"".join(base64.b64decode(b + "=" * (-len(b) % 4)) for b in blobs)
    for name in (b"payload", b"quad1", b"cable1", b"scale"):
        assert name in scene, name


def test_cli_rejects_bad_arguments(tmp_path):
    result = subprocess.run([sys.executable, "-m", "qpdrake.cli", "demo", "--output_dir",
                             str(tmp_path / "x"), "--duration", "-3"],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert "--duration" in result.stderr and "must be positive" in result.stderr
    assert not (tmp_path / "x").exists()
