"""The ``eagc`` command: one sub-command per verb module in :mod:`eagc.verbs`.

Nothing heavy is imported at module level: every process ``eagc run`` spawns imports this
module again as its ``__main__`` (the ``spawn`` start method), and needs none of it.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# One BLAS thread per process (set before numpy loads; an explicit setting wins): the
# matrices are small, and a run has a dozen processes on a few cores. OpenBLAS's own pool
# costs every process ~0.1 s of CPU at import and competes with the control processes.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

VERBS = {
    "simulate": "run plant and controllers in one process",
    "run": "run every layer as its own process over Zenoh, recorded to MCAP",
    "modes": "eigenvalues of the linearised closed loop",
    "margins": "delay margins of the sampled-data closed loop, per link class",
    "tune": "E-AGC or AGC weights for a declared delay, as a [control] table",
    "demo": "compare primary, AGC and E-AGC on one case (figures and table)",
    "sweep": "regulation quality against communication delay and loss (table and figure)",
    "compare": "attribution: controllers and ablations on one case (table and figure)",
    "case": "what a case loads as: buses, units per area, defaults, control parameters",
}
# single processes of a run, started by hand: (verb, help, add_arguments, main) in verbs.process
PROCESS_VERBS = {
    "plant": ("the plant process of a run", "add_plant_arguments", "plant"),
    "agent": ("a generator or area agent of a run", "add_agent_arguments", "agent"),
    "coordinator": ("the coordinator of a run", "add_coordinator_arguments", "coordinator"),
    "record": ("a recorder of a run", "add_record_arguments", "record"),
}
# verbs on a recording, in verbs.recording
RECORDING_VERBS = {
    "info": "channels, counts, time range and metadata of a recording",
    "report": "the metrics of a recorded run (--json: the summary.json keys)",
    "plot": "figure of a recorded run",
    "export": "CSV per channel, or a JSON-encoded MCAP copy",
    "verify": "re-execute processes from their recorded inputs and compare outputs",
    "replay": "republish a recording onto Zenoh with its original timing",
    "recover": "a valid file from an MCAP whose writer was killed",
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad input as one line (exit 2), without the usage block."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="eagc", description="Enhanced AGC prototype: simulate, analyse, run.")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    for name, help_ in VERBS.items():
        mod = importlib.import_module(f"eagc.verbs.{name}")
        p = sub.add_parser(name, help=help_, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    proc = importlib.import_module("eagc.verbs.process")
    for name, (help_, adder, fn) in PROCESS_VERBS.items():
        p = sub.add_parser(name, help=help_, description=proc.__doc__)
        getattr(proc, adder)(p)
        p.set_defaults(_main=getattr(proc, fn))
    rec = importlib.import_module("eagc.verbs.recording")
    for name, help_ in RECORDING_VERBS.items():
        fn = getattr(rec, name)
        p = sub.add_parser(name, help=help_, description=fn.__doc__)
        getattr(rec, f"add_{name}_arguments")(p)
        p.set_defaults(_main=fn)
    return parser


def main(argv: list[str] | None = None) -> int:
    from eagc.errors import UsageError
    from plant_sim.errors import ConvergenceError, PowerFlowError
    from recordings.errors import RecordingError
    from topology.errors import TopologyError
    from wire.impair import ImpairmentError
    from wire.transport import IdentityError, UnreachableError

    args = build_parser().parse_args(argv)
    try:
        if getattr(args, "scenario", None):  # a shipped scenario's name or a path, from here on a path
            from topology.load import resolve_scenario

            args.scenario = resolve_scenario(args.scenario)
        return int(args._main(args))
    except (TopologyError, UsageError, RecordingError, ImpairmentError, PowerFlowError,
            UnreachableError, IdentityError) as exc:
        # a power flow that does not converge is the case's data: bad input, exit 2
        print(f"eagc {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except ConvergenceError as exc:
        print(f"eagc {args.verb}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"eagc {args.verb}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. head
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


def entry() -> None:
    """The ``eagc`` program: ``main``, then exit with its code. Its outcome is decided once
    ``main`` returns: a Ctrl-C or kill that comes while the interpreter exits is ignored,
    not a death by that signal (measured: a second Ctrl-C 0.3 s after the first, landing
    there, ended ``eagc run`` by SIGINT instead of with its 130)."""
    from wire.supervision import ignore_stop_signals

    code = 1
    try:
        code = main()
    finally:
        ignore_stop_signals()
    sys.exit(code)


if __name__ == "__main__":
    entry()
