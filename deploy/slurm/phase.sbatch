#!/usr/bin/env bash
# One phase of the AEGIS protocol as a Slurm job array: array task i of N runs
# shard i/N (aegis reads SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT) in its
# own directory RUN/shards/i; merge.sbatch combines them into RUN.
#
#   sbatch --array=0-15 --export=ALL,RUN=/scratch/aegis-run,PHASE=pilot,AEGIS_DEPLOY=$PWD/deploy deploy/slurm/phase.sbatch
#
# PHASE is one of: pilot, collect, "main --stage 1", "main --stage 2".
# Runner threads: AEGIS_THREADS, else the task's CPUs (each thread of a LIBERO
# run starts its own worker with its own copy of the policies: one per GPU).
#SBATCH --job-name=aegis-phase
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --requeue
set -euo pipefail
: "${RUN:?set RUN to the run directory}" "${PHASE:?set PHASE}"
AEGIS=${AEGIS:-aegis}
# Slurm runs a copy of this script from its spool directory, so the deploy/
# directory cannot be found from $0 there: submit.sh passes it as AEGIS_DEPLOY.
deploy=${AEGIS_DEPLOY:-$(dirname "$(readlink -f "$0")")/..}
shard_dir="$RUN/shards/$SLURM_ARRAY_TASK_ID"
with_main=""
case "$PHASE" in *"--stage 2"*) with_main=yes;; esac
"$deploy/prepare-shard.sh" "$RUN" "$shard_dir" $with_main
# shellcheck disable=SC2086
"$AEGIS" $PHASE --run "$shard_dir" --threads "${AEGIS_THREADS:-${SLURM_CPUS_PER_TASK:-2}}" --quiet
