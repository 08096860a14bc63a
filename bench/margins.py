"""Benchmark of ``eagc margins``: wall time of the sampled-data analysis (discretised plant,
eigenvalues at the given delay, the delay margin of every link class the control uses).
The target is under 10 s for ieee39 (issue 17).

Usage: python bench/margins.py [--case ieee39] [--control eagc] [--repeat 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from common import EAGC, checkout_env, emit  # bench/common.py (scripts run from bench/)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--case", default="ieee39")
    ap.add_argument("--control", default="eagc,agc")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results: dict = {"case": args.case, "target_s": 10.0, "runs": {}}
    for control in args.control.split(","):
        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            subprocess.run([*EAGC, "margins", args.case, "--control", control, "--json"],
                           check=True, stdout=subprocess.DEVNULL, env=checkout_env())
            best = min(best, time.perf_counter() - t0)
        results["runs"][control] = {"best_wall_s": round(best, 3), "under_target": best < 10.0}
    return emit(results, args.json)


if __name__ == "__main__":
    sys.exit(main())
