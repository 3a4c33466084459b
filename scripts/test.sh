#!/usr/bin/env bash
# The test command of README.md (and of .ci/run): set up, lint, fast tests, then the
# slow end-to-end tests (simulator, expert, CLIs).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY=.venv/bin/python
$PY -m ruff check .
$PY -m pytest -q -m "not slow" -p no:cacheprovider
$PY -m pytest -q -m slow -p no:cacheprovider
