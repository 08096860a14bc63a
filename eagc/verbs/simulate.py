"""``eagc simulate CASE --control primary|agc|eagc --duration S --out DIR``: the monolithic loop.

Every layer's logic runs in this one process with messages handed over in memory, on the
channel layout of the distributed runtime. Writes DIR/run.mcap, DIR/summary.json (built
from the recorded messages as they are written, as the recorder of a distributed run
builds it: equal to what ``eagc report`` computes from the file), DIR/trajectories.npz and
DIR/frequency.png.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from eagc.outputs import prepare_out_dir
from eagc.safefiles import write_atomically
from eagc.verbs.run import (
    add_impairment_arguments,
    check_duration,
    check_impair_keys,
    impairment_args,
)
from topology import load_case
from topology.delay_budget import run_degraded, warning_lines
from topology.load import announce_large_case
from topology.periods import CONTROL_MODES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("case", help="shipped case name (e.g. five_bus) or a .toml / MATPOWER .m path")
    p.add_argument("--control", choices=CONTROL_MODES, default="eagc")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: the scenario's duration_s)")
    p.add_argument("--scenario", default=None,
                   help="scenario TOML or shipped scenario name overriding the case's [scenario]")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/CASE_CONTROL)")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    p.add_argument("--no-plot", action="store_true", help="do not draw DIR/frequency.png")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--network", choices=("dynamic", "phasor"), default=None,
                   help="network model, overriding the case's [control] network "
                        "(phasor: quasi-static, algebraic network)")
    add_impairment_arguments(p)


def main(args: argparse.Namespace) -> int:
    from eagc.inprocess import record_in_process
    from eagc.simulate import stderr_progress
    from recordings.report import RunSummarizer

    check_duration(args.duration)
    rules, seed = impairment_args(args)
    announce_large_case(args.case, "eagc simulate")
    case = load_case(args.case, args.scenario)
    if args.network:
        from plant_sim.phasor import with_network

        case = with_network(case, args.network)
    check_impair_keys(args, case)
    degraded = run_degraded(case, rules, args.duration)
    for line in warning_lines(degraded):
        print(f"eagc simulate: {line}", file=sys.stderr)
    out = prepare_out_dir(args.out or Path("runs") / f"{case.name}_{args.control}", args.overwrite)
    progress = None if args.quiet else stderr_progress(f"simulate {case.name} {args.control}")
    duration = float(args.duration if args.duration is not None else case.scenario.duration_s)
    # the summary of every message as it is recorded (reading an hour's 2 M messages back
    # from the file would cost as much as the run)
    summarizer = RunSummarizer(case, args.control, duration, degraded)
    wall = record_in_process(case, args.control, out / "run.mcap", args.duration,
                             scenario=args.scenario, progress=progress, impairments=rules,
                             seed=seed, summarizer=summarizer)
    traj = summarizer.traj.arrays()
    summary = summarizer.summary(traj)
    summary["wall_s"] = round(wall, 3)
    # uncompressed: float samples barely compress (an hour: 53 MB raw, 38 MB compressed,
    # which took 2.2 s of the run)
    np.savez(out / "trajectories.npz", **traj)
    write_atomically(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    if not args.no_plot:
        from eagc.figures import plot_run

        plot_run(traj, out / "frequency.png", title=f"{case.name} — {args.control}",
                 f_base_hz=case.f_base_hz, s_base_mva=case.s_base_mva,
                 gen_ids=case.gens.ids, area_ids=case.areas.ids)
    if not args.quiet:
        worst = max(abs(v) for v in summary["freq_dev_final_hz"].values()) * 1e3
        print(f"{case.name} {args.control}: {duration:g} s simulated in {wall:.2f} s wall; "
              f"max |df| at the end {worst:.3f} mHz; wrote {out}/summary.json and run.mcap")
    return 0
