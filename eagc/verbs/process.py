"""Start one process of a run by hand: ``eagc plant``, ``eagc agent gen|area ID``,
``eagc coordinator``, ``eagc record``. All need ``--run-id`` and ``--connect`` (a Zenoh
router, e.g. the endpoint an ``eagc run`` printed, or ``zenohd``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from eagc.verbs.run import add_run_arguments, check_run_arguments, config_from_args
from wire.process import run_process


def add_plant_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, need_id=True)
    p.add_argument("--no-recorder", action="store_true", help="do not wait for a recorder")


def plant(args: argparse.Namespace) -> int:
    from plant_sim.process import main

    check_run_arguments(args)
    run_process("plant", main, config_from_args(args, solve_operating_point=False), not args.no_recorder)
    return 0


def add_agent_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("layer", choices=["gen", "area"], help="generator agent or area agent")
    p.add_argument("id", help="generator or area id")
    add_run_arguments(p, need_id=True)


def agent(args: argparse.Namespace) -> int:
    from agents.process import area_main, gen_main

    check_run_arguments(args)
    fn = gen_main if args.layer == "gen" else area_main
    run_process(f"{args.layer}/{args.id}", fn, config_from_args(args, solve_operating_point=False), args.id)
    return 0


def add_coordinator_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, need_id=True)


def coordinator(args: argparse.Namespace) -> int:
    from coordinator.process import main

    check_run_arguments(args)
    run_process("coordinator", main, config_from_args(args, solve_operating_point=False))
    return 0


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, need_id=True)
    p.add_argument("-o", "--output", type=Path, required=True, help="MCAP file to write")


def record(args: argparse.Namespace) -> int:
    from recordings.recorder import main

    check_run_arguments(args)
    run_process("recorder", main, config_from_args(args, solve_operating_point=False), str(args.output))
    return 0
