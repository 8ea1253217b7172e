#!/usr/bin/env bash
# LIBERO-Spatial episodes per second on this machine, with the tiny random-weight
# SmolVLA of the smoke run as every policy role, side by side in one run:
#
#   benches/libero_throughput.sh [STEPS] [EPISODES_PER_TASK] [WORLDS...]
#       # defaults: 80 steps, 4 episodes on each of tasks 0 and 1, worlds 1 2 4 2o 4o
#       # (a trailing o: [workers] overlap = true, the worlds stepping while the
#       #  policy computes, two alternating groups of worlds)
#
# 1. Worlds. For each W, `aegis pilot --threads 1` on examples/libero/smoke.toml
#    with `[workers] worlds = W` (one runner thread driving W LIBERO worlds, the
#    weak policy's passes of the W episodes in one batched call), the episodes
#    capped at STEPS. Prints the pilot's episodes, steps, wall seconds (worker
#    starts included) and its driving seconds alone (pilot/timing.json: first
#    episode to last, workers started), episodes and steps per second of
#    driving, and the weak policy's mean batch; and checks that every W gives
#    the same outcomes and steps as W = 1.
# 2. Batch. The policy alone: one forward of the tiny SmolVLA over B = 1, 4 and
#    8 LIBERO-sized observations (two 128² cameras), through
#    python/bench/bench_smolvla_chunk.py, with its per-episode-chunk time.
#
# Needs scripts/setup-python.sh and scripts/setup-libero.sh (the LIBERO assets
# and init states) and a release build; AEGIS_BIN overrides target/release/aegis.
# On a GPU host, AEGIS_BENCH_DEVICE=cuda puts every policy (and step 2) on the
# GPU, and a longer WORLDS list (1 4 8 16) measures the host's own scaling.
# BENCHMARKS.md and docs/libero.md record the numbers with the machine.
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-80}
per_task=${2:-4}
shift 2 || shift $# || true
worlds=("$@")
[ ${#worlds[@]} -gt 0 ] || worlds=(1 2 4 2o 4o)
bin=${AEGIS_BIN:-target/release/aegis}
[ -x "$bin" ] || { echo "libero_throughput: no $bin (cargo build --release, or set AEGIS_BIN)" >&2; exit 1; }
py=.venv/bin/python
device=${AEGIS_BENCH_DEVICE:-cpu}
work=target/bench-libero
rm -rf "$work"
mkdir -p "$work"
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
# The smoke run's tiny SmolVLA and fixed gate (scripts/libero-smoke.sh builds the same).
model=target/libero-smoke/tiny
[ -f "$model/policy/config.json" ] || "$py" python/tests/fixtures/tiny_smolvla.py "$model" >/dev/null
gate=target/libero-smoke/gate
[ -f "$gate/thresholds.json" ] || "$py" python/tests/fixtures/smoke_gate.py "$gate" >/dev/null

echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores; policies on $device; $(date -u +%F)"
printf '%6s %8s %6s %8s %10s %10s %12s %12s %10s\n' worlds episodes steps wall_s episodes_s driving_s driving_ep_s driving_st_s mean_batch
for w in "${worlds[@]}"; do
  cfg="$work/w$w.toml"
  "$py" - examples/libero/smoke.toml "$cfg" "$steps" "$per_task" "$w" "$device" <<'PY'
import re, sys
src, out, steps, per_task, worlds, device = sys.argv[1:]
overlap = worlds.endswith("o")
worlds = worlds.rstrip("o")
text = open(src).read()
text = text.replace('backend = "lerobot"', f'backend = "lerobot"\ndevice = "{device}"')
text = re.sub(r"^max_steps = .*$", f"max_steps = {steps}", text, flags=re.M)
text = re.sub(r"^n_pilot = .*$", f"n_pilot = {per_task}", text, flags=re.M)
text += f"\n[workers]\nworlds = {worlds}\n" + ("overlap = true\n" if overlap else "")
open(out, "w").write(text)
PY
  run="$work/w$w/run"
  t0=$(date +%s.%N)
  AEGIS_USER_LEDGER=off "$bin" pilot --config "$cfg" --run "$run" --threads 1 >"$work/w$w.log" 2>&1 || {
    tail -20 "$work/w$w.log" >&2
    exit 1
  }
  t1=$(date +%s.%N)
  "$py" - "$run" "$t0" "$t1" "$w" "$work/w1/run" <<'PY'
import json, sys, pathlib
import numpy as np
run, t0, t1, w, one = sys.argv[1:]
def episodes(d):
    out = {}
    for f in sorted(pathlib.Path(d, "pilot", "episodes").glob("*.npz")):
        z = np.load(f, allow_pickle=False)
        out[f.name] = (bool(z["success"]), int(z["steps"]))
    return out
eps = episodes(run)
steps = sum(s for _, s in eps.values())
wall = float(t1) - float(t0)
timing = json.loads(pathlib.Path(run, "pilot", "timing.json").read_text())
phase = timing["driving_seconds"]
batch = timing["lockstep"]["mean_batch"]
print(f"{w:>6} {len(eps):>8} {steps:>6} {wall:>8.1f} {len(eps) / wall:>10.3f} "
      f"{phase:>10.1f} {len(eps) / phase:>12.3f} {steps / phase:>12.1f} {batch:>10.2f}")
if eps != episodes(one):
    sys.exit(f"worlds = {w}: outcomes or steps differ from worlds = 1")
PY
done

echo
echo "the tiny SmolVLA alone, one forward over B observations (two 128² cameras):"
"$py" python/bench/bench_smolvla_chunk.py --sizes tiny --threads 1 --repeats 5 --camera 128 \
  --device "$device" --batch 1 4 8 >"$work/batch.jsonl" 2>"$work/batch.log"
"$py" - "$work/batch.jsonl" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    if not line.startswith("{"):
        continue  # the model builder's own messages
    r = json.loads(line)
    if "batch" in r:
        print(f"  batch {r['batch']:>2}: forward {r['forward_median_s']:.4f} s, "
              f"per episode-chunk {r['per_episode_chunk_s']:.4f} s, "
              f"row 0 vs batch 1 {r['row0_vs_batch1_max_abs_diff']:.1e}")
PY
