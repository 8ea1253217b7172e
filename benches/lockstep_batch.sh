#!/usr/bin/env bash
# The main factorial's episodes per second by lockstep batch size, on the
# embedded world, side by side on one machine:
#
#   benches/lockstep_batch.sh [SEEDS] [BATCH...]   # defaults: 20 seeds; 1 4 16 64
#
# One `aegis run` (default configuration with [grid] seeds = SEEDS) freezes a
# run directory up to its pre-registration. Then, for each batch size B, a
# copy of it without the main factorial's output runs `aegis main --batch B` under GNU time, and
# the script checks that its main/cells.csv is byte-identical to the first
# run's. Prints one line per B: main episodes, wall seconds, episodes per
# second, peak resident set, and the batcher's mean batch (main/timing.json).
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=${1:-20}
shift || true
batches=("$@")
[ ${#batches[@]} -gt 0 ] || batches=(1 4 16 64)
work=target/bench-lockstep
rm -rf "$work"
mkdir -p "$work/full"
cargo build --release --quiet
bin=target/release/aegis
cfg="$work/aegis.toml"
python3 - aegis.toml "$cfg" "$seeds" <<'PY'
import re, sys
src, out, seeds = sys.argv[1:]
text = open(src).read()
grid = re.search(r"^\[grid\]\n(.*?)(?=^\[|\Z)", text, re.S | re.M)
body = re.sub(r"^seeds = .*$", f"seeds = {seeds}", grid.group(1), flags=re.M)
open(out, "w").write(text[: grid.start(1)] + body + text[grid.end(1) :])
PY
"$bin" run --run "$work/full/run" --config "$cfg" --quiet >"$work/log-full" 2>&1 || {
  tail -5 "$work/log-full" >&2
  exit 1
}
printf '%6s %9s %9s %12s %12s %10s\n' batch episodes seconds episodes_s peak_RSS_MB mean_batch
for b in "${batches[@]}"; do
  # Each copy in its own directory, with its own seed ledger beside it.
  d="$work/b$b"
  mkdir -p "$d"
  cp -r "$work/full/run" "$d/run"
  # Everything the main factorial wrote, except the frozen plan's hash.
  find "$d/run/main" -mindepth 1 -maxdepth 1 ! -name plan.sha256 -exec rm -rf {} +
  t0=$(date +%s.%N)
  /usr/bin/time -f '%M' -o "$d/rss" "$bin" main --run "$d/run" --quiet --batch "$b" >"$d/log" 2>&1 || {
    tail -5 "$d/log" >&2
    exit 1
  }
  t1=$(date +%s.%N)
  cmp -s "$work/full/run/main/cells.csv" "$d/run/main/cells.csv" || {
    echo "batch $b: main/cells.csv DIFFERS from the default run's" >&2
    exit 1
  }
  python3 - "$b" "$t0" "$t1" "$(cat "$d/rss")" "$d/run/main" <<'PY'
import json, os, sys
b, t0, t1, rss, main = sys.argv[1:]
episodes = len(os.listdir(os.path.join(main, "episodes")))
lockstep = json.load(open(os.path.join(main, "timing.json"))).get("lockstep", {})
secs = float(t1) - float(t0)
print(f"{b:>6} {episodes:>9} {secs:>9.1f} {episodes / secs:>12.2f} {int(rss) / 1024:>12.1f} "
      f"{lockstep.get('mean_batch', 0):>10.2f}")
PY
done
echo "main/cells.csv: byte-identical at every batch size"
