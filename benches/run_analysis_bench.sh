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

runs=5
times=()
for _ in $(seq $runs); do
  start=$(date +%s.%N)
  $pin target/release/aegis analyze --cells "$data/cells.csv" --scores "$data/scores.csv" --out "$data/out" 2>/dev/null
  end=$(date +%s.%N)
  times+=("$(echo "$end - $start" | bc -l)")
done
rust=$(printf '%s\n' "${times[@]}" | sort -g | sed -n "$(( (runs + 1) / 2 ))p")

$pin "$venv/bin/python" benches/analysis_reference.py --cells "$data/cells.csv" --scores "$data/scores.csv" --repeat 3 > "$data/reference.json"
"$venv/bin/python" - "$rust" "$data/reference.json" <<'PY'
import json, sys
rust = float(sys.argv[1])
ref = json.load(open(sys.argv[2]))
py = ref["seconds_total"]
print(f"numpy {ref.get('numpy')}, scipy {ref.get('scipy')}, statsmodels {ref.get('statsmodels')}")
print(f"{'implementation':<40} {'median s':>9}")
print(f"{'aegis analyze (Rust, whole process)':<40} {rust:>9.3f}")
print(f"{'numpy/scipy/statsmodels (after imports)':<40} {py:>9.3f}")
print(f"ratio reference / Rust: {py / rust:.2f}")
print("reference parts:", ", ".join(f"{k} {v:.3f}" for k, v in ref["seconds_by_part"].items()))
PY
