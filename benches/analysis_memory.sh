#!/usr/bin/env bash
# Peak memory (maximum resident set, GNU time's %M) of `aegis analyze` as the
# grid grows: 100, 700 and 2,800 cells (10 tasks x 10, 70 and 280 seeds, all
# eight arms), each with the per-step trace of every episode, as the runner
# writes traces.csv. Input from `make_analyze_example --all-traces`.
#
#   benches/analysis_memory.sh [AEGIS ...]   # default target/release/aegis
#
# Several binaries (e.g. this build and an older one) are measured side by
# side on the same inputs. Prints one line per binary and size.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || set -- target/release/aegis
work=target/analysis-memory
cargo build --release --example make_analyze_example >/dev/null 2>&1
for seeds in 10 70 280; do
  dir="$work/s$seeds"
  if [ ! -s "$dir/traces.csv" ]; then
    target/release/examples/make_analyze_example --seeds "$seeds" --score-seeds "$seeds" --all-traces --out "$dir" 2>/dev/null
  fi
done
printf '%-28s %6s %12s %12s %10s\n' binary cells traces_MB peak_RSS_MB seconds
for bin in "$@"; do
  for seeds in 10 70 280; do
    dir="$work/s$seeds"
    out="$work/out-$(basename "$bin")-$seeds"
    rm -rf "$out"
    start=$(date +%s.%N)
    /usr/bin/time -f '%M' -o "$work/rss" "$bin" analyze --cells "$dir/cells.csv" --scores "$dir/scores.csv" \
      --traces "$dir/traces.csv" --out "$out" >/dev/null 2>&1
    end=$(date +%s.%N)
    awk -v bin="$bin" -v cells=$((seeds * 10)) -v bytes="$(stat -c %s "$dir/traces.csv")" \
      -v rss="$(cat "$work/rss")" -v t0="$start" -v t1="$end" \
      'BEGIN { printf "%-28s %6d %12.1f %12.1f %10.2f\n", bin, cells, bytes / 1048576, rss / 1024, t1 - t0 }'
  done
done
