"""The ``eagc`` command: one sub-command per verb module in :mod:`eagc.verbs`."""

from __future__ import annotations

import argparse
import importlib
import sys

from eagc.errors import UsageError
from plant_sim.integrate import ConvergenceError
from plant_sim.powerflow import PowerFlowError
from topology.errors import TopologyError

VERBS = {
    "simulate": "run plant and controllers in one process",
    "modes": "eigenvalues of the linearised closed loop",
    "demo": "compare primary, AGC and E-AGC on one case (figures and table)",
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._main(args))
    except (TopologyError, UsageError) as exc:
        print(f"eagc {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except (PowerFlowError, ConvergenceError) as exc:
        print(f"eagc {args.verb}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"eagc {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
