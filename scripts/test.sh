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

# The LIBERO tests spend most of their time in single-threaded worker starts and env
# builds, so on two cores they run beside other tests instead of before or after them
# (docs/ci.md): the LIBERO smoke (tests/libero_smoke.rs, about twelve minutes) beside
# the other Rust tests, and the runner's LIBERO tests (crates/aegis-runner/tests/libero.rs,
# about ten) beside the Python package's tests. Each runs in its own process group,
# killed if this script stops first, so that no run or worker of it outlives the script.
test_bin() { # test_bin NAME: the executable cargo built for tests/NAME.rs
    printf '%s\n' "$built" | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == sys.argv[1] and m.get("executable"):
        print(m["executable"])
' "$1"
}
mkdir -p "$root/target"
background_pids=()
trap 'for p in "${background_pids[@]}"; do kill -- -"$p" 2>/dev/null || true; done' EXIT
# background NAME BIN LOG ARGS...: starts BIN ARGS in its own process group; its pid
# goes to background_pids (and to $last_pid).
background() {
    local name=$1 bin=$2 log=$3
    shift 3
    echo "== $name, in the background (its output: $log)"
    setsid bash -c 'cd "$1" && bin=$2 && shift 2 && exec "$bin" "$@"' _ "$root" "$bin" "$@" \
        >"$log" 2>&1 &
    last_pid=$!
    background_pids+=("$last_pid")
}
# finish NAME PID LOG: waits for a background test, prints its output, stops on failure.
finish() {
    local name=$1 pid=$2 log=$3 rc=0
    echo "== $name (waiting for it)"
    wait "$pid" || rc=$?
    cat "$log"
    if [[ $rc -ne 0 ]]; then
        echo "test: $name failed (exit $rc)" >&2
        exit "$rc"
    fi
}
smoke_bin=$(test_bin libero_smoke)
libero_bin=$(test_bin libero)
for bin in "$smoke_bin" "$libero_bin"; do
    if [[ -z "$bin" ]]; then
        echo "test: cargo built no tests/libero_smoke.rs or no crates/aegis-runner/tests/libero.rs binary" >&2
        exit 1
    fi
done
# The names of both binaries' tests, which the foreground run skips.
skips=()
for bin in "$smoke_bin" "$libero_bin"; do
    while IFS= read -r name; do
        skips+=(--skip "$name")
    done < <("$bin" --list --include-ignored --format terse | sed -n 's/: test$//p')
done

smoke_log="$root/target/libero-smoke-test.log"
background "tests/libero_smoke.rs" "$smoke_bin" "$smoke_log" --include-ignored
smoke_pid=$last_pid
echo "== ${tests[*]} (with the Python-worker tests, all but the LIBERO ones)"
"${tests[@]}" -- --include-ignored "${skips[@]}"

libero_log="$root/target/libero-runner-test.log"
background "crates/aegis-runner/tests/libero.rs" "$libero_bin" "$libero_log" --include-ignored
libero_pid=$last_pid
echo "== Python package tests"
# --durations: the slowest tests, for keeping CI inside its time (docs/ci.md).
AEGIS_REUSE_WHEEL=1 scripts/test-python.sh -q --durations=15

finish "tests/libero_smoke.rs" "$smoke_pid" "$smoke_log"
finish "crates/aegis-runner/tests/libero.rs" "$libero_pid" "$libero_log"
trap - EXIT
