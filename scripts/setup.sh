#!/usr/bin/env bash
# Idempotent setup on a fresh Debian 12 machine: a virtual environment with ltmg and its test
# tools, plus (as root, when missing) the X libraries Qt needs and Xvfb for machines without a
# display. Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
stamp=.venv/.ltmg-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e ".[test]"
    touch "$stamp"
fi
# Compile the numba kernels (about 10 s, cached in ltmg_core/__pycache__) here rather than in
# the first transfer: a transfer on the bundled sample, refined and paper methods.
compiled=.venv/.ltmg-compiled
if [ ! -f "$compiled" ] || [ "$stamp" -nt "$compiled" ]; then
    .venv/bin/python - <<'PY'
from ltmg_core import Params, read_mesh, transfer
from ltmg_core.inputs import load_landmarks

Vs, Fs, _ = read_mesh("resources/sample/cat0.off")
Vt, Ft, _ = read_mesh("resources/sample/cat1.off")
landmarks = load_landmarks("resources/sample/cat0_landmarks.csv", Vs, Fs)[:3]
for params in (Params(), Params.paper()):
    transfer((Vs, Fs), landmarks, [(Vt, Ft)], params)
PY
    touch "$compiled"
fi

# System libraries for Qt (xcb platform) and an X server for machines without a display.
need=()
for pkg in xvfb libxcb-icccm4 libxcb-keysyms1 libxcb-image0 libxcb-render-util0 libxcb-xinerama0 \
           libxcb-xkb1 libxkbcommon-x11-0 libxcb-shape0 libxcb-cursor0 libegl1 libgl1 libxrender1 \
           libfontconfig1 libdbus-1-3 x11-utils; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq >/dev/null
        apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
    else
        echo "setup: missing system packages (install them as root): ${need[*]}" >&2
    fi
fi
