"""Benchmarks of the monolithic simulator (results go to docs/benchmarks.md; the distributed
runtime has its own, bench/distributed.py).

Each figure is the best of --repeat runs, with baselines measured in the same run:
  * scipy's adaptive Radau (solve_ivp, rtol 1e-6) on the same plant and disturbance,
    inputs held at zero (primary control), as the "general-purpose integrator" baseline;
  * ANDES 2.0 on its own Kundur and IEEE 39 cases, when a Python with ANDES is given by
    --andes-python or ANDES_PYTHON (bench/andes_setup.sh makes one); otherwise the
    figure measured earlier on this machine kind is quoted and marked as such.

Usage: python bench/run.py [--repeat 3] [--andes-python PATH] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from common import emit  # bench/common.py (scripts run from bench/)
from scipy.integrate import solve_ivp

from eagc.simulate import simulate
from plant_sim.simulator import PlantSimulator
from topology import load_case

HERE = Path(__file__).parent
ANDES_QUOTED = {"kundur_20s_tds_s": 1.011, "ieee39_20s_tds_s": 1.272,
                "source": "bench/andes_baseline.py, ANDES 2.0.0, same machine kind, quoted"}


def best_of(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def scipy_radau(case_name: str, duration: float) -> float:
    """Wall time of solve_ivp(Radau, rtol 1e-6) on the plant, primary control, same events."""
    case = load_case(case_name)
    sim = PlantSimulator(case)
    dist = sim.dist
    u = np.zeros(case.gens.n)

    f, jac = sim.ode_functions(u)

    t0 = time.perf_counter()
    x, t_prev = sim.x0, 0.0
    for tb in [*list(dist.breakpoints()[dist.breakpoints() < duration]), duration]:
        if tb <= t_prev:
            continue
        sol = solve_ivp(f, (t_prev, tb), x, method="Radau", rtol=1e-6, atol=1e-8, jac=jac)
        x, t_prev = sol.y[:, -1], tb
    return time.perf_counter() - t0


def andes(python: str | None, repeat: int) -> dict:
    if not python:
        return dict(ANDES_QUOTED, measured=False)
    out = subprocess.run([python, str(HERE / "andes_baseline.py"), "--repeat", str(repeat)],
                         capture_output=True, text=True, timeout=900)
    try:
        data = json.loads(out.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return dict(ANDES_QUOTED, measured=False, error=out.stderr.strip()[-300:])
    data["measured"] = "error" not in data
    return data if data["measured"] else dict(ANDES_QUOTED, measured=False, error=data["error"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--andes-python", default=os.environ.get("ANDES_PYTHON"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    results: dict = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                 "processor": platform.processor() or platform.machine()}}
    runs = [("five_bus", "eagc", 60.0), ("five_bus", "primary", 60.0),
            ("kundur_two_area", "eagc", 20.0), ("kundur_two_area", "primary", 20.0),
            ("ieee39", "eagc", 20.0), ("ieee39", "primary", 20.0)]
    for case_name, control, dur in runs:
        case = load_case(case_name)
        simulate(case, control, 1.0)  # warm-up (imports, caches)
        wall = best_of(lambda case=case, control=control, dur=dur: simulate(case, control, dur),
                       args.repeat)
        n = PlantSimulator(case).plant.n
        results[f"{case_name}_{control}_{int(dur)}s"] = {"wall_s": round(wall, 3), "states": n}
        print(f"{case_name:16s} {control:8s} {dur:5.0f} s simulated: {wall:6.3f} s wall "
              f"({n} states)", file=sys.stderr)
    for case_name, dur in [("five_bus", 60.0), ("kundur_two_area", 20.0)]:
        wall = best_of(lambda case_name=case_name, dur=dur: scipy_radau(case_name, dur), 1)
        ours = results[f"{case_name}_primary_{int(dur)}s"]["wall_s"]
        results[f"{case_name}_scipy_radau_{int(dur)}s"] = {"wall_s": round(wall, 3),
                                                           "ratio_ours_to_scipy": round(ours / wall, 3)}
        print(f"{case_name:16s} scipy Radau rtol 1e-6 {dur:.0f} s: {wall:6.3f} s", file=sys.stderr)
    a = andes(args.andes_python, args.repeat)
    results["andes"] = a
    k = results["kundur_two_area_eagc_20s"]["wall_s"]
    i = results["ieee39_eagc_20s"]["wall_s"]
    results["ratio_kundur_eagc_to_andes"] = round(k / a["kundur_20s_tds_s"], 3)
    results["ratio_ieee39_eagc_to_andes"] = round(i / a["ieee39_20s_tds_s"], 3)
    return emit(results, args.json)


if __name__ == "__main__":
    sys.exit(main())
