#!/usr/bin/env python3
"""ANDES baseline timings for the eagc benchmark (standalone: does not import eagc).

Run with a Python that has ANDES installed (see bench/andes_setup.sh):

    python bench/andes_baseline.py --repeat 3

Loads ANDES's shipped Kundur two-area and IEEE 39-bus cases (and with --cases gb its 2224-bus
GB network), solves power flow and runs the
time-domain simulation with ANDES defaults (implicit trapezoid, fixed step h = 1/30 s) to tf.
Setup (parse + System.setup), power flow and TDS are timed separately with
time.perf_counter; each figure is the best of --repeat runs on a freshly loaded system, after
one untimed warm-up run per case (which absorbs ANDES's one-off code generation and imports).
Prints one JSON line on stdout. Exit code 3 if ANDES cannot be imported, 1 if a run fails.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

CASES: dict[str, str] = {
    "kundur": "kundur/kundur_full.xlsx",
    "ieee39": "ieee39/ieee39_full.xlsx",
    "gb": "GBnetwork/GBnetwork.xlsx",  # 2224 buses, classical machines, a line trip
}
DEFAULT_CASES = "kundur,ieee39"

FACTS = ("steps", "t_end", "h", "method", "linsolver", "events", "n_bus", "dae_n", "dae_m")


def run_once(andes: Any, rpath: str, tf: float) -> dict[str, Any]:
    """Load, solve power flow and run TDS once; return phase times and run facts."""
    t0 = time.perf_counter()
    ss = andes.load(andes.get_case(rpath), no_output=True, default_config=True)
    t1 = time.perf_counter()
    if ss is None:
        raise RuntimeError(f"andes.load failed for {rpath}")
    if not ss.PFlow.run():
        raise RuntimeError(f"power flow did not converge for {rpath}")
    t2 = time.perf_counter()
    c2 = time.process_time()  # CPU of every thread of the process (BLAS, KLU)
    ss.TDS.config.tf = tf
    ss.TDS.config.no_tqdm = 1  # the progress bar writes to stdout; numerics unaffected
    ok = ss.TDS.run()
    tg = ss.Toggle  # scheduled switching events shipped with the case
    events = [f"{d}@{t:g}s" for d, t, u in zip(tg.dev.v, tg.t.v, tg.u.v, strict=True) if u > 0]
    t3 = time.perf_counter()
    c3 = time.process_time()
    if not ok:
        raise RuntimeError(f"TDS failed for {rpath} at t={float(ss.dae.t):.4f} s")
    return {
        "setup_s": t1 - t0,
        "pflow_s": t2 - t1,
        "tds_s": t3 - t2,  # TDS.run wall time: TDS init + integration loop
        "tds_cpu_s": c3 - c2,  # its CPU time
        "tds_loop_s": float(ss.TDS.exec_time),  # ANDES's own timer: integration loop only
        "steps": int(ss.dae.kcount),
        "t_end": float(ss.dae.t),
        "h": float(ss.TDS.config.tstep),
        "method": str(ss.TDS.config.method),
        "linsolver": str(ss.runtime.sparselib),
        "events": events,
        "n_bus": int(ss.Bus.n),
        "dae_n": int(ss.dae.n),
        "dae_m": int(ss.dae.m),
        "models": {name: int(m.n) for name, m in ss.models.items() if m.n > 0},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per case (best of)")
    parser.add_argument("--tf", type=float, default=20.0, help="simulated time, s")
    parser.add_argument("--models", action="store_true", help="include per-case model counts")
    parser.add_argument("--cases", default=DEFAULT_CASES,
                        help=f"comma-separated, of {', '.join(CASES)} (default {DEFAULT_CASES})")
    args = parser.parse_args()
    names = [c for c in args.cases.split(",") if c]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        parser.error(f"--cases: unknown case {unknown[0]!r} (known: {', '.join(CASES)})")

    t0 = time.perf_counter()
    try:
        import andes
    except ImportError as exc:
        print(json.dumps({"error": f"ANDES not installed: {exc}", "python": sys.executable}))
        return 3
    out: dict[str, Any] = {
        "andes_version": andes.__version__,
        "import_s": time.perf_counter() - t0,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "repeat": args.repeat,
        "tf": args.tf,
    }
    andes.config_logger(stream_level=40, file=False)
    tag = f"{args.tf:g}s"
    try:
        for name, rpath in ((n, CASES[n]) for n in names):
            t0 = time.perf_counter()
            warm = run_once(andes, rpath, args.tf)  # untimed: codegen/undill, caches
            out[f"{name}_warmup_s"] = time.perf_counter() - t0
            runs = [run_once(andes, rpath, args.tf) for _ in range(max(1, args.repeat))]
            out[f"{name}_{tag}_tds_s"] = min(r["tds_s"] for r in runs)
            out[f"{name}_{tag}_tds_cpu_s"] = min(r["tds_cpu_s"] for r in runs)
            out[f"{name}_tds_loop_s"] = min(r["tds_loop_s"] for r in runs)
            out[f"{name}_setup_s"] = min(r["setup_s"] for r in runs)
            out[f"{name}_pflow_s"] = min(r["pflow_s"] for r in runs)
            for key in FACTS:
                out[f"{name}_{key}"] = warm[key]
            if args.models:
                out[f"{name}_models"] = warm["models"]
    except Exception as exc:  # report what was measured so far
        out["error"] = f"{type(exc).__name__}: {exc}"
        print(json.dumps(out))
        return 1
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
