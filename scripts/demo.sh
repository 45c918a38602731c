#!/usr/bin/env bash
# The main job on a bundled example, from a fresh clone: sets itself up first (see scripts/setup.sh),
# then renders a target with Mitsuba's built-in thinlens and fits it blind (scripts/demo.py).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
exec .venv/bin/python scripts/demo.py "$@"
