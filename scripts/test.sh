#!/usr/bin/env bash
# Every test: the Rust workspace's (in the release profile, sharing the demo's
# build), then the Python package's (scripts/test-python.sh: the wheel built and
# installed into a fresh environment, pytest against the CLI).
#
# The Rust tests that drive real Python workers (LIBERO, LeRobot) are marked
# #[ignore] so that a plain `cargo test` needs no Python; this script makes the
# environment (scripts/setup-python.sh), installs the package into it
# (scripts/install-package.sh) and runs them too.
#
# Cargo's outputs go where cargo puts them: target/, or $CARGO_TARGET_DIR when
# set (.ci/run keeps them in a cache outside the clone). AEGIS_PYTHON_READY=1
# says .venv was just made (.ci/run does it first) and skips scripts/setup-python.sh.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
# The tests freeze many plans on the same seeds: none of them enters the user-level
# seed ledger (~/.local/share/aegis, docs/protocol.md). The tests of that ledger set
# AEGIS_USER_LEDGER themselves.
export AEGIS_USER_LEDGER=off
echo "== the Python environment and the package the workers import"
if [[ "${AEGIS_PYTHON_READY:-0}" != 1 ]]; then
    scripts/setup-python.sh
    export AEGIS_PYTHON_READY=1
fi
cargo build --release --bin aegis
scripts/install-package.sh
# The Python extension's crate has no Rust tests (pytest tests it, below). Left out,
# the tests resolve every shared dependency with the same features as the release
# build above, so they reuse its compiled crates instead of building most of them
# again (docs/ci.md).
tests=(cargo test --workspace --exclude aegis-reflex-py --release)
export AEGIS_WORKER_PYTHON="$root/.venv/bin/python"
echo "== ${tests[*]} --no-run (the test build)"
built=$("${tests[@]}" --no-run --message-format=json-render-diagnostics)

# The LIBERO smoke (tests/libero_smoke.rs, about ten minutes) runs beside the other
# tests: its time goes mostly to single-threaded worker starts and env builds, so on
# two cores it and the rest share the machine instead of waiting for each other
# (docs/ci.md). It runs in its own process group, which is killed if this script
# stops first, so that no run or worker of it outlives the script.
smoke_test=the_smoke_run_with_its_worker_killed_twice_ends_in_the_report
smoke_bin=$(printf '%s\n' "$built" | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "libero_smoke" and m.get("executable"):
        print(m["executable"])
')
if [[ -z "$smoke_bin" ]]; then
    echo "test: cargo built no tests/libero_smoke.rs binary" >&2
    exit 1
fi
mkdir -p "$root/target"
smoke_log="$root/target/libero-smoke-test.log"
echo "== tests/libero_smoke.rs, in the background (its output: $smoke_log)"
setsid bash -c 'cd "$1" && exec "$2" --include-ignored --exact "$3"' _ "$root" "$smoke_bin" "$smoke_test" \
    >"$smoke_log" 2>&1 &
smoke_pid=$!
trap 'kill -- -"$smoke_pid" 2>/dev/null || true' EXIT

echo "== ${tests[*]} (with the Python-worker tests, all but the LIBERO smoke)"
"${tests[@]}" -- --include-ignored --skip "$smoke_test"
echo "== Python package tests"
AEGIS_REUSE_WHEEL=1 scripts/test-python.sh -q

echo "== tests/libero_smoke.rs (waiting for it)"
smoke_rc=0
wait "$smoke_pid" || smoke_rc=$?
trap - EXIT
cat "$smoke_log"
if [[ $smoke_rc -ne 0 ]]; then
    echo "test: tests/libero_smoke.rs failed (exit $smoke_rc)" >&2
    exit "$smoke_rc"
fi
