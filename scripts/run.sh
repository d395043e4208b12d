#!/usr/bin/env bash
# Set everything up and open the app on the bundled sample (a cat with twelve named landmarks and
# three cats in other poses). Without a display, it runs on a virtual one (Xvfb); pass
# --screenshot FILE.png to save the window once the landmarks are transferred and quit.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# shellcheck source=/dev/null
source scripts/display.sh
exec .venv/bin/ltmg-app "$@"
