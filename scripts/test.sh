#!/usr/bin/env bash
# Set everything up and run the whole test suite (lint, then pytest; GUI tests under Xvfb).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# shellcheck source=/dev/null
source scripts/display.sh
.venv/bin/ruff check ltmg_core app tests benchmarks
QT_QPA_PLATFORM=xcb .venv/bin/python -m pytest -q "$@"
