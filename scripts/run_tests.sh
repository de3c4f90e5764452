#!/usr/bin/env bash
# The test suite, every test: sets up .venv if needed, then runs pytest (extra arguments go
# to pytest, e.g. 'tests/test_hybrid.py -k jerk' for a few).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
# One worker per core (at most 4); tests/conftest.py groups the realtime flights onto one
# of them and keeps each other module whole. '-n 0' runs everything in this process.
exec .venv/bin/python -m pytest -n auto --maxprocesses 4 --dist loadgroup "$@"
