#!/usr/bin/env bash
# The test suite, every test: sets up .venv if needed, then runs pytest (extra arguments go
# to pytest, e.g. 'tests/test_hybrid.py -k jerk' for a few).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/python -m pytest "$@"
