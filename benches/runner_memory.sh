#!/usr/bin/env bash
# Peak memory (maximum resident set, GNU time's %M) of a whole `aegis run` on
# the embedded world as the grid grows: 10 tasks x SEEDS main seeds, for each
# SEEDS given (default 10 70 280: 100, 700 and 2,800 cells), with the default
# configuration otherwise: pilot, collection, probe, calibration,
# pre-registration, the main factorial (all eight arms and the alpha sweep),
# the analysis and the report, in one process.
#
#   benches/runner_memory.sh [SEEDS ...]   # uses target/release/aegis
#
# Prints one line per size: cells, main episodes, wall seconds, peak RSS.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || set -- 10 70 280
work=target/runner-memory
mkdir -p "$work"
cargo build --release --quiet
printf '%6s %8s %10s %12s\n' cells episodes seconds peak_RSS_MB
for seeds in "$@"; do
  # Each size in its own directory, with its own seed ledger beside the run.
  rm -rf "$work/s$seeds"
  mkdir -p "$work/s$seeds"
  sed "s/^seeds = .*/seeds = $seeds/" aegis.toml >"$work/s$seeds/aegis.toml"
  grep -q "^seeds = $seeds$" "$work/s$seeds/aegis.toml"
  t0=$(date +%s.%N)
  if ! /usr/bin/time -f '%M' -o "$work/s$seeds/rss" target/release/aegis run \
    --run "$work/s$seeds/run" --config "$work/s$seeds/aegis.toml" --quiet >"$work/s$seeds/log" 2>&1; then
    echo "seeds $seeds: aegis run failed ($work/s$seeds/log):" >&2
    tail -5 "$work/s$seeds/log" >&2
    exit 1
  fi
  t1=$(date +%s.%N)
  episodes=$(find "$work/s$seeds/run/main/episodes" -type f | wc -l)
  awk -v cells=$((seeds * 10)) -v n="$episodes" -v rss="$(cat "$work/s$seeds/rss")" -v t0="$t0" -v t1="$t1" \
    'BEGIN { printf "%6d %8d %10.1f %12.1f\n", cells, n, t1 - t0, rss / 1024 }'
done
