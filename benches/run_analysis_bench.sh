#!/usr/bin/env bash
# The full analysis of a paper-size run, in Rust (`aegis analyze`) and in
# numpy/scipy/statsmodels (benches/analysis_reference.py), side by side in one
# run. Paper size: 10 tasks x 70 seeds x 8 arms with 2 draws per cell, 10,000
# bootstrap resamples per contrast and stratum, 2,000 robustness redraws, and
# DeLong + a 2,000-resample task-cluster bootstrap over 2,800 episodes for two
# signals at 11 read windows. Usage: benches/run_analysis_bench.sh
set -euo pipefail
cd "$(dirname "$0")/.."

venv=target/bench-venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -c "import numpy, scipy, statsmodels, pandas" 2>/dev/null \
  || "$venv/bin/pip" install --quiet numpy scipy statsmodels pandas

data=target/bench-analysis
cargo build --release --quiet
cargo run --release --quiet --example make_analyze_example -- --seeds 70 --score-seeds 280 --draws 2 --out "$data"

pin=""
command -v taskset >/dev/null && pin="taskset -c 0"

runs=7
# Median wall time of `aegis analyze` over $runs runs, with an optional CPU pin.
# Each run writes into a fresh output directory, and `sync` before each run
# flushes what the previous one wrote, so that no run pays for another's
# disk writeback. One untimed run first warms the page cache for the binary.
time_rust() {
  local times=()
  $1 target/release/aegis analyze --cells "$data/cells.csv" --scores "$data/scores.csv" --out "$data/out" 2>/dev/null
  for _ in $(seq $runs); do
    rm -rf "$data/out"
    sync
    local start end
    start=$(date +%s.%N)
    $1 target/release/aegis analyze --cells "$data/cells.csv" --scores "$data/scores.csv" --out "$data/out" 2>/dev/null
    end=$(date +%s.%N)
    times+=("$(echo "$end - $start" | bc -l)")
  done
  echo "  $( [ -n "$1" ] && echo pinned || echo 'all cores'): $(printf '%s ' "${times[@]}")" >&2
  printf '%s\n' "${times[@]}" | sort -g | sed -n "$(( (runs + 1) / 2 ))p"
}
sync
rust_one=$(time_rust "$pin")
rust_all=$(time_rust "")

$pin "$venv/bin/python" benches/analysis_reference.py --cells "$data/cells.csv" --scores "$data/scores.csv" --repeat 5 > "$data/reference.json"
"$venv/bin/python" - "$rust_one" "$rust_all" "$data/reference.json" <<'PY'
import json, os, sys
one, every = float(sys.argv[1]), float(sys.argv[2])
ref = json.load(open(sys.argv[3]))
py = ref["seconds_total"]
print(f"numpy {ref.get('numpy')}, scipy {ref.get('scipy')}, statsmodels {ref.get('statsmodels')}; {os.cpu_count()} cores")
print(f"{'implementation':<52} {'median s':>9} {'ref/this':>9}")
print(f"{'numpy/scipy/statsmodels, one core (after imports)':<52} {py:>9.3f} {1.0:>9.2f}")
print(f"{'aegis analyze, pinned to one core (whole process)':<52} {one:>9.3f} {py / one:>9.2f}")
print(f"{'aegis analyze, all cores (whole process)':<52} {every:>9.3f} {py / every:>9.2f}")
print("reference parts:", ", ".join(f"{k} {v:.3f}" for k, v in ref["seconds_by_part"].items()))
PY
