#!/usr/bin/env bash
# The full analysis of a paper-size run, in Rust (`aegis analyze`) and in
# numpy/scipy/statsmodels (benches/analysis_reference.py), side by side in one
# run. Paper size: 10 tasks x 70 seeds x 8 arms with 2 draws per cell, 10,000
# bootstrap resamples per contrast and stratum, 2,000 robustness redraws, and
# DeLong + a 2,000-resample task-cluster bootstrap over 2,800 episodes for two
# signals at 11 read windows. Usage: benches/run_analysis_bench.sh
# (AEGIS=path/to/aegis times another build against the same reference.)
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

# Interleaved rounds, so that both implementations see the same machine: on a
# shared host the speed of one core drifts by a third over minutes. Each round
# runs the reference (two in-process runs after its imports; the second, warm,
# one counts), then `aegis analyze` three times pinned to the same core and
# three times on all cores. Every aegis run writes into a fresh output directory after `sync`, so
# that no run pays for the previous one's disk writeback; one untimed run first
# warms the page cache. Medians over all rounds.
rounds=${ROUNDS:-5}
core=${CORE:-$(( $(nproc) - 1 ))}
binary=${AEGIS:-target/release/aegis}
"$venv/bin/python" - "$data" "$venv/bin/python" "$rounds" "$core" "$binary" <<'PY'
import json, os, shutil, statistics, subprocess, sys, time
data, python, rounds, core, binary = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
pin = ["taskset", "-c", core] if shutil.which("taskset") else []
aegis = [binary, "analyze", "--cells", f"{data}/cells.csv",
         "--scores", f"{data}/scores.csv", "--out", f"{data}/out"]

def rust(prefix):
    shutil.rmtree(f"{data}/out", ignore_errors=True)
    os.sync()
    t = time.perf_counter()
    subprocess.run(prefix + aegis, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t

rust(pin)
refs, one, every = [], [], []
for _ in range(rounds):
    out = subprocess.run(pin + [python, "benches/analysis_reference.py", "--cells", f"{data}/cells.csv",
                                "--scores", f"{data}/scores.csv", "--repeat", "2"],
                         check=True, capture_output=True, text=True).stdout
    # The second of the reference's two in-process runs: warm, as aegis is.
    r = json.loads(out)
    r["seconds_total"] = r["seconds_total_runs"][-1]
    refs.append(r)
    one += [rust(pin) for _ in range(3)]
    every += [rust([]) for _ in range(3)]
py = statistics.median(r["seconds_total"] for r in refs)
o, e = statistics.median(one), statistics.median(every)
ref = refs[0]
print(f"numpy {ref.get('numpy')}, scipy {ref.get('scipy')}, statsmodels {ref.get('statsmodels')}; "
      f"{os.cpu_count()} cores; pinned runs on core {core}; {rounds} rounds")
print(f"{'implementation':<52} {'median s':>9} {'ref/this':>9}")
print(f"{'numpy/scipy/statsmodels, one core (after imports)':<52} {py:>9.3f} {1.0:>9.2f}")
print(f"{'aegis analyze, pinned to one core (whole process)':<52} {o:>9.3f} {py / o:>9.2f}")
print(f"{'aegis analyze, all cores (whole process)':<52} {e:>9.3f} {py / e:>9.2f}")
print("reference runs:", " ".join(f"{r['seconds_total']:.3f}" for r in refs))
print("pinned runs:   ", " ".join(f"{x:.3f}" for x in one))
print("all-core runs: ", " ".join(f"{x:.3f}" for x in every))
parts = {k: statistics.median(r["seconds_by_part"][k] for r in refs) for k in refs[0]["seconds_by_part"]}
print("reference parts:", ", ".join(f"{k} {v:.3f}" for k, v in parts.items()))
PY
