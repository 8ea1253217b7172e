#!/usr/bin/env bash
# Builds every fuzz target with libFuzzer's coverage instrumentation and runs
# each for a bounded time on its seed corpus.
#
#   fuzz/run.sh [SECONDS] [TARGET ...]     (default: 10 seconds, every target)
#
# It needs only the stable toolchain: the flags below are the ones
# `cargo fuzz build --sanitizer none` passes (the sanitizers themselves need
# nightly), so `cargo fuzz run TARGET --sanitizer none` works the same way
# where cargo-fuzz is installed. New inputs go to fuzz/work/TARGET (not
# committed); a crash stops the run, is saved under fuzz/artifacts/TARGET/ and
# belongs in fuzz/regressions/TARGET/ once fixed, where `cargo test` replays it.
# The build goes to fuzz/target, or to $CARGO_TARGET_DIR when that is set.
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:-10}
shift || true
if [ "$#" -gt 0 ]; then targets=("$@"); else
  mapfile -t targets < <(sed -n 's/^name = "\(.*\)"$/\1/p' Cargo.toml | grep -v '^aegis-fuzz$')
fi
host=$(rustc -vV | sed -n 's/^host: //p')
bin_dir="${CARGO_TARGET_DIR:-target}/$host/release"
# With an explicit --target, RUSTFLAGS reach only the target's crates, not
# build scripts or proc-macros (as with cargo fuzz).
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
echo "== building ${#targets[@]} fuzz targets"
cargo build --release --locked --target "$host" $(printf -- '--bin %s ' "${targets[@]}")
run_one() {
  local t=$1 seconds=$2 bin_dir=$3
  mkdir -p "work/$t" "artifacts/$t"
  if ! "$bin_dir/$t" "work/$t" "corpus/$t" \
      -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=1024 \
      -artifact_prefix="artifacts/$t/" -print_final_stats=1 >"work/$t.log" 2>&1; then
    echo "== $t: FAILED (input saved under fuzz/artifacts/$t/); its log:" >&2
    tail -40 "work/$t.log" >&2
    return 1
  fi
  echo "== $t: $(grep -o 'stat::number_of_executed_units: [0-9]*' "work/$t.log" | grep -o '[0-9]*$') runs in ${seconds}s, no crash"
}
export -f run_one
printf '%s\n' "${targets[@]}" | xargs -P "${JOBS:-$(nproc)}" -I{} bash -c 'run_one "$@"' _ {} "$seconds" "$bin_dir"
