"""What every process shell shares: entry wrapper, waiting for peers, numbered publishing."""

from __future__ import annotations

import os
import queue
import resource
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

from wire.impair import ImpairedInbox, inbox_for, receive
from wire.mailbox import Mailbox, WaitTimeoutError
from wire.outputs import Numberer, Out
from wire.protocol import Keys
from wire.runconf import RunConfig, impairment_setup
from wire.transport import Node


class PeerTimeoutError(RuntimeError):
    """Expected processes did not come alive in time."""


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_process(name: str, fn: Callable[..., int], *args: Any) -> None:
    """Entry of a spawned process: SIGTERM behaves like SIGINT, errors are one line, exit code set."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        code = fn(*args)
        if os.environ.get("EAGC_CPU_REPORT"):
            ru = resource.getrusage(resource.RUSAGE_SELF)
            print(f"{name}: cpu user {ru.ru_utime:.2f} s sys {ru.ru_stime:.2f} s", file=sys.stderr)
    except KeyboardInterrupt:
        code = 130
    except (WaitTimeoutError, PeerTimeoutError) as exc:
        print(f"{name}: {exc}", file=sys.stderr, flush=True)
        code = 1
    sys.exit(code)


def wait_for_peers(node: Node, names: list[str], timeout_s: float = 60.0) -> None:
    """Block until every process in ``names`` holds its liveliness token."""
    q = node.watch_liveliness(f"eagc/{node.run_id}/alive/**")
    alive: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while not set(names) <= alive:
        left = deadline - time.monotonic()
        if left <= 0:
            missing = sorted(set(names) - alive)
            raise PeerTimeoutError(f"not alive after {timeout_s:g} s: {', '.join(missing)}")
        try:
            who, up, _ = q.get(timeout=min(left, 0.5))
        except queue.Empty:
            continue
        (alive.add if up else alive.discard)(who)
    time.sleep(0.1)  # let the peers' subscriptions settle on every route


class Outbox:
    """Numbers (per key) and publishes a process's messages; ends with its eos counts."""

    def __init__(self, node: Node, conf: RunConfig):
        self.node = node
        self.keys = Keys(conf.run_id)
        self.numbers = Numberer(node.process)

    def send(self, out: Out) -> None:
        self.node.put(out.key, self.numbers.message(out))

    def end_of_stream(self, rejected: dict[str, int] | None = None) -> None:
        """Tell the recorder how many data messages this process published, per key, and how
        many received payloads it rejected, per reason."""
        key = self.keys.eos(self.node.process)
        self.node.put(key, self.numbers.end_of_stream(key, rejected))


def run_lockstep(logic, box: Mailbox, outbox: Outbox, n_ticks: int,
                 inbox: ImpairedInbox | None = None) -> None:
    """Drive a logic object through ticks 0..n_ticks: take exactly the messages it needs (they
    all arrive), let the impairment layer decide which are usable, step, publish."""
    receiver = outbox.node.process
    for k in range(n_ticks + 1):
        need = logic.needs(k)
        if need is None:
            continue
        physical = {key: box.take(key, tick) for key, tick in need}
        msgs, fates = receive(inbox, physical, logic.inputs(), k,
                              lambda key: outbox.keys.fate(receiver, key))
        for out in (*fates, *logic.step(k, msgs)):
            outbox.send(out)


def subscribe_inputs(node: Node, keys: list[str], timeout_s: float) -> Mailbox:
    """One queue for all of a process's inputs, and its mailbox (authenticating if the run is)."""
    q: queue.Queue = queue.Queue()
    for key in keys:
        node.subscribe(key, q)
    return Mailbox(q, timeout_s, node.auth_key)


def serve(conf: RunConfig, process: str, build, realtime, watch=None) -> int:
    """The shell of an agent or coordinator process around its logic.

    ``build(keys) -> (logic, n_ticks)``; ``realtime(logic, box, out, n_ticks, plant_eos, conf)``
    is the real-time loop; ``watch(node, logic)`` may start a watcher before the token is declared
    and return an event set when the loop is done. Lock-step runs ``run_lockstep``.
    """
    with Node(conf.endpoint, conf.run_id, process, auth_key=conf.auth_key) as node:
        out = Outbox(node, conf)
        logic, n_ticks = build(out.keys)
        plant_eos = out.keys.eos("plant")
        box = subscribe_inputs(node, [*logic.inputs(), plant_eos], conf.wait_timeout_s)
        done = watch(node, logic) if watch else None
        node.announce()
        if conf.clock == "lockstep":
            run_lockstep(logic, box, out, n_ticks, inbox_of(conf, process, logic.per.tick))
        else:
            realtime(logic, box, out, n_ticks, plant_eos, conf)
        if done is not None:
            done.set()
        out.end_of_stream(dict(box.rejected))
    return 0


def inbox_of(conf: RunConfig, receiver: str, tick: float) -> ImpairedInbox | None:
    """The impairment layer of a process, from the run's scenario and command line."""
    from topology import load_case

    sc = load_case(conf.case, conf.scenario).scenario
    rules, seed = impairment_setup(conf, sc.impairments, sc.impairment_seed)
    return inbox_for(rules, seed, receiver, tick)
