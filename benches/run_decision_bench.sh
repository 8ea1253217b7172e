#!/usr/bin/env bash
# Times one gate decision in Rust (criterion, crates/aegis-gate/benches/decision.rs)
# and in numpy (benches/numpy_decision.py) in the same run, and prints the
# medians side by side with their ratio. Usage: benches/run_decision_bench.sh
# Needs python3 with venv; installs numpy into target/bench-venv on first use.
set -euo pipefail
cd "$(dirname "$0")/.."

venv=target/bench-venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet numpy
fi

# Pin to one core so neither side gets the second one.
pin=""
command -v taskset >/dev/null && pin="taskset -c 0"

mkdir -p target
$pin cargo bench -p aegis-gate --bench decision 2>&1 | tee target/bench-rust.txt | grep -E '^gate|time:|ISA' || true
$pin "$venv/bin/python" benches/numpy_decision.py > target/bench-numpy.json

# criterion writes under the cargo target directory, one folder per benchmark
# id with "/" made "_" ("gate/probe_forward/Avx512" is gate/probe_forward_Avx512/).
CRITERION="${CARGO_TARGET_DIR:-target}/criterion" "$venv/bin/python" - <<'PY'
import json, os, platform, sys
numpy = json.load(open("target/bench-numpy.json"))
root = os.environ["CRITERION"]
def median_ns(name, required=True):
    path = os.path.join(root, "gate", name, "new", "estimates.json")
    if not os.path.exists(path):
        if required:
            sys.exit(f"run_decision_bench: no criterion result {path} (did the bench run? see target/bench-rust.txt)")
        return None
    return json.load(open(path))["median"]["point_estimate"]
# The ISA runtime detection picked (the bench prints it).
isa = next(l.split(":")[1].strip() for l in open("target/bench-rust.txt") if l.startswith("probe kernel ISA"))
rows = [
    (f"probe_forward (720→256→1, {isa})", median_ns(f"probe_forward_{isa}"), numpy["probe_forward"]["median_ns"]),
    ("decision (pool 10×720 + probe + lookup + update)", median_ns("decision"), numpy["decision"]["median_ns"]),
]
print(f"\nnumpy {numpy.get('numpy')} ({numpy.get('blas')}), python {platform.python_version()}; "
      f"numpy times include ~{numpy.get('timer_overhead_ns', 0):.0f} ns of perf_counter_ns overhead per call")
print(f"{'what':<52} {'rust µs':>9} {'numpy µs':>9} {'numpy/rust':>10}")
for name, r, n in rows:
    print(f"{name:<52} {r/1000:>9.2f} {n/1000:>9.2f} {n/r:>10.2f}")
for extra in ("decision_10_captures", "push_capture", "decide_after_10_captures", "read_first_layer_bytes",
              "probe_forward_Avx512", "probe_forward_Avx2Fma", "probe_forward_Portable"):
    v = median_ns(extra, required=False)
    if v is not None:
        print(f"rust {extra}: {v/1000:.2f} µs")
PY
