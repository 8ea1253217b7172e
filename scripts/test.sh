#!/usr/bin/env bash
# Every test: the Rust workspace's (in the release profile, sharing the demo's
# build), then the Python package's (scripts/test-python.sh: the wheel built and
# installed into a fresh environment, pytest against the CLI).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
echo "== cargo test --workspace --release"
cargo test --workspace --release
echo "== Python package tests"
scripts/test-python.sh -q
