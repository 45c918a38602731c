#!/usr/bin/env bash
# Run the test suite from a fresh clone: sets itself up first (see scripts/setup.sh).
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k sensor`. Runs the slow tests too
# (a plain `pytest` skips them: see pyproject.toml).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
exec .venv/bin/python -m pytest -q -m "slow or not slow" "$@"
