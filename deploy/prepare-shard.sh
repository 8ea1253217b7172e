#!/usr/bin/env bash
# Prepares the run directory of one shard: the whole-run products of RUN
# (configuration, strata, probe, thresholds, frozen plan) without the episode
# logs, plus, for stage 2 of the main factorial, every main-phase episode
# (C, D and HELM are drawn from all of B's). A shard directory that already
# holds episodes keeps them, so a pre-empted shard resumes where it stopped.
# Usage: prepare-shard.sh RUN SHARD_DIR [with-main-episodes]
set -euo pipefail
run=$1 shard=$2 with_main=${3:-}
mkdir -p "$shard"
(cd "$run" && tar cf - --exclude='./*/episodes' --exclude='./report' --exclude='./shards' \
  --exclude='./logs' --exclude='./merge.json' --exclude='./run.json' --exclude='./*/timing.json' --exclude='./main/cells.*' \
  --exclude='./main/scores.csv' --exclude='./main/traces.csv' .) | (cd "$shard" && tar xf - --skip-old-files)
if [ -n "$with_main" ] && [ -d "$run/main/episodes" ]; then
  mkdir -p "$shard/main"
  (cd "$run/main" && tar cf - episodes) | (cd "$shard/main" && tar xf - --skip-old-files)
fi
