#!/usr/bin/env bash
# The main job: sets up .venv if needed, then flies the default scenario (the paper's
# three-quad triangle) end to end. Results go to ${1:-out/main}: metrics.json,
# trajectory.npz, the plots, replay.html, the block diagram and the resolved scenario.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
out="${1:-out/main}"
exec .venv/bin/qpdrake simulate --scenario_name three_quad_triangle --output_dir "$out"
