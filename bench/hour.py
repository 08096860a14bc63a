"""Hour-long scenarios at AGC time scales (results in docs/benchmarks.md).

Whole-process wall time of one simulated hour of five_bus (``five_bus_hour``: multiscale RES,
load ramps) under each controller, in one process (``eagc simulate``, recording included)
and as the distributed lock-step run (``eagc run``: 9 processes over Zenoh, every message
recorded). The baseline, measured in the same run, is the same command for 60 simulated
seconds: the ratio says how the cost grows with the run's length (60 would be linear).
Each figure comes with the CPU seconds the command's processes used (user + system): on a
shared machine the wall time of a run measures the other jobs too, its CPU time much less.
Targets: in-process under 60 s, distributed under 10 minutes.

Usage: python bench/hour.py [--controls eagc,agc] [--no-distributed] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import EAGC, checkout_env, emit  # bench/common.py (scripts run from bench/)


def timed(args: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of one whole ``eagc`` process and its children (it must succeed)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run([*EAGC, *args], capture_output=True, text=True,
                         env=checkout_env(OPENBLAS_NUM_THREADS="1"))
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"bench/hour.py: {' '.join(args)} failed: {res.stderr.strip()[-400:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controls", default="eagc,agc")
    ap.add_argument("--no-distributed", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    out: dict = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} "
                            f"CPUs, Python {platform.python_version()}",
                 "scenario": "five_bus_hour", "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for ctl in a.controls.split(","):
            row = {}
            for verb, key in (("simulate", "in_process"), ("run", "distributed_lockstep")):
                if verb == "run" and a.no_distributed:
                    continue
                for dur in (60, 3600):
                    d = Path(tmp) / f"{ctl}_{verb}_{dur}"
                    extra = ["--quiet"]
                    wall, cpu = timed(
                        [verb, "five_bus", "--scenario", "five_bus_hour", "--control", ctl,
                         "--duration", str(dur), "--out", str(d), *extra])
                    row[f"{key}_{dur}s_wall_s"] = round(wall, 2)
                    row[f"{key}_{dur}s_cpu_s"] = round(cpu, 2)
                    print(f"hour bench: {ctl} {verb} {dur} s: {wall:.1f} s wall, {cpu:.1f} s CPU",
                          file=sys.stderr, flush=True)
                row[f"{key}_hour_over_minute"] = round(row[f"{key}_3600s_wall_s"]
                                                       / row[f"{key}_60s_wall_s"], 1)
                mcap = Path(tmp) / f"{ctl}_{verb}_3600" / "run.mcap"
                row[f"{key}_recording_mb"] = round(mcap.stat().st_size / 1e6, 1)
            out["runs"][ctl] = row
    return emit(out, a.json)


if __name__ == "__main__":
    raise SystemExit(main())
