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
echo "== cargo test --workspace --exclude aegis-reflex-py --release (with the Python-worker tests)"
AEGIS_WORKER_PYTHON="$root/.venv/bin/python" \
    cargo test --workspace --exclude aegis-reflex-py --release -- --include-ignored
echo "== Python package tests"
AEGIS_REUSE_WHEEL=1 scripts/test-python.sh -q
