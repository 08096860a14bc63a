"""What every process shell shares: entry wrapper, waiting for peers, numbered publishing."""

from __future__ import annotations

import gc
import itertools
import os
import queue
import resource
import signal
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, NoReturn

from wire.bundle import UNDECODABLE, BundleError
from wire.bundle import unpack as unpack_bundle
from wire.faults import NO_FAULTS, FaultPlan
from wire.impair import ImpairedInbox, fate_record, inbox_for, receive
from wire.mailbox import Mailbox, WaitTimeoutError
from wire.outputs import Numberer, Out, OutBatch
from wire.profiling import dump as dump_profile
from wire.profiling import profiled
from wire.protocol import Keys, decode_or_none, encode, encode_batch
from wire.runconf import RunConfig, impairment_setup
from wire.supervision import bound_stop, die_with_supervisor, ignore_stop_signals, supervised
from wire.transport import (
    HostSession,
    IdentityError,
    Node,
    Received,
    UnreachableError,
    alive_key,
)

PEER_WAIT_S = 60.0  # how long a process waits for the tokens of its peers
STOP_LOCK_WAIT_S = 2.0  # how long a stopping driver waits for a callback in progress


class PeerTimeoutError(RuntimeError):
    """Expected processes did not come alive in time."""


_stopping = False  # a stop signal was taken: the process is ending


def stop_signal(signum: int, frame: Any) -> None:
    """A stop signal (SIGTERM; SIGHUP by hand) taken as Ctrl-C, once. Another one while the
    process ends is ignored: it would cut its end short. A launcher's SIGKILL reaches each
    child as three SIGTERMs (wire.supervision), and the second, raised while the child
    lingered before closing its session, left the session open and the child alive for
    good (measured). A supervised child is ended by the kernel if its end takes longer
    than its launcher's grace (``bound_stop``)."""
    global _stopping
    if _stopping:
        if not _bounded:
            _bound()
        return
    _stopping = True
    _bound()
    raise KeyboardInterrupt


_bounded = False  # the kernel will end this process if its end outlasts the grace


def _bound() -> None:
    global _bounded
    _bounded = True
    bound_stop()


def begin_ending() -> None:
    """The process is writing its end (a recorder closing its file): a stop signal from now
    on is not raised, since it would cut that short, but still bounds the end in time
    (``bound_stop``). Call it first, before anything of the end is done: a signal taken
    before it raises where nothing has started, and the end is then done under the signal."""
    global _stopping
    _stopping = True


def freeze_heap() -> None:
    """Move everything allocated so far (modules, the case, the logic, the session) out of
    the cyclic collector's reach: it is never garbage, and a process that keeps it out of
    the collector's scans runs its ticks and its interpreter exit cheaper."""
    gc.freeze()


def run_process(name: str, fn: Callable[..., int] | str, *args: Any) -> NoReturn:
    """Entry of a run's process: SIGTERM behaves like SIGINT, errors are one line, the exit
    code is set, and the process ends at once when its work is done (``end_process``).

    ``fn`` may be named as "module:function" (imported here, so the launcher need not)."""
    code = 1
    try:
        try:
            signal.signal(signal.SIGTERM, stop_signal)
            if not supervised():  # a closed terminal: as Ctrl-C (under eagc run, the
                signal.signal(signal.SIGHUP, stop_signal)  # launcher's to take)
            die_with_supervisor()
            if isinstance(fn, str):
                import importlib

                module, _, attr = fn.partition(":")
                fn = getattr(importlib.import_module(module), attr)
            freeze_heap()
            code = profiled(fn)(*args)
            dump_profile(name)
            if os.environ.get("EAGC_CPU_REPORT"):
                ru = resource.getrusage(resource.RUSAGE_SELF)
                print(f"{name}: cpu user {ru.ru_utime:.2f} s sys {ru.ru_stime:.2f} s",
                      file=sys.stderr)
        except KeyboardInterrupt:
            code = 130
        except (WaitTimeoutError, PeerTimeoutError) as exc:
            print(f"{name}: {exc}", file=sys.stderr, flush=True)
            code = 1
        except (IdentityError, UnreachableError) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
            code = 2
        except OSError as exc:  # a full disk, a file gone: one line, not a traceback
            where = f" ({exc.filename})" if exc.filename else ""
            print(f"{name}: error: {exc.strerror or exc}{where}", file=sys.stderr, flush=True)
            code = 1
        except SystemExit as exc:  # as the interpreter reads it: None is 0
            code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
        except Exception:  # a bug: its traceback, as multiprocessing would print it
            print(f"Process {name}:", file=sys.stderr)
            traceback.print_exc()
            code = 1
    finally:
        end_process(code)


def end_process(code: int) -> NoReturn:
    """End this process now with ``code``, its output flushed, without the interpreter's
    shutdown: that waits for every thread still running, and a Zenoh handler's thread runs
    as long as its session is open (measured: a generator agent whose session a stop left
    open never ended, its main thread waiting for those threads); and Zenoh's teardown
    could run under threads still inside Zenoh calls. A stop signal now is ignored."""
    ignore_stop_signals()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or a reader gone
            pass
    os._exit(code)


class Peers:
    """The run's processes as this node's liveliness subscription sees them: who holds a
    token now (``alive``) and who got one again after losing it (``back``: a faulted
    process restarted). One subscription serves both waits."""

    def __init__(self, node: Node):
        self.q = node.watch_liveliness(f"eagc/{node.run_id}/alive/**")
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self.back: set[str] = set()

    def _wait(self, names: list[str], have: set[str], word: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not set(names) <= have:
            left = deadline - time.monotonic()
            if left <= 0:
                missing = set(names) - have
                never = sorted(missing - self.gone)  # exactly the ones that never came
                went = sorted(missing & self.gone)  # came, then stopped waiting themselves
                raise PeerTimeoutError(f"not {word} after {timeout_s:g} s: " + "; ".join(
                    x for x in (", ".join(never), f"{', '.join(went)} came and went"
                                if went else "") if x))
            try:
                who, up, _ = self.q.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if up:
                self.alive.add(who)
                if who in self.gone:
                    self.back.add(who)
            else:
                self.alive.discard(who)
                self.gone.add(who)
                self.back.discard(who)

    def wait_alive(self, names: list[str], timeout_s: float = PEER_WAIT_S) -> None:
        """Block until every process in ``names`` holds its liveliness token. A process
        declares its token after its subscriptions, and a session receives a peer's
        declarations in order: once the token is seen, what is put reaches that peer."""
        self._wait(names, self.alive, "alive", timeout_s)

    def wait_back(self, names: list[str], timeout_s: float = PEER_WAIT_S) -> None:
        """Block until every process in ``names`` has lost its token and holds it again."""
        self._wait(names, self.back, "back", timeout_s)


def wait_for_peers(node: Node, names: list[str], timeout_s: float = PEER_WAIT_S) -> None:
    """Block until every process in ``names`` holds its liveliness token (a hosted agent:
    as its host's one liveliness subscription sees them)."""
    if node.host is None:
        Peers(node).wait_alive(names, timeout_s)
        return
    never, went = node.host.wait_alive(names, timeout_s)
    if never or went:
        raise PeerTimeoutError(f"not alive after {timeout_s:g} s: " + "; ".join(
            x for x in (", ".join(never), f"{', '.join(went)} came and went" if went else "")
            if x))


def wait_for_receivers(node: Node, conf: RunConfig, receivers: list[str], plan: FaultPlan,
                       start: int = 0, timeout_s: float = PEER_WAIT_S) -> None:
    """Block until every process this one sends to at tick ``start`` holds its token: the
    ``receivers`` not down then (``plan``), and the recorder of a recorded run. A run's
    ``--wait-timeout`` longer than ``timeout_s`` is waited instead (a large case's plant
    takes its time to build before it declares its token)."""
    timeout_s = max(timeout_s, conf.wait_timeout_s)
    names = [p for p in receivers if not plan.down(p, start)]
    wait_for_peers(node, names + (["recorder"] if conf.recorded else []), timeout_s)


class AgentKilledError(Exception):
    """A hosted agent's scheduled fault: it ends as a killed process would (token gone, no
    end of stream), and its host carries on with the others (agents.host)."""


def die(node: Node | None = None) -> None:
    """A scheduled process fault: SIGKILL this process, as a crash would end it (no clean-up,
    no end of stream). Zenoh gets a moment first to put on the wire what was already sent.
    An agent hosted with others (``node`` on a host's session) ends alone: AgentKilledError."""
    if node is not None and node.host is not None:
        raise AgentKilledError(node.process)
    sys.stderr.flush()
    time.sleep(0.2)
    os.kill(os.getpid(), signal.SIGKILL)


class Outbox:
    """Numbers (per key) and publishes a process's messages; ends with its eos counts.

    A process restarted at tick r numbers from r (``Numberer``)."""

    def __init__(self, node: Node, conf: RunConfig, first: int = 0):
        self.node = node
        self.keys = Keys(conf.run_id)
        self.numbers = Numberer(node.process, first)

    def send(self, out: Out) -> bytes:
        """Publish one message; returns its payload."""
        return self.node.put(out.key, self.numbers.message(out))

    def send_all(self, outs: list[Out | OutBatch], bundle_of: dict[str, str]) -> None:
        """Publish messages, those on a key of ``bundle_of`` in one bundle per bundle key
        (wire.bundle), numbered as if each were sent alone; a batch (wire.outputs.OutBatch)
        is packed from its columns (wire.protocol.encode_batch), the same bytes."""
        bundles: dict[str, list[tuple[str, bytes]]] = {}
        for o in outs:
            if isinstance(o, OutBatch):
                payloads = zip(o.keys, numbered_payloads(o, itertools.repeat(self.numbers)),
                               strict=True)
            else:
                payloads = ((o.key, encode(self.numbers.message(o))),)
            for key, data in payloads:
                if (b := bundle_of.get(key)) is None:
                    self.node.put_bytes(key, data)
                else:
                    bundles.setdefault(b, []).append((key, data))
        for b, items in bundles.items():
            self.node.put_bundle(b, items)

    def end_of_stream(self, rejected: dict[str, int] | None = None,
                      conf: RunConfig | None = None) -> None:
        """Tell the recorder how many data messages this process published, per key, and how
        many received payloads it rejected, per reason. With ``conf`` of a recorded run
        (and a session of its own), then wait until the recorder has closed its file
        (``await_recording``)."""
        key = self.keys.eos(self.node.process)
        done = None
        if conf is not None and conf.recorded and self.node.host is None:
            done = watch_recording(self.node)
        self.node.put(key, self.numbers.end_of_stream(key, rejected))
        if done is not None:
            await_recording(done, conf)


def numbered_payloads(batch: OutBatch, numbers: Iterable[Numberer]) -> list[bytes]:
    """The payloads of a batch's messages, each numbered by its sender's Numberer (one a
    message, in order), packed from the batch's columns: the bytes ``encode`` makes."""
    seqs = [num.take(key) for num, key in zip(numbers, batch.keys, strict=False)]
    return encode_batch(batch.kind, batch.senders, seqs, batch.tick, batch.t, batch.ttl,
                        batch.fields, batch.columns)


def watch_recording(node: Node) -> queue.Queue:
    """A queue that gets the recorder's end of stream and its liveliness changes."""
    q: queue.Queue = queue.Queue()
    node.subscribe(Keys(node.run_id).eos("recorder"), q)
    node.watch_liveliness(alive_key(node.run_id, "recorder"), q)
    return q


def await_recording(watch: queue.Queue, conf: RunConfig) -> None:
    """Keep the session open until the recorder has closed its complete file (its end of
    stream arrives on ``watch``, ``watch_recording``) or is gone, at most twice the run's
    wait timeout. Closed at once, a session drops what it has not yet put on the wire: at
    the end of an ACTIVSg2000 run, with the recorder far behind, the plant's end of stream
    never reached it (measured), and the recording was incomplete."""
    deadline = time.monotonic() + 2 * conf.wait_timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            item = watch.get(timeout=left)
        except queue.Empty:
            return
        if isinstance(item, Received) or not item[1]:  # its eos, or its token gone
            return


class CallbackDriver:
    """Runs ``_advance`` under the mailbox lock after every delivery (in the Zenoh callback
    that delivered it) until it reports the end; the main thread only waits and raises
    what went wrong in a callback. ``others``: more mailboxes under the same lock that
    drive it too (agents.host_bank)."""

    def __init__(self, box: Mailbox, others: tuple[Mailbox, ...] = ()):
        self.box = box
        self.boxes = (box, *others)
        self.done = threading.Event()
        self.error: BaseException | None = None

    def _advance(self) -> bool:
        """Do what the messages there allow; True once the process is done."""
        raise NotImplementedError

    def _watchdog(self) -> None:
        """Called from the main thread while waiting (every 0.25 s)."""

    def advance(self) -> None:
        if self.done.is_set():
            return
        try:
            if self._advance():
                self.done.set()
        except BaseException as exc:  # handed to the main thread, which raises it
            self.error = exc
            self.done.set()

    def _on_filed(self, advance) -> None:
        for b in self.boxes:
            b.on_filed = advance

    def run(self) -> None:
        box = self.box
        with box.lock:
            self._on_filed(self.advance)
            self.advance()
        try:
            while not self.done.wait(0.25):
                self._watchdog()
        finally:
            # stopped (Ctrl-C, SIGTERM) or done: a callback in a tick now ends it, none starts
            # another. Only then the lock: the callbacks, taking it tick after tick, could
            # keep this thread from it for many ticks (a stopped plant ticked on for ~25,
            # whose messages the recorder, stopped after it, never got). Waited for a
            # while only: a callback blocked in a put to a peer that no longer reads holds
            # it until Zenoh gives up on the link (its lease, 10 s), and a process told to
            # stop must not wait that long; a callback that finishes later does nothing
            self.done.set()
            if box.lock.acquire(timeout=STOP_LOCK_WAIT_S):
                try:
                    self._on_filed(None)
                finally:
                    box.lock.release()
        if self.error is not None:
            raise self.error


class LockstepTicks(CallbackDriver):
    """A callback driver of lock-step ticks: ``k`` is the tick in progress, ``missing`` the
    (key, tick) messages it waits for and ``progress`` when it last advanced; waiting longer
    than the mailbox's ``timeout_s`` is an error naming the first message still missing."""

    def __init__(self, box: Mailbox, k: int, progress: float, others: tuple[Mailbox, ...] = ()):
        super().__init__(box, others)
        self.k = k
        self.missing: list[tuple[str, int]] = []
        self.progress = progress

    def _has(self, key: str, tick: int) -> bool:
        return self.box.has(key, tick)

    def _watchdog(self) -> None:
        box = self.box
        if time.monotonic() - self.progress > box.timeout_s:
            with box.lock:
                gone = [w for w in self.missing if not self._has(*w)]
            key, tick = gone[0] if gone else ("?", self.k)
            raise WaitTimeoutError(f"no message on {key} for tick {tick} within "
                                   f"{box.timeout_s:g} s")


class LockstepDriver(LockstepTicks):
    """Lock-step semantics run where the messages arrive: every delivery to the mailbox
    lets the logic compute as many ticks as its inputs allow, so a tick costs no hand-over
    to another thread. Ticks start..n_ticks, exactly the messages needed from live senders;
    at its scheduled fault tick the process kills itself. A tick that gets no input for
    ``timeout_s`` is an error."""

    def __init__(self, logic, box: Mailbox, outbox: Outbox, n_ticks: int,
                 inbox: ImpairedInbox | None = None, plan: FaultPlan | None = None,
                 start: int = 0):
        # the first tick may wait for the plant, which waits for every token first
        super().__init__(box, start, time.monotonic() + max(PEER_WAIT_S, box.timeout_s))
        self.logic, self.outbox, self.n_ticks = logic, outbox, n_ticks
        self.inbox, self.plan, self.start = inbox, plan or NO_FAULTS, start
        self.receiver = outbox.node.process
        self.inputs = logic.inputs()
        self.kill = self.plan.kill_tick(self.receiver)

    def _fate_key(self, key: str) -> str:
        return self.outbox.keys.fate(self.receiver, key)

    def _advance(self) -> bool:
        logic, box = self.logic, self.box
        while self.k <= self.n_ticks:
            k = self.k
            if k == self.kill:
                die(self.outbox.node)
            need = logic.needs(k)
            if need is not None:
                need = self.plan.live_needs(need, self.start)
                physical = box.pop_ready(need)
                if physical is None:
                    self.missing = need
                    return False
                box.now = k * logic.per.tick
                msgs, fates = receive(self.inbox, physical, self.inputs, k, self._fate_key)
                for out in (*fates, *logic.step(k, msgs)):
                    self.outbox.send(out)
            self.k += 1
            self.progress = time.monotonic()
        return True



def run_lockstep(logic, box: Mailbox, outbox: Outbox, n_ticks: int,
                 inbox: ImpairedInbox | None = None, plan: FaultPlan | None = None,
                 start: int = 0) -> None:
    """Drive a logic object through ticks start..n_ticks in lock-step (``LockstepDriver``)."""
    LockstepDriver(logic, box, outbox, n_ticks, inbox, plan, start).run()


class RealtimeDriver(CallbackDriver):
    """Real time, also run where the messages arrive: on each newer message on the trigger
    key the logic computes that tick (if it acts then) with the newest of its other inputs.
    Ends after the last tick or when the plant's end of stream arrives."""

    def __init__(self, logic, trigger: str, box: Mailbox, outbox: Outbox, n_ticks: int,
                 plant_eos: str, plan: FaultPlan, start: int):
        super().__init__(box)
        self.logic, self.trigger, self.outbox = logic, trigger, outbox
        self.n_ticks, self.plant_eos, self.plan, self.start = n_ticks, plant_eos, plan, start
        self.inputs = logic.inputs()
        self.k = start - 1
        box.by_tick = False  # only the newest of each input is read
        self.progress = time.monotonic()
        self.limit_s = silence_limit_s(logic.per, box)

    def _watchdog(self) -> None:
        if time.monotonic() - self.progress > self.limit_s:
            raise WaitTimeoutError(f"no message on {self.trigger} within {self.limit_s:g} s "
                                   "(its sender is gone)")

    def _advance(self) -> bool:
        box, logic = self.box, self.logic
        m = box.latest(self.trigger)
        if m is not None and m.tick > self.k:
            k = self.k = m.tick
            self.progress = time.monotonic()
            realtime_fault(self.plan, self.outbox.node.process, k, self.start,
                           self.outbox.node)
            if logic.needs(k) is not None:
                box.now = m.t
                msgs = {key: x for key in self.inputs if (x := box.latest(key))}
                msgs[self.trigger] = m
                send_fates(box, self.outbox, k)
                for o in logic.step(k, msgs):
                    self.outbox.send(o)
        return self.k >= self.n_ticks or box.latest(self.plant_eos) is not None


def silence_limit_s(per, box: Mailbox) -> float:
    """Real time: how long (wall s) a process waits without any new trigger before it gives
    up: the lock-step wait, plus three of its slowest layer's periods at the run's speed."""
    slowest = max(per.area, per.system, per.agc) * per.tick
    return box.timeout_s + 3 * slowest / box.speed


def send_fates(box: Mailbox, outbox: Outbox, k: int) -> None:
    """Real time: record the fates the mailbox's impairment layer gave (at tick k)."""
    receiver = outbox.node.process
    for key, msg, fate in box.take_fates():
        outbox.send(fate_record(outbox.keys.fate(receiver, key), k, msg, fate))


def rejected_counts(box: Mailbox, inbox: ImpairedInbox | None) -> dict[str, int]:
    """What a process rejected, by reason: in its mailbox and in its impairment layer."""
    return dict(box.rejected + (inbox.rejected if inbox is not None else Counter()))


class BundleFiler:
    """Files the messages of bundles (wire.bundle) that are on one of ``keys`` into a
    mailbox, each as if it had arrived alone; a payload that is no bundle is rejected
    and counted."""

    def __init__(self, box: Mailbox, keys: list[str]):
        self.box, self.keys = box, frozenset(keys)

    def put(self, item: Received) -> None:
        try:
            inner = unpack_bundle(item.payload)
        except BundleError:
            with self.box.lock:
                self.box.rejected[UNDECODABLE] += 1
            return
        mine = [Received(k, d, item.sent_ns, item.recv_ns, a) for k, d, a in inner
                if k in self.keys]
        if mine:
            self.box.put_many(mine)


def agent_mailbox(node: Node, inputs: list[str], conf: RunConfig,
                  lock: threading.Condition | None = None) -> Mailbox:
    """An agent's mailbox: its inputs and the plant's end of stream, and the last payload of
    each input served to a restarting peer (``serve_latest``); ``lock`` as
    ``subscribe_inputs``."""
    box = subscribe_inputs(node, [*inputs, Keys(node.run_id).eos("plant")],
                           conf.wait_timeout_s, lock)
    for key in inputs:
        node.serve_latest(key, box.latest_payload)
    return box


def subscribe_inputs(node: Node, keys: list[str], timeout_s: float,
                     lock: threading.Condition | None = None) -> Mailbox:
    """A process's mailbox, filled straight from the subscriber callbacks of all its inputs
    (authenticating if the run is); ``lock``: one it shares with other mailboxes."""
    box = Mailbox(None, timeout_s, node.auth_key, node.nonce, lock)
    for key in keys:
        node.subscribe(key, box)  # type: ignore[arg-type]
    return box


@dataclass(frozen=True)
class Hosting:
    """What a hosted agent gets from its host instead of loading the case (agents.host):
    the host's session, the run's fault plan and impairment rules (with their seed)."""

    session: HostSession
    plan: FaultPlan
    rules: tuple
    seed: int


def serve(conf: RunConfig, process: str, build, realtime, watch=None,
          resume: int | None = None, hosting: Hosting | None = None) -> int:
    """The shell of an agent or coordinator process around its logic.

    ``build(keys) -> (logic, n_ticks)``; ``realtime(logic, box, out, n_ticks, plant_eos, conf,
    plan, start)`` is the real-time loop; ``watch(node, logic)`` may start a watcher before the
    token is declared and return an event set when the loop is done. Lock-step runs
    ``run_lockstep``. ``resume``: the tick a restarted process starts at; it first asks its
    upper neighbour for the last message it published on ``logic.resync_key``.
    ``hosting``: the agent runs in a host process with others (on its session, with the
    plan and rules it was given; a scheduled fault raises AgentKilledError).
    Every process answers queries for the last payload it received on each of its inputs.
    Before its first message it waits for the tokens of the processes it sends to
    (``logic.receivers()``, and the recorder of a recorded run): what arrives meanwhile is
    filed, and taken when the loop starts.
    """
    start = resume or 0
    with Node(conf.endpoint, conf.run_id, process, auth_key=conf.auth_key,
              express=conf.clock == "realtime", nonce=conf.run_nonce,
              host=None if hosting is None else hosting.session) as node:
        out = Outbox(node, conf, start)
        logic, n_ticks = build(out.keys)
        plant_eos = out.keys.eos("plant")
        box = agent_mailbox(node, logic.inputs(), conf)
        box.since_tick = start
        plan = plan_of(conf) if hosting is None else hosting.plan
        if resume is not None:
            logic.resume(_fetch_message(node, logic, plan, start))
        done = watch(node, logic) if watch else None
        inbox = (inbox_of(conf, process, logic.per.tick) if hosting is None else
                 inbox_for(hosting.rules, hosting.seed, process, logic.per.tick))
        # a restarted process waits a moment for its killed life's token to vanish
        node.announce(patience_s=5.0 if resume is not None else 0.0)
        wait_for_receivers(node, conf, logic.receivers(), plan, start)
        freeze_heap()
        if conf.clock == "lockstep":
            run_lockstep(logic, box, out, n_ticks, inbox, plan, start)
        else:
            box.impair, box.speed = inbox, conf.speed
            realtime(logic, box, out, n_ticks, plant_eos, conf, plan, start)
        if done is not None:
            done.set()
        out.end_of_stream(rejected_counts(box, inbox), conf)
    return 0


def _fetch_message(node: Node, logic, plan: FaultPlan, start: int):
    """The last message the restarted ``logic`` published on its resync key, as its upper
    neighbour holds it (decoded); None if the neighbour holds none or is down at ``start``
    (as eagc.inprocess rules it)."""
    key, holder = getattr(logic, "resync_key", None), getattr(logic, "resync_from", None)
    if key is None or holder is None or plan.down(holder, start):
        return None
    return decode_or_none(node.fetch(key))


def realtime_fault(plan: FaultPlan, process: str, k: int, start: int,
                   node: Node | None = None) -> None:
    """Real time: die once the process's clock reaches its scheduled fault tick."""
    kill = plan.kill_tick(process)
    if kill is not None and start <= kill <= k:
        die(node)


def run_case(conf: RunConfig):
    """The case every process of the run works with: its control mode, and message
    lifetimes that cover the scenario's and the command line's delays (the same rule
    as ``eagc simulate``: topology.delay_budget.with_delay_rules)."""
    from topology import load_case
    from topology.delay_budget import with_delay_rules

    case = load_case(conf.case, conf.scenario, control=conf.control)
    rules, _ = impairment_setup(conf, case.scenario.impairments, case.scenario.impairment_seed)
    return with_delay_rules(case, rules)


def plan_of(conf: RunConfig) -> FaultPlan:
    """The process faults of the run's scenario, in ticks."""
    from topology import load_case

    case = load_case(conf.case, conf.scenario)
    return FaultPlan.for_case(case)


def inbox_of(conf: RunConfig, receiver: str, tick: float) -> ImpairedInbox | None:
    """The impairment layer of a process, from the run's scenario and command line."""
    from topology import load_case

    sc = load_case(conf.case, conf.scenario).scenario
    rules, seed = impairment_setup(conf, sc.impairments, sc.impairment_seed)
    return inbox_for(rules, seed, receiver, tick)
