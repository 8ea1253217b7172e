#!/usr/bin/env bash
# The Slurm chain on a real Slurm: starts a one-node cluster on localhost
# (Debian's slurm-wlm and munge; installed if missing, which needs root),
# submits deploy/slurm/submit.sh for a small grid on two shards, waits for the
# whole chain, and checks that the merged logs and tables are byte-identical
# to `aegis run` on the same configuration. `.ci/run` runs it.
#
#   deploy/slurm/check/run.sh AEGIS_BINARY [WORK_DIR [REFERENCE_RUN]]
#
# REFERENCE_RUN, when given, is a finished `aegis run --config small.toml` to
# compare with (.ci/run passes the one tests/protocol_cli.rs made and kept);
# its configuration (run.json's config_sha256) must be the chain's. Without it
# the check runs its own.
set -euo pipefail
aegis=$(readlink -f "$1")
work=${2:-$(mktemp -d)}
reference=${3:-}
here=$(dirname "$(readlink -f "$0")")
deploy=$(readlink -f "$here/../..")
mkdir -p "$work"
work=$(readlink -f "$work")

[ "$(id -u)" -eq 0 ] || { echo "run.sh starts slurmd and munged, which need root" >&2; exit 1; }
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
  echo "== installing slurm-wlm and munge"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq slurm-wlm munge >/dev/null
fi

# munge authenticates Slurm's daemons and clients to each other.
if [ ! -s /etc/munge/munge.key ]; then
  /usr/sbin/mungekey --create --keyfile=/etc/munge/munge.key
fi
mkdir -p /run/munge /var/log/munge /var/lib/munge
if ! pgrep -x munged >/dev/null; then
  /usr/sbin/munged --force
fi

# One node, this machine, under its own configuration file (SLURM_CONF points
# every daemon and client at it).
host=$(hostname -s)
cpus=$(nproc)
mem=$(awk '/MemTotal/ {print int($2 / 1024 / 2)}' /proc/meminfo)
state="$work/slurm-state"
mkdir -p "$state/ctld" "$state/d"
export SLURM_CONF="$work/slurm.conf"
cat > "$SLURM_CONF" <<CONF
ClusterName=aegis-check
SlurmctldHost=$host(127.0.0.1)
SlurmUser=$(id -un)
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/d
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=$state/slurmctld.log
SlurmdLogFile=$state/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MinJobAge=3600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=check Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
stop() {
  scancel --user="$(id -un)" 2>/dev/null || true
  [ -s "$state/slurmd.pid" ] && kill "$(cat "$state/slurmd.pid")" 2>/dev/null || true
  [ -s "$state/slurmctld.pid" ] && kill "$(cat "$state/slurmctld.pid")" 2>/dev/null || true
}
trap stop EXIT
/usr/sbin/slurmctld
/usr/sbin/slurmd
for _ in $(seq 60); do
  sinfo -h -o '%T' 2>/dev/null | grep -q '^idle' && break
  sleep 1
done
sinfo -h -o '%T' | grep -q '^idle' || { echo "the Slurm node did not come up:" >&2; tail -20 "$state"/*.log >&2; exit 1; }
echo "== one-node Slurm up ($(sinfo -h -o '%N %c CPUs %m MB'))"

# The chain, submitted from another directory than deploy/, as a user would.
# A run directory with a space in its name: every path the chain
# passes to a job (sbatch --wrap, --export) must arrive as one word.
run="$work/slurm run"
cd "$work"
AEGIS="$aegis" RAYON_NUM_THREADS=1 "$deploy/slurm/submit.sh" "$run" 2 "$here/small.toml"
last=$(squeue -h -o '%i' | sort -n | tail -1)
echo "== waiting for the chain (jobs up to $last)"
for _ in $(seq 1800); do
  [ -z "$(squeue -h -o '%i')" ] && break
  # A job whose dependency can never be satisfied would wait forever.
  if squeue -h -o '%r' | grep -q DependencyNeverSatisfied; then
    echo "a job's dependency can never be satisfied:" >&2
    squeue >&2
    tail -n 20 "$run"/logs/* >&2 || true
    exit 1
  fi
  sleep 1
done
[ -z "$(squeue -h -o '%i')" ] || { echo "the chain did not finish in 30 minutes" >&2; squeue >&2; exit 1; }
failed=$(scontrol show job 2>/dev/null | grep -o 'JobState=[A-Z_]*' | grep -vc 'JobState=COMPLETED' || true)
if [ "$failed" != "0" ]; then
  echo "$failed Slurm jobs did not complete:" >&2
  scontrol show job | grep -E 'JobId|JobState|ExitCode' >&2
  tail -n 20 "$run"/logs/* >&2 || true
  exit 1
fi
echo "== the chain completed; comparing with aegis run"

if [ -n "$reference" ]; then
  ref=$(readlink -f "$reference")
  [ -s "$ref/main/cells.csv" ] || { echo "$ref: not a finished run (no main/cells.csv)" >&2; exit 1; }
  config_of() { sed -n 's/.*"config_sha256": *"\([0-9a-f]*\)".*/\1/p' "$1/run.json"; }
  [ "$(config_of "$ref")" = "$(config_of "$run")" ] && [ -n "$(config_of "$run")" ] \
    || { echo "$ref ran another configuration than $here/small.toml (run.json's config_sha256)" >&2; exit 1; }
  echo "== comparing with the finished run $ref (same configuration)"
else
  ref="$work/reference"
  RAYON_NUM_THREADS=1 "$aegis" run --run "$ref" --config "$here/small.toml" --quiet
fi
for f in main/cells.csv main/cells.parquet main/scores.csv main/traces.csv prereg.toml; do
  cmp "$run/$f" "$ref/$f" || { echo "$f differs between the Slurm chain and aegis run" >&2; exit 1; }
done
diff -r "$run/main/episodes" "$ref/main/episodes" >/dev/null || { echo "episode logs differ" >&2; exit 1; }
[ -s "$run/report/summary.json" ] || { echo "the analysis job wrote no summary" >&2; exit 1; }
echo "== the Slurm chain's logs and tables are byte-identical to aegis run's"
