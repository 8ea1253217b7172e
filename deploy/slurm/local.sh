#!/usr/bin/env bash
# Runs the chain that submit.sh submits, on this machine: each array task in
# turn with SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT set as Slurm sets
# them, each merge after its array. It checks the scripts without a cluster
# (tests/protocol_cli.rs runs it).
#   deploy/slurm/local.sh RUN N [aegis.toml]
set -euo pipefail
run=$1 n=$2 config=${3:-}
here=$(dirname "$(readlink -f "$0")")
export AEGIS=${AEGIS:-aegis} RUN=$run AEGIS_DEPLOY=$here/..
mkdir -p "$run"
if [ -n "$config" ]; then cp "$config" "$run/aegis.toml"; fi
array() {
  for i in $(seq 0 $((n - 1))); do
    SLURM_ARRAY_TASK_ID=$i SLURM_ARRAY_TASK_COUNT=$n SLURM_CPUS_PER_TASK=1 PHASE="$1" bash "$here/phase.sbatch"
  done
  bash "$here/merge.sbatch"
}
array pilot
array collect
"$AEGIS" probe train --run "$run" --quiet
"$AEGIS" calibrate --run "$run"
"$AEGIS" prereg freeze --run "$run"
array "main --stage 1"
array "main --stage 2"
"$AEGIS" analyze --cells "$run/main/cells.csv" --scores "$run/main/scores.csv" --traces "$run/main/traces.csv" \
  --plan "$run/prereg.toml" --out "$run/report"
