"""``eagc run CASE --control … --clock lockstep|realtime --out DIR``: the distributed runtime.

Every layer is its own process (plant, one agent per generator, one per area, the
coordinator, the recorder), talking only over Zenoh. Writes DIR/run.mcap and
DIR/summary.json (the keys of ``eagc simulate``, from every recorded message).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

from eagc.errors import UsageError
from eagc.outputs import prepare_out_dir
from topology.periods import CONTROL_MODES
from wire.protocol import check_id
from wire.runconf import CLOCKS, NONCE_BYTES


def add_run_arguments(p: argparse.ArgumentParser, need_id: bool = False) -> None:
    """Options every process of a run takes (the launcher passes them on)."""
    p.add_argument("case", help="shipped case name or a .toml / .m path")
    p.add_argument("--control", choices=CONTROL_MODES, default="eagc")
    p.add_argument("--clock", choices=CLOCKS, default="lockstep")
    p.add_argument("--speed", type=float, default=1.0,
                   help="real-time pacing: simulated seconds per wall second")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--scenario", default=None,
                   help="scenario TOML or shipped scenario name, replacing the case's")
    p.add_argument("--run-id", required=need_id, default=None,
                   help="separates concurrent runs (letters, digits, _ . -)")
    p.add_argument("--connect", required=need_id, default=None, metavar="tcp/HOST:PORT",
                   help="join this Zenoh router instead of starting one")
    add_impairment_arguments(p)
    p.add_argument("--auth-key-file", type=Path, default=None, metavar="FILE",
                   help="authenticate every message with the HMAC-SHA256 key (hex) in FILE")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                   help="longest wait for a due message (lock-step) or for a silent peer; "
                        "a recorder gives up after twice this without any message")
    p.add_argument("--run-nonce", default=None, metavar="HEX",
                   help=f"the run nonce every message carries ({2 * NONCE_BYTES} hex digits; "
                        "eagc run draws a fresh one, processes started by hand share this or "
                        "the one derived from --run-id)")


def add_impairment_arguments(p: argparse.ArgumentParser) -> None:
    """``--delay``, ``--loss``, ``--impair-keys``, ``--seed`` (docs/protocol.md, impairments)."""
    p.add_argument("--delay", default=None, metavar="D",
                   help="constant delay on the communication links, e.g. 50ms")
    p.add_argument("--loss", type=float, default=None, metavar="P",
                   help="Bernoulli loss probability on the communication links")
    p.add_argument("--impair-keys", default=None, metavar="PATTERNS",
                   help="comma-separated key patterns to impair instead (e.g. '*/zc,*/zr')")
    p.add_argument("--seed", type=int, default=None, help="impairment seed (default: scenario's)")


def impairment_args(args: argparse.Namespace) -> tuple[tuple, int | None]:
    """(rules, seed) from the command line; bad values are a UsageError."""
    from wire.impair import ImpairmentError, command_line_rule, parse_seconds

    try:
        delay = None if args.delay is None else parse_seconds(args.delay)
    except ValueError:
        raise UsageError(f"--delay must be a duration like 50ms or 0.05 (got {args.delay!r})") from None
    if args.loss is not None and not (0.0 <= args.loss <= 1.0):
        raise UsageError(f"--loss must be a probability in [0, 1] (got {args.loss})")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be >= 0 (got {args.seed})")
    try:
        rule = command_line_rule(delay, args.loss, args.impair_keys)
    except ImpairmentError as exc:
        raise UsageError(str(exc)) from None
    return ((rule,) if rule else ()), args.seed


def check_impair_keys(args: argparse.Namespace, case) -> None:
    """Every ``--impair-keys`` pattern matches some key of ``case`` (a typo impairs
    nothing and would go unnoticed)."""
    import fnmatch

    from wire.protocol import Keys, relative_key

    if not getattr(args, "impair_keys", None):
        return
    k = Keys("RUN")
    gens, areas = [str(g) for g in case.gens.ids], [str(a) for a in case.areas.ids]
    keys = [relative_key(x) for x in (
        k.grid(), *(f(g) for g in gens for f in (k.meas, k.u, k.zc)),
        *(f(a) for a in areas for f in (k.tie, k.zr, k.us)),
        *(k.cmd(a, g) for a in areas for g in gens))]
    for pattern in args.impair_keys.split(","):
        if not any(fnmatch.fnmatchcase(key, pattern) for key in keys):
            raise UsageError(f"--impair-keys {pattern!r} matches no key of case {case.name} "
                             f"(keys look like {keys[1]}, {keys[3]}, {keys[-1]})")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default runs/CASE_CONTROL_CLOCK)")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    p.add_argument("--auth", action="store_true",
                   help="authenticate every message with a new per-run HMAC-SHA256 key")
    p.add_argument("--latency-log", type=Path, default=None, metavar="FILE",
                   help="real time: write the plant's measurement-to-control latencies (JSON)")
    p.add_argument("--quiet", action="store_true")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--deployment", type=Path, default=None, metavar="FILE",
                       help="which agents share a host process and which site (router, "
                            "network namespace) each process is at (docs/deployment.md)")
    where.add_argument("--hosts", default=None, metavar="per-area|all|N",
                       help="agents on hosts: one per area (its agent and its generators'), "
                            "one for all agents, or N generator agents per host")


def deployment_of(args: argparse.Namespace, case):
    """The run's deployment from ``--deployment`` or ``--hosts`` (None: a process per agent)."""
    from eagc.deployment import DeploymentError, from_flag, load

    try:
        if getattr(args, "deployment", None) is not None:
            return load(args.deployment, case)
        if getattr(args, "hosts", None) is not None:
            return from_flag(args.hosts, case)
    except DeploymentError as exc:
        raise UsageError(str(exc)) from None
    return None


MIN_DURATION_S = 1.0  # the metrics need this much of a run (osc RMS: a 0.5 Hz band)
MAX_SPEED = 1000.0


def check_duration(duration: float | None) -> None:
    if duration is not None and not (math.isfinite(duration) and duration >= MIN_DURATION_S):
        raise UsageError(f"--duration must be at least {MIN_DURATION_S:g} s (got {duration}): "
                         "the metrics need that much of a run")


def check_run_arguments(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.speed) and 0 < args.speed <= MAX_SPEED):
        raise UsageError(f"--speed must be a positive number up to {MAX_SPEED:g} "
                         f"(got {args.speed})")
    check_duration(args.duration)
    from wire.profiling import problem

    if (why := problem()) is not None:
        raise UsageError(why)
    if args.run_id is not None:
        try:
            check_id("--run-id", args.run_id)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    check_connect(args.connect)
    wait = getattr(args, "wait_timeout", 30.0)
    if not (math.isfinite(wait) and 1.0 <= wait <= 3600.0):
        raise UsageError(f"--wait-timeout must be between 1 and 3600 s (got {wait})")
    nonce = getattr(args, "run_nonce", None)
    if nonce is not None and not re.fullmatch(f"[0-9a-fA-F]{{{2 * NONCE_BYTES}}}", nonce):
        raise UsageError(f"--run-nonce must be {2 * NONCE_BYTES} hex digits (got {nonce!r})")


def check_connect(endpoint: str | None) -> None:
    """A Zenoh endpoint like tcp/HOST:PORT (a UsageError naming it otherwise)."""
    if endpoint is None:
        return
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "udp", "quic", "tls") or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise UsageError(f"--connect must look like tcp/HOST:PORT (got {endpoint!r})")


def config_from_args(args: argparse.Namespace, solve_operating_point: bool = True,
                     by_launcher: bool = True):
    """The RunConfig of ``eagc run`` (a fresh run nonce) or, ``by_launcher=False``, of a
    process started by hand (``--run-nonce`` or the nonce derived from the run id)."""
    from dataclasses import replace

    from eagc.launcher import default_config
    from wire.runconf import derived_nonce

    rules, seed = impairment_args(args)
    conf = default_config(args.case, args.control, args.clock, args.speed, args.duration,
                          args.scenario, args.run_id, args.connect, solve_operating_point,
                          nonce=args.run_nonce or (None if by_launcher else
                                                   derived_nonce(args.run_id)))
    log = getattr(args, "latency_log", None)
    return replace(conf, impairments=rules, seed=seed, auth_key=auth_key_of(args),
                   wait_timeout_s=getattr(args, "wait_timeout", conf.wait_timeout_s),
                   latency_log=None if log is None else str(log.resolve()))


def auth_key_of(args: argparse.Namespace) -> str | None:
    """The run's HMAC key: from --auth-key-file, a new one with ``eagc run --auth``, or none."""
    from wire.auth import new_key

    path = getattr(args, "auth_key_file", None)
    if path is not None:
        try:
            text = path.read_text().strip()
            bytes.fromhex(text)
        except (OSError, ValueError):
            raise UsageError(f"--auth-key-file {path}: needs a hex key (e.g. from "
                             "'python -c \"import secrets; print(secrets.token_hex(32))\"')") from None
        if len(text) < 32:
            raise UsageError(f"--auth-key-file {path}: the key must have at least 16 bytes")
        return text
    return new_key() if getattr(args, "auth", False) else None


def main(args: argparse.Namespace) -> int:
    from eagc.child import Prestarted, start_order, stop_resource_tracker
    from eagc.launcher import stop_on_signals
    from topology import load_case
    from topology.load import announce_large_case
    from wire.runconf import new_run_id

    stop_on_signals()  # SIGTERM, SIGHUP: as Ctrl-C, from the start
    check_run_arguments(args)
    announce_large_case(args.case, "eagc run")
    case = load_case(args.case, args.scenario)  # a bad case stops here, before any process
    check_impair_keys(args, case)
    deployment = deployment_of(args, case)
    if deployment is not None and deployment.sites and args.connect:
        raise UsageError("--connect and a deployment with sites exclude each other (the "
                         "sites' routers are the run's)")
    args.run_id = args.run_id or new_run_id(case.name, args.control)
    name = args.run_id.rsplit("-", 1)[0]
    out = args.out or Path("runs") / f"{name}_{args.clock}"
    prepare_out_dir(out, args.overwrite, create=False)  # a run already there: stop here too
    if args.connect:  # an endpoint nobody answers on: said now, before any process starts
        from wire.transport import probe

        probe(args.connect)
    # the processes import their code while the power flow is solved and the router opens
    names = start_order([str(g) for g in case.gens.ids], [str(a) for a in case.areas.ids])
    if deployment is not None:  # hosts instead of their agents; none in another namespace
        names = [n for n in deployment.processes(names)
                 if not getattr(deployment.site(n), "namespace", None)]
    pre = Prestarted(names)
    if args.latency_log is not None:  # found unwritable now, not after the run
        from eagc.safefiles import check_output

        check_output(args.latency_log, args.overwrite, (), "--latency-log")
    try:
        conf = config_from_args(args)  # validates the rest before anything is written
        out = prepare_out_dir(out, args.overwrite)
        from eagc.launcher import launch
        from topology.delay_budget import degraded_of, warning_lines

        # the processes' lifetimes follow the scenario's and the command line's delays and
        # the declared budget (wire.process.run_case); a delay beyond them (a budget below
        # it, a distribution's tail) is warned here and listed in summary.json by the
        # recorder's summary, from the same function
        degraded = degraded_of(case, tuple(case.scenario.impairments) + tuple(conf.impairments),
                               float(conf.duration or case.scenario.duration_s))
        for line in warning_lines(degraded):
            print(f"eagc run: {line}", file=sys.stderr)
        return launch(conf, out, connect=args.connect, quiet=args.quiet, prestarted=pre,
                      deployment=deployment)
    finally:
        pre.release()
        stop_resource_tracker()
