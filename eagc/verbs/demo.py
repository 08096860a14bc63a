"""``eagc demo``: the paper's comparison — primary only, conventional AGC and E-AGC on one plant.

Runs the three controllers on the case's scenario (monolithic loop), writes each run's
summary, trajectories and figure, a side-by-side frequency figure (the paper's Figs. 2(a),
2(b) and 3) and a comparison table, and prints where they are.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from agents.params import CONTROL_MODES
from eagc.errors import UsageError
from eagc.outputs import prepare_out_dir, summary_of
from eagc.simulate import simulate, stderr_progress
from topology import load_case


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", default="five_bus", help="shipped case name or .toml/.m path")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds per run")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/demo_CASE)")
    p.add_argument("--quiet", action="store_true")


def comparison_table(summaries: dict[str, dict]) -> str:
    """Markdown table of the headline metrics of each controller."""
    head = ("| control | max abs df end (mHz) | peak abs df (mHz) | max osc RMS 0.5-5 Hz (mHz) "
            "| max abs ACE end (MW) | max abs tie dev end (MW) | control cost (pu^2 s) |")
    rows = [head, "|" + "---|" * 7]
    for ctl, s in summaries.items():
        def mx(key, scale=1.0, s=s):
            return max(abs(v) for v in s[key].values()) * scale
        rows.append(f"| {ctl} | {mx('freq_dev_final_hz', 1e3):.3f} | {mx('freq_dev_peak_hz', 1e3):.1f} "
                    f"| {mx('osc_rms_mhz'):.4f} | {mx('ace_final_mw'):.4f} | "
                    f"{mx('tie_dev_final_mw'):.4f} | {s['control_cost']:.4f} |")
    return "\n".join(rows) + "\n"


def main(args: argparse.Namespace) -> int:
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a positive number of seconds (got {args.duration})")
    case = load_case(args.case)
    out = prepare_out_dir(args.out or Path("runs") / f"demo_{case.name}", overwrite=True)
    from eagc.figures import plot_comparison, plot_run

    results, summaries = {}, {}
    for ctl in CONTROL_MODES:
        progress = None if args.quiet else stderr_progress(f"demo {case.name} {ctl}")
        res = simulate(case, ctl, args.duration, progress)
        run_dir = prepare_out_dir(out / ctl, overwrite=True)
        summaries[ctl] = summary_of(res)
        (run_dir / "summary.json").write_text(json.dumps(summaries[ctl], indent=2) + "\n")
        np.savez_compressed(run_dir / "trajectories.npz", **res.traj)
        plot_run(res.traj, run_dir / "frequency.png", title=f"{case.name} — {ctl}",
                 f_base_hz=case.f_base_hz, s_base_mva=case.s_base_mva,
                 gen_ids=case.gens.ids, area_ids=case.areas.ids)
        results[ctl] = res.traj
    fig = plot_comparison(results, out / "comparison.png", case=case)
    table = comparison_table(summaries)
    (out / "comparison.md").write_text(f"# {case.name}: primary vs AGC vs E-AGC\n\n{table}")
    print(table)
    print(f"figures: {fig} and {out}/<control>/frequency.png")
    print(f"table:   {out}/comparison.md; summaries: {out}/<control>/summary.json")
    return 0
