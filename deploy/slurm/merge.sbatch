#!/usr/bin/env bash
# Merges the shard directories of RUN/shards into RUN (run after phase.sbatch:
# --dependency=afterok:<array job id>). Refuses shards of another config or plan.
#SBATCH --job-name=aegis-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=00:30:00
set -euo pipefail
: "${RUN:?set RUN to the run directory}"
AEGIS=${AEGIS:-aegis}
"$AEGIS" merge --out "$RUN" "$RUN"/shards/*
