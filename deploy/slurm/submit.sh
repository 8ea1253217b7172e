#!/usr/bin/env bash
# Submits the whole protocol as a chain of Slurm jobs on N shards:
# pilot, collect (arrays, each merged), the probe build, calibration and
# pre-registration (one job), the main factorial's stage 1 and stage 2
# (arrays, each merged), then the analysis.
#   deploy/slurm/submit.sh RUN N [aegis.toml]
#
# AEGIS_SHARD_SBATCH adds sbatch options to the shards' array jobs (pilot,
# collect, main): on a GPU cluster, e.g.
#   AEGIS_SHARD_SBATCH="--gres=gpu:1 --mem=64G --time=24:00:00" AEGIS_THREADS=1 \
#     deploy/slurm/submit.sh RUN 10 examples/libero/paper.toml
# gives every shard one GPU, on which its one runner thread's worker loads the
# three policies (docs/libero.md, "The paper's run").
set -euo pipefail
run=$1 n=$2 config=${3:-}
here=$(dirname "$(readlink -f "$0")")
# Slurm runs batch scripts from a spooled copy: the array jobs find deploy/ through this.
deploy=$(readlink -f "$here/..")
AEGIS=${AEGIS:-aegis}
# sbatch's --export splits its value at commas: a run directory with one would
# reach the jobs cut short.
case "$run$AEGIS$deploy" in *,*)
  echo "submit.sh: the run directory ($run), AEGIS ($AEGIS) and deploy/ ($deploy) must not contain a comma (sbatch --export splits at commas)" >&2
  exit 2;;
esac
# The --wrap jobs are shell command lines: every path goes in single quotes.
sq() { printf "'%s'" "$(printf '%s' "$1" | sed "s/'/'\\\\''/g")"; }
qa=$(sq "$AEGIS") qr=$(sq "$run")
mkdir -p "$run/logs"
# The run directory records its configuration; every shard copies it.
if [ -n "$config" ]; then cp "$config" "$run/aegis.toml"; fi
read -ra shard_opts <<< "${AEGIS_SHARD_SBATCH:-}"
dep=""
submit() { sbatch --parsable --output="$run/logs/%x-%A_%a.out" ${dep:+--dependency=afterok:$dep} "$@"; }
for phase in pilot collect; do
  dep=$(submit ${shard_opts[@]+"${shard_opts[@]}"} --array=0-$((n - 1)) --export=ALL,RUN="$run",PHASE="$phase",AEGIS="$AEGIS",AEGIS_DEPLOY="$deploy" "$here/phase.sbatch")
  dep=$(submit --export=ALL,RUN="$run",AEGIS="$AEGIS" "$here/merge.sbatch")
done
dep=$(submit --job-name=aegis-probe --cpus-per-task=2 --wrap \
  "$qa probe train --run $qr --quiet && $qa calibrate --run $qr && $qa prereg freeze --run $qr")
for stage in 1 2; do
  dep=$(submit ${shard_opts[@]+"${shard_opts[@]}"} --array=0-$((n - 1)) --export=ALL,RUN="$run",PHASE="main --stage $stage",AEGIS="$AEGIS",AEGIS_DEPLOY="$deploy" "$here/phase.sbatch")
  dep=$(submit --export=ALL,RUN="$run",AEGIS="$AEGIS" "$here/merge.sbatch")
done
submit --job-name=aegis-analyze --wrap \
  "$qa analyze --cells $qr/main/cells.csv --scores $qr/main/scores.csv --traces $qr/main/traces.csv --plan $qr/prereg.toml --out $qr/report"
echo "submitted; logs in $run/logs"
