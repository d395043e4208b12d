#!/usr/bin/env bash
# Set everything up and run the main job on the bundled sample.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
S=resources/sample
mkdir -p out
.venv/bin/ltmg transfer "$S/cat0.off" "$S/cat0_landmarks.csv" "$S/cat1.off" "$S/cat10.off" "$S/cat2.off" \
    -o out/sample_transfer.csv "$@"
echo "wrote out/sample_transfer.csv"
