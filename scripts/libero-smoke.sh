#!/usr/bin/env bash
# The protocol end to end on LIBERO-Spatial with a tiny random-weight SmolVLA,
# on a CPU (examples/libero/smoke.toml): builds the model and the smoke's fixed
# gate offline, then runs every phase and the report.
#
#   scripts/libero-smoke.sh [RUN_DIR]     # default target/libero-smoke/run
#
# Needs scripts/setup-python.sh, scripts/install-package.sh and
# target/release/aegis (scripts/test.sh does all three).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
run="${1:-target/libero-smoke/run}"
model="target/libero-smoke/tiny"
if [[ ! -f "$model/policy/config.json" ]]; then
    HF_HUB_OFFLINE=1 .venv/bin/python python/tests/fixtures/tiny_smolvla.py "$model" >/dev/null
    echo "libero-smoke: built the tiny SmolVLA in $model"
fi
gate="target/libero-smoke/gate"
if [[ ! -f "$gate/thresholds.json" ]]; then
    .venv/bin/python python/tests/fixtures/smoke_gate.py "$gate" >/dev/null
    echo "libero-smoke: wrote the fixed gate (random linear probe, constant thresholds) in $gate"
fi
exec target/release/aegis run --config examples/libero/smoke.toml --run "$run" "${@:2}"
