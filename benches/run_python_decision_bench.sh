#!/usr/bin/env bash
# One gate decision driven from Python (aegis_reflex: ten 10 × 720 captures
# pushed, then decide) against numpy doing the same decision, in one run
# (python/bench/bench_decision.py). Both sides are pinned to core 0 with BLAS
# single-threaded, as benches/run_decision_bench.sh does for the Rust side.
#
#   benches/run_python_decision_bench.sh [--decisions N] [--repeats R] [--chunks K]
#
# Uses the environment scripts/test-python.sh leaves in target/py-test (the
# installed wheel); builds it when missing.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ ! -x target/py-test/bin/python ]] || ! target/py-test/bin/python -c "import aegis_reflex" 2>/dev/null; then
  scripts/test-python.sh -q -x
fi
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
pin=""
command -v taskset >/dev/null && pin="taskset -c 0"
grep -m1 "model name" /proc/cpuinfo || true
cd target
$pin py-test/bin/python ../python/bench/bench_decision.py "$@"
