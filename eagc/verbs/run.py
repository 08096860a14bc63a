"""``eagc run CASE --control … --clock lockstep|realtime --out DIR``: the distributed runtime.

Every layer is its own process (plant, one agent per generator, one per area, the
coordinator, the recorder), talking only over Zenoh. Writes DIR/run.mcap and
DIR/summary.json (the keys of ``eagc simulate``, computed from the recording).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from eagc.controllers import CONTROL_MODES
from eagc.errors import UsageError
from eagc.launcher import default_config, launch
from eagc.outputs import prepare_out_dir
from wire.protocol import check_id
from wire.runconf import CLOCKS


def add_run_arguments(p: argparse.ArgumentParser, need_id: bool = False) -> None:
    """Options every process of a run takes (the launcher passes them on)."""
    p.add_argument("case", help="shipped case name or a .toml / .m path")
    p.add_argument("--control", choices=CONTROL_MODES, default="eagc")
    p.add_argument("--clock", choices=CLOCKS, default="lockstep")
    p.add_argument("--speed", type=float, default=1.0,
                   help="real-time pacing: simulated seconds per wall second")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--scenario", default=None, help="scenario TOML replacing the case's")
    p.add_argument("--run-id", required=need_id, default=None,
                   help="separates concurrent runs (letters, digits, _ . -)")
    p.add_argument("--connect", required=need_id, default=None, metavar="tcp/HOST:PORT",
                   help="join this Zenoh router instead of starting one")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default runs/CASE_CONTROL_CLOCK)")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    p.add_argument("--quiet", action="store_true")


def check_run_arguments(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--speed must be a positive number (got {args.speed})")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a positive number of seconds (got {args.duration})")
    if args.run_id is not None:
        try:
            check_id("--run-id", args.run_id)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if args.connect is not None and not args.connect.startswith(("tcp/", "udp/", "quic/", "tls/")):
        raise UsageError(f"--connect must look like tcp/HOST:PORT (got {args.connect!r})")


def config_from_args(args: argparse.Namespace, solve_operating_point: bool = True):
    return default_config(args.case, args.control, args.clock, args.speed, args.duration,
                          args.scenario, args.run_id, args.connect, solve_operating_point)


def main(args: argparse.Namespace) -> int:
    check_run_arguments(args)
    conf = config_from_args(args)  # validates the case before anything is written
    name = conf.run_id.rsplit("-", 1)[0]
    out = prepare_out_dir(args.out or Path("runs") / f"{name}_{args.clock}", args.overwrite)
    return launch(conf, out, connect=args.connect, quiet=args.quiet)
