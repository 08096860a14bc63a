"""``eagc demo``: the paper's comparison — primary only, conventional AGC and E-AGC on one plant.

Each controller runs as the distributed system (separate processes over Zenoh, recorded to
MCAP; ``--in-process`` runs the same logic in one process). Then figures (the paper's
Figs. 2(a), 2(b), 3, a side-by-side comparison, the modes) and the comparison table, all
from the recordings; it ends by printing where everything is.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from eagc.errors import UsageError
from eagc.outputs import prepare_out_dir
from topology import load_case
from topology.load import resolve_scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", default="five_bus", help="shipped case name or .toml/.m path")
    p.add_argument("--scenario", default=None,
                   help="scenario TOML or shipped scenario name (e.g. five_bus_res_fluctuation)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds per run")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/demo_CASE)")
    p.add_argument("--in-process", action="store_true",
                   help="run every layer in one process instead of separate processes")
    p.add_argument("--quiet", action="store_true")


def main(args: argparse.Namespace) -> int:
    from eagc.demo import markdown_table, run_demo
    from eagc.figures import plot_comparison, plot_frequency, plot_modes
    from eagc.modes import modes

    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a positive number of seconds (got {args.duration})")
    scenario = resolve_scenario(args.scenario) if args.scenario else None
    case = load_case(args.case, scenario)
    tag = f"{case.name}" + (f"_{Path(scenario).stem}" if scenario else "")
    out = prepare_out_dir(args.out or Path("runs") / f"demo_{tag}", overwrite=True)
    runs = run_demo(case, args.case, out, args.duration, scenario, not args.in_process, args.quiet)
    titles = {"primary": "Fig. 2(a): primary control only", "agc": "Fig. 2(b): conventional AGC",
              "eagc": "Fig. 3: E-AGC"}
    names = {"primary": "fig2a_primary.png", "agc": "fig2b_agc.png", "eagc": "fig3_eagc.png"}
    figs = [plot_frequency(r.run.traj, out / names[c], case=case, title=f"{case.name} — {titles[c]}")
            for c, r in runs.items()]
    figs.append(plot_comparison({c: r.run.traj for c, r in runs.items()}, out / "comparison.png",
                                case=case))

    def progress(control: str):  # a large closed loop's modes take minutes: say where they are
        def say(i: int, n: int, f_hz: float, found: int) -> None:
            if not args.quiet:
                print(f"eagc demo: {control} modes, shift {i}/{n} ({f_hz:g} Hz): {found} so far",
                      file=sys.stderr, flush=True)
        return say

    figs.append(plot_modes({c: modes(case, c, max_hz=5.0, progress=progress(c)) for c in runs},
                           out / "modes.png", case=case))
    rows = {c: r.table for c, r in runs.items()}
    table = markdown_table(case, rows)
    (out / "comparison.md").write_text(table)
    (out / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(table)
    print("figures:    " + ", ".join(str(f) for f in figs))
    print(f"table:      {out}/comparison.md (and comparison.json)")
    print("recordings: " + ", ".join(f"{out}/{c}/run.mcap" for c in runs))
    return 0
