#!/usr/bin/env bash
# The paper-size embedded factorial (10 tasks x 70 seeds: pilot, collection,
# probe, calibration, pre-registration, all eight arms and the alpha sweep,
# analysis and report), timed side by side on one machine:
#
#   - an earlier build (default: commit 690f757), built here from git;
#   - this build as it runs by default: lockstep lanes batching the policy
#     passes of several episodes, and the arms of a cell sharing their passes;
#   - this build with --no-share --batch 1 (every episode on its own, one at
#     a time: batching and sharing off).
#
#   benches/paper_factorial.sh [SEEDS] [BASE_COMMIT]   # SEEDS defaults to 70
#
# Each run is `aegis run --run DIR --quiet` with that build's default
# configuration, except [grid] seeds = SEEDS; this build's two runs use the
# same configuration, and the script checks that their main/cells.csv are
# byte-identical. Prints one line per run: wall seconds, peak resident set
# (GNU time's %M) and the main phase's weak and strong policy passes, shared
# across the arms of a cell and run (main/timing.json).
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=${1:-70}
base=${2:-690f757}
work=target/bench-paper
mkdir -p "$work"

# The earlier build, in a worktree, with the shared target directory: its
# binary is copied out before this build is linked again.
if [ ! -x "$work/aegis-$base" ]; then
  rm -rf "$work/src-$base"
  git worktree add --detach "$work/src-$base" "$base" >/dev/null 2>&1
  cargo build --release --quiet --manifest-path "$work/src-$base/Cargo.toml" --target-dir target
  cp target/release/aegis "$work/aegis-$base"
  git worktree remove --force "$work/src-$base"
fi
cargo build --release --quiet
cp target/release/aegis "$work/aegis-this"

config() { # COMMIT OUT: that commit's aegis.toml with [grid] seeds = $seeds
  git show "$1:aegis.toml" >"$2"
  python3 - "$2" "$seeds" <<'PY'
import re, sys
path, seeds = sys.argv[1], sys.argv[2]
text = open(path).read()
grid = re.search(r"^\[grid\]\n(.*?)(?=^\[|\Z)", text, re.S | re.M)
body = re.sub(r"^seeds = .*$", f"seeds = {seeds}", grid.group(1), flags=re.M)
open(path, "w").write(text[: grid.start(1)] + body + text[grid.end(1) :])
PY
}

printf '%-22s %6s %10s %12s %10s %10s %10s %10s\n' build cells seconds peak_RSS_MB weak_shrd weak_run strng_shrd strng_run
run() { # LABEL BIN CONFIG [ARGS...]
  local label=$1 bin=$2 cfg=$3
  shift 3
  # Each run in its own directory, with its own seed ledger beside it: the
  # runs freeze the same main seeds, which one ledger would refuse.
  rm -rf "$work/$label"
  mkdir -p "$work/$label"
  local dir="$work/$label/run"
  local t0 t1
  t0=$(date +%s.%N)
  if ! /usr/bin/time -f '%M' -o "$work/rss-$label" "$bin" run --run "$dir" --config "$cfg" --quiet "$@" \
    >"$work/log-$label" 2>&1; then
    echo "$label: aegis run failed ($work/log-$label):" >&2
    tail -5 "$work/log-$label" >&2
    exit 1
  fi
  t1=$(date +%s.%N)
  python3 - "$label" "$seeds" "$t0" "$t1" "$(cat "$work/rss-$label")" "$dir/main/timing.json" <<'PY'
import json, sys
label, seeds, t0, t1, rss, timing = sys.argv[1:]
try:
    p = json.load(open(timing)).get("passes", {})
except (OSError, ValueError):
    p = {}
def n(policy, key):
    return p[policy][key] if policy in p else "-"
print(f"{label:<22} {int(seeds) * 10:>6} {float(t1) - float(t0):>10.1f} {int(rss) / 1024:>12.1f} "
      f"{n('weak', 'shared'):>10} {n('weak', 'run'):>10} {n('strong', 'shared'):>10} {n('strong', 'run'):>10}")
PY
}

config "$base" "$work/base.toml"
config HEAD "$work/this.toml"
run "$base" "$work/aegis-$base" "$work/base.toml"
run this "$work/aegis-this" "$work/this.toml"
run off "$work/aegis-this" "$work/this.toml" --no-share --batch 1
python3 - "$work/this/run/main/timing.json" <<'PY'
import json, sys
l = json.load(open(sys.argv[1]))["lockstep"]
print(f"this: {l['lanes_per_thread']} lanes per thread, {l['batched_calls']} batched calls, mean batch {l['mean_batch']:.2f}")
PY
if cmp -s "$work/this/run/main/cells.csv" "$work/off/run/main/cells.csv"; then
  echo "main/cells.csv: byte-identical with batching and sharing on and off"
else
  echo "main/cells.csv DIFFERS with batching and sharing on and off" >&2
  exit 1
fi
