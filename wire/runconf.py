"""What every process of a run is started with (plain values: picklable for ``spawn``)."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

CLOCKS = ("lockstep", "realtime")


def new_run_id(case: str, control: str) -> str:
    """A fresh run id "<case>-<control>-<6 hex>" (its part before the last '-' names the
    run's default output directory)."""
    return f"{case}-{control}-{secrets.token_hex(3)}"


@dataclass(frozen=True)
class RunConfig:
    case: str  # shipped case name or path; every process loads it itself
    control: str  # primary | agc | eagc
    run_id: str
    endpoint: str  # Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447
    clock: str = "lockstep"
    speed: float = 1.0  # real-time pacing factor (2 = twice as fast as the wall clock)
    duration: float | None = None  # simulated seconds (default: the scenario's)
    scenario: str | None = None
    wait_timeout_s: float = 30.0  # lock-step: longest wait for a due message
    # the operating point from the launcher's power flow (P_m^ref per generator, scheduled
    # export per area, pu); a process started without it solves the power flow itself
    p_ref: tuple[float, ...] | None = None
    tie_schedule: tuple[float, ...] | None = None
    # impairment rules added on the command line (after the scenario's) and the seed
    # (None: the scenario's impairment_seed)
    impairments: tuple = ()
    seed: int | None = None
    auth_key: str | None = None  # HMAC-SHA256 key (hex) of an authenticated run
    latency_log: str | None = None  # real time: the plant writes its u latencies here (JSON)
    recorded: bool = True  # a recorder records the run: every process waits for its token
    # run nonce (hex) at the head of every sample's attachment: ``eagc run`` draws a fresh
    # one; processes started by hand share ``--run-nonce`` or the one derived from the id
    nonce: str | None = None
    record_flush_s: float = 0.5  # the recorder writes out what it holds this often (s)
    # agents on hosts: (agent process name, its host's bare name); the plant sends their
    # inputs to each host in one bundle per tick (wire.bundle)
    hosted: tuple[tuple[str, str], ...] = ()

    @property
    def run_nonce(self) -> str:
        return self.nonce or derived_nonce(self.run_id)


NONCE_BYTES = 8


def new_nonce() -> str:
    """A fresh run nonce (hex)."""
    return secrets.token_hex(NONCE_BYTES)


def derived_nonce(run_id: str) -> str:
    """The run nonce of processes started by hand without ``--run-nonce`` (hex): the same
    for every process of the run id, and never what a replay sends (no nonce at all)."""
    return hashlib.sha256(b"eagc run nonce\0" + run_id.encode()).hexdigest()[:2 * NONCE_BYTES]


def process_names(gen_ids: list, area_ids: list) -> list[str]:
    """Names of the processes of a run (also their liveliness-token suffixes)."""
    return (["plant"] + [f"gen/{g}" for g in gen_ids] + [f"area/{a}" for a in area_ids]
            + ["coordinator"])


def impairment_setup(conf: RunConfig, scenario_rules: tuple, scenario_seed: int) -> tuple:
    """(rules, seed) in force for a run: the scenario's rules, then the command line's."""
    return tuple(scenario_rules) + tuple(conf.impairments), (
        scenario_seed if conf.seed is None else conf.seed)
