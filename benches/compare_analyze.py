#!/usr/bin/env python3
"""Compare `aegis analyze` builds side by side on the paper-size bench input.

Runs each binary in turn, alternating, so that all of them see the same
machine, and prints the minimum, lower quartile and median wall time of the
whole process. Use it to judge a change: keep a copy of the binary before it
(say `cp target/release/aegis aegis-before`), build, then

    benches/compare_analyze.py ./aegis-before target/release/aegis

The input is the one benches/run_analysis_bench.sh generates
(target/bench-analysis). Every run is pinned to one core (--core, default the
last one) and writes into a fresh output directory per binary.
"""

import argparse
import os
import shutil
import statistics
import subprocess
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("binaries", nargs="+", help="aegis binaries to compare")
    ap.add_argument("--runs", type=int, default=15, help="runs per binary (default 15)")
    ap.add_argument("--core", default=str(os.cpu_count() - 1), help="core to pin to")
    ap.add_argument("--data", default="target/bench-analysis", help="bench input directory")
    args = ap.parse_args()
    pin = ["taskset", "-c", args.core] if shutil.which("taskset") else []
    times = {b: [] for b in args.binaries}
    for _ in range(args.runs):
        for i, b in enumerate(args.binaries):
            out = os.path.join(args.data, f"compare-out-{i}")
            shutil.rmtree(out, ignore_errors=True)
            cmd = pin + [b, "analyze", "--cells", os.path.join(args.data, "cells.csv"),
                         "--scores", os.path.join(args.data, "scores.csv"), "--out", out]
            t = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            times[b].append(time.perf_counter() - t)
    width = max(len(b) for b in args.binaries)
    for b, v in times.items():
        v.sort()
        print(f"{b:<{width}}  min {v[0] * 1e3:7.1f} ms  q25 {v[len(v) // 4] * 1e3:7.1f} ms  "
              f"median {statistics.median(v) * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
