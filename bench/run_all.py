"""Run every shipped benchmark in turn (single core each): ``python -m bench.run_all``.

Each benchmark prints its own table with the baseline measured in the same run. Timings on a shared
machine vary by +-20 %: compare ratios, not absolute numbers, across machines.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time

BENCHES = ["bench_raycast", "bench_detect", "bench_solve", "bench_pipeline", "bench_ekf", "bench_recording",
           "bench_x4", "bench_simtwo"]


def main() -> int:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    failed = []
    for name in BENCHES:
        if importlib.util.find_spec(f"bench.{name}") is None:
            continue
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, "-m", f"bench.{name}"], env=env)
        print(f"=== {name}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
