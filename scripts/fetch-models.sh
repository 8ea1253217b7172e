#!/usr/bin/env bash
# Fetches every Hugging Face file a run configuration's LeRobot policies load,
# on a machine that reaches the hub, then checks that nothing is missing:
# each policy repository whole, SmolVLA's VLM backbone (vlm_model_name) and any
# tokenizer a saved pre-processor names (π0.5's google/paligemma-3b-pt-224 is
# gated: accept its licence on the hub and run `.venv/bin/hf auth login` first).
# A local checkpoint directory is only checked.
#
#   scripts/fetch-models.sh [CONFIG]     (default: examples/libero/paper.toml)
#
# Then `aegis world check --config CONFIG` on the machine that runs (with the
# same HF_HOME / HF_HUB_CACHE) says whether every file is there. Uses .venv
# (scripts/setup-python.sh and scripts/install-package.sh).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
config="${1:-$root/examples/libero/paper.toml}"
python="${AEGIS_WORKER_PYTHON:-$root/.venv/bin/python}"
if [[ ! -x "$python" ]]; then
    echo "fetch-models: $python is missing: run scripts/setup-python.sh and scripts/install-package.sh" >&2
    exit 1
fi
# The hub must be reachable here: never inherit the workers' offline switch.
HF_HUB_OFFLINE=0 exec "$python" -m aegis_reflex.hub fetch --config "$config"
