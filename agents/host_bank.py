"""The generator agents of an agent host as one bank (agents.bank), in lock-step.

A host runs its generator agents so when none of them differs from another in its life or
its inbox, as ``eagc simulate`` runs its bank (eagc.inprocess): lock-step, no fault of any
of them, no impairment rule (``bankable``). Each agent keeps what makes it
an agent: a ``Node`` of its own on the host's session (its key expressions, liveliness
token and recording identity), a mailbox of its own (its sequence-number, nonce, signature
and time-window checks, the payloads it rejects and reports in its end of stream, the
inputs it serves a restarting peer) and its own numbering. Only the law runs once for all
of them, over arrays, and their messages are packed from its columns
(``wire.process.numbered_payloads``): a host's recording is the one of a GenLogic per agent,
byte for byte (tests/test_hosts.py).
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass

import numpy as np

from agents.bank import GeneratorBank
from wire.faults import FaultPlan
from wire.mailbox import Mailbox
from wire.outputs import OutBatch
from wire.process import (
    PEER_WAIT_S,
    Hosting,
    LockstepTicks,
    Outbox,
    agent_mailbox,
    freeze_heap,
    numbered_payloads,
    rejected_counts,
    wait_for_receivers,
)
from wire.runconf import RunConfig
from wire.transport import Node


@dataclass(frozen=True)
class HostedBank:
    """The generator agents a host runs as one bank: their process names, the bank at rest
    (pickled, built by the launcher) and the run's last tick."""

    names: tuple[str, ...]  # 'gen/G1', ... in the bank's row order
    logic: bytes
    n_ticks: int

    @property
    def name(self) -> str:
        """How the host names the bank when it fails: its agents (the first and the last
        of many)."""
        n = self.names
        return ", ".join(n) if len(n) <= 4 else f"{n[0]} ... {n[-1]} ({len(n)} generator agents)"


def bankable(conf: RunConfig, plan: FaultPlan, rules, names: list[str]) -> list[str]:
    """The generator agents of ``names`` a host may run as one bank: all of them without a
    fault, in a lock-step run without impairment rules (else none)."""
    if conf.clock != "lockstep" or rules:
        return []
    return [n for n in names if n.startswith("gen/") and plan.kill_tick(n) is None]


class _BankTicks(LockstepTicks):
    """Lock-step ticks of a bank, run where the messages arrive (as ``LockstepDriver``):
    tick k once every agent's meas(k), and its area's command when one is due, are in its
    mailbox."""

    def __init__(self, bank: GeneratorBank, boxes: list[Mailbox], outboxes: list[Outbox],
                 n_ticks: int, plan: FaultPlan):
        # the first tick may wait for the plant, which waits for every token first
        super().__init__(boxes[0], 0, time.monotonic() + max(PEER_WAIT_S, boxes[0].timeout_s),
                         tuple(boxes[1:]))
        self.bank, self.outboxes, self.n_ticks, self.plan = bank, outboxes, n_ticks, plan
        self.box_of = {key: b for b, keys in zip(boxes, zip(bank.meas_keys, bank.cmd_keys,
                                                            strict=True), strict=True)
                       for key in keys}
        self.nodes = [o.node for o in outboxes]
        self.numbers = [o.numbers for o in outboxes]
        self._need: tuple[int, list[tuple[str, int]]] = (-1, [])  # tick k's inputs

    def _needs(self, k: int) -> list[tuple[str, int]]:
        """What tick k waits for (built once a tick: every delivery asks)."""
        if self._need[0] != k:
            bank = self.bank
            due = bank.per.command_due(k, bank.control)
            need = [(key, k) for key in bank.meas_keys]
            if due is not None:
                need += self.plan.live_needs([(key, due) for key in bank.cmd_keys])
            self._need = (k, need)
        return self._need[1]

    def _has(self, key: str, tick: int) -> bool:
        return self.box_of[key].has(key, tick)

    def _advance(self) -> bool:
        bank, per = self.bank, self.bank.per
        while self.k <= self.n_ticks:
            k = self.k
            need = self._needs(k)
            if not all(self.box_of[key].has(key, t) for key, t in need):
                self.missing = need
                return False
            now = k * per.tick
            for b in self.boxes:
                b.now = now
            meas = [self.box_of[key].pop_ready([(key, k)])[key] for key in bank.meas_keys]
            due = per.command_due(k, bank.control)
            if due is not None:
                bank.take_commands([
                    (self.box_of[key].pop_ready([(key, due)]) or {}).get(key)
                    for key in bank.cmd_keys])
            p_e = np.array([m.val["p_e"] for m in meas])
            for batch in bank.step(k, p_e):
                self._publish(batch)
            self.k += 1
            self.progress = time.monotonic()
        return True

    def _publish(self, batch: OutBatch) -> None:
        """Each message of the batch from its own agent, numbered by it."""
        payloads = numbered_payloads(batch, self.numbers)
        for node, key, data in zip(self.nodes, batch.keys, payloads, strict=True):
            node.put_bytes(key, data)


def serve_bank(conf: RunConfig, bank: GeneratorBank, n_ticks: int, hosting: Hosting) -> int:
    """The shell of a host's bank of generator agents (see the module): a node, mailbox
    and outbox per agent, under one lock; ticks 0..n_ticks; then each agent's end of
    stream."""
    lock = threading.Condition(threading.RLock())
    with contextlib.ExitStack() as stack:
        nodes = [stack.enter_context(Node(conf.endpoint, conf.run_id, name,
                                          auth_key=conf.auth_key, express=False,
                                          nonce=conf.run_nonce, host=hosting.session))
                 for name in bank.names]
        outboxes = [Outbox(node, conf) for node in nodes]
        boxes = [agent_mailbox(node, [meas, cmd], conf, lock) for node, meas, cmd in
                 zip(nodes, bank.meas_keys, bank.cmd_keys, strict=True)]
        for node in nodes:
            node.announce()
        receivers = sorted({"plant", *(f"area/{a}" for a in bank.areas)})
        wait_for_receivers(nodes[0], conf, receivers, hosting.plan)
        freeze_heap()
        _BankTicks(bank, boxes, outboxes, n_ticks, hosting.plan).run()
        for out, box in zip(outboxes, boxes, strict=True):
            out.end_of_stream(rejected_counts(box, None), conf)
    return 0
