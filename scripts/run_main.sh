#!/usr/bin/env bash
# The main job: sets up .venv if needed, then runs the default scenario end to end.
# Results (metrics.json, trajectory.npz, plots, replay.html) go to ${1:-out/main}.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
out="${1:-out/main}"
exec .venv/bin/qpdrake demo --output_dir "$out"
