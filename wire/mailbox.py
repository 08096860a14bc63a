"""A process's inbox: received samples decoded and filed by key and tick.

Lock-step processes ``take`` exactly the message of a given key and tick (waiting for it);
real-time processes read the ``latest`` one. Payloads that fail validation are dropped
and counted by reason; they never reach the control law. Once the shell sets ``now`` (its
simulated time), a message stamped outside +-ttl of it is rejected too. In real time an
impairment layer may hold a message back for its delay (wall clock, scaled by the speed)
or drop it; the fates are kept for the shell to record.
"""

from __future__ import annotations

import heapq
import itertools
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable

from wire.auth import check
from wire.impair import Fate, ImpairedInbox
from wire.protocol import (
    OUTSIDE_WINDOW,
    Message,
    MessageError,
    decode,
    expected_sender,
    outside_window,
)
from wire.transport import Received

NOT_THIS_RUN = "not this run (nonce)"  # the rejection reason of a foreign run's sample


class WaitTimeoutError(RuntimeError):
    """A message a lock-step process needs did not arrive in time."""


class Mailbox:
    """Filed messages of one process. Zenoh callbacks deliver with ``put`` (any thread);
    the shell reads under the same lock. ``on_filed`` (optional) is called, under the lock,
    after every delivery: a reactive shell computes its next tick right there, in the
    callback, instead of waking its main thread."""

    def __init__(self, q: queue.Queue | None = None, timeout_s: float = 30.0,
                 auth_key: str | None = None, nonce: bytes | None = None,
                 lock: threading.Condition | None = None):
        self.q = q  # optional: samples queued elsewhere, filed on drain/pump (tests)
        self.auth_key = auth_key  # with a key, unsigned and forged payloads are rejected
        self.nonce = nonce  # with one, a sample whose attachment does not start with it is
        # not of this run (another run's, a replay): rejected before it is decoded
        self.timeout_s = timeout_s
        self._box: dict[tuple[str, int], Message] = {}
        self._latest: dict[str, Message] = {}
        self.rejected: Counter[str] = Counter()
        self.received = 0
        self._last_seq: dict[str, int] = {}
        self._latest_raw: dict[str, bytes] = {}  # last valid payload per key (for resync)
        self.now: float | None = None  # the shell's simulated time, s (None: not checked)
        self.since_tick = 0  # a restarted process ignores what was sent before its restart
        # real-time impairments: fates drawn on arrival, delivery held back for the delay
        self.impair: ImpairedInbox | None = None
        self.speed = 1.0
        self.clock: Callable[[], float] = time.monotonic
        self._held: list[tuple[float, int, str, Message]] = []
        self._order = itertools.count()
        self.fates: list[tuple[str, Message, Fate]] = []
        self.arrivals: list[tuple[str, int, int]] | None = None  # (key, tick, receive ns)
        self.by_tick = True  # file by (key, tick) too; a process reading only ``latest`` needs not
        # one lock may serve several mailboxes (agents.host_bank: one law for many agents)
        self.lock = lock if lock is not None else threading.Condition(threading.RLock())
        self._want: list[tuple[str, int]] | None = None  # what take_all waits for
        self.on_filed: Callable[[], None] | None = None

    def put(self, item: Received) -> None:
        """File one received sample (called by the Zenoh subscriber callbacks)."""
        with self.lock:
            self._file(item)
            if self._held:
                self._release()
            self._after_filing()

    def put_many(self, items: list[Received]) -> None:
        """File several samples (a bundle's), then act on them once."""
        with self.lock:
            for item in items:
                self._file(item)
            if self._held:
                self._release()
            self._after_filing()

    def _after_filing(self) -> None:
        if self.on_filed is not None:
            self.on_filed()
        want = self._want
        if want is None or all(w in self._box for w in want):
            self.lock.notify_all()  # one wake-up when everything waited for is there

    def _pull(self) -> None:
        """File what is queued in ``q`` (when a queue feeds this mailbox)."""
        if self.q is None:
            return
        while True:
            try:
                item = self.q.get_nowait()
            except queue.Empty:
                return
            self._file(item)

    def pump(self, block: bool = True, timeout: float | None = None) -> bool:
        """Wait (if ``block``, up to ``timeout``) until something new has been delivered;
        False if nothing came."""
        with self.lock:
            seen = self.received
            self._pull()
            self._release()
            if self.received != seen or not block:
                return self.received != seen
            if self._held:  # wake up when the next held-back message is due
                wait = max(0.0, self._held[0][0] - self.clock())
                timeout = wait if timeout is None else min(timeout, wait)
            self.lock.wait(timeout)
            self._pull()
            self._release()
            return self.received != seen

    def drain(self) -> None:
        """Deliver what has arrived or is due now, without waiting."""
        with self.lock:
            self._pull()
            self._release()

    def _release(self) -> None:
        """Deliver the held-back messages whose delay has passed."""
        now = self.clock()
        while self._held and self._held[0][0] <= now:
            _, _, key, msg = heapq.heappop(self._held)
            self._deliver(key, msg)

    def _file(self, item: Received) -> None:
        att = item.attachment
        nonce = self.nonce
        if nonce is not None and (att is None or not att.startswith(nonce)):
            self.rejected[NOT_THIS_RUN] += 1  # a byte-prefix compare: cheap on the hot path
            return
        if self.auth_key is not None:
            bad = check(self.auth_key, item.key, item.payload,
                        att[len(nonce):] if nonce is not None and att else att)
            if bad is not None:
                self.rejected[bad] += 1
                return
        try:
            msg = decode(item.payload)
        except MessageError as exc:
            self.rejected[exc.rule] += 1
            return
        allowed = expected_sender(item.key)
        if allowed is not None and msg.sender != allowed:
            self.rejected["sender not allowed on key"] += 1
            return
        if msg.tick < self.since_tick and msg.kind != "eos":
            return  # sent before this process (re)started: not meant for it, not hostile
        last = self._last_seq.get(item.key)
        if last is not None and msg.seq <= last:
            self.rejected["replayed sequence number"] += 1
            return
        self._last_seq[item.key] = msg.seq
        self._latest_raw[item.key] = item.payload
        if self.arrivals is not None:
            self.arrivals.append((item.key, msg.tick, item.recv_ns))
        if self.impair is None:
            self._deliver(item.key, msg)
            return
        fate = self.impair.draw(item.key, msg)
        if fate.impaired:
            self.fates.append((item.key, msg, fate))
        if not fate.dropped:
            due = self.clock() + fate.delay_s / self.speed
            heapq.heappush(self._held, (due, next(self._order), item.key, msg))
            self._release()

    def _deliver(self, key: str, msg: Message) -> None:
        if self.now is not None and msg.kind != "eos" and outside_window(msg, self.now):
            self.rejected[OUTSIDE_WINDOW] += 1
            return
        self.received += 1  # deliveries so far (pump waits for this to change)
        if self.by_tick:
            self._box[(key, msg.tick)] = msg
        old = self._latest.get(key)
        if old is None or msg.tick >= old.tick:
            self._latest[key] = msg

    def latest_payload(self, key: str) -> bytes | None:
        """The last valid payload received on ``key`` (what a restarting peer asks for)."""
        return self._latest_raw.get(key)

    def take_fates(self) -> list[tuple[str, Message, Fate]]:
        if not self.fates:  # the common case, without the lock (fates are only ever added)
            return []
        with self.lock:
            out, self.fates = self.fates, []
        return out

    def _wait_all(self, need: list[tuple[str, int]], timeout_s: float, slice_s: float
                  ) -> list[tuple[str, int]]:
        """Wait (holding the lock) up to ``timeout_s`` until every (key, tick) of ``need`` is
        there; the callbacks wake this thread once, when the set is complete. Returns what is
        still missing (empty: all there)."""
        deadline = time.monotonic() + timeout_s
        self._pull()
        while missing := [w for w in need if w not in self._box]:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._want = need
            self.lock.wait(min(left, slice_s))
            self._pull()
        self._want = None
        return missing

    def take_all(self, need: list[tuple[str, int]]) -> dict[str, Message]:
        """The messages of every (key, tick) in ``need``, waiting until all are there
        (lock-step)."""
        with self.lock:
            if missing := self._wait_all(need, self.timeout_s, 0.5):
                key, tick = missing[0]
                raise WaitTimeoutError(f"no message on {key} for tick {tick} within "
                                       f"{self.timeout_s:g} s")
            return {key: self._box.pop((key, tick)) for key, tick in need}

    def wait_for(self, need: list[tuple[str, int]], timeout_s: float) -> bool:
        """Real time: wait up to ``timeout_s`` until every (key, tick) of ``need`` is there
        (nothing is removed); False if the time ran out first."""
        with self.lock:
            return not self._wait_all(need, timeout_s, timeout_s)

    def take(self, key: str, tick: int) -> Message:
        """The message on ``key`` for ``tick``, waiting for it (lock-step)."""
        return self.take_all([(key, tick)])[key]

    def pop_ready(self, need: list[tuple[str, int]]) -> dict[str, Message] | None:
        """All of ``need`` if every one is there (removed from the box), else None."""
        with self.lock:
            if any(w not in self._box for w in need):
                return None
            return {key: self._box.pop((key, tick)) for key, tick in need}

    def has(self, key: str, tick: int) -> bool:
        return (key, tick) in self._box

    def latest(self, key: str) -> Message | None:
        """The newest message received on ``key`` (real time), or None."""
        return self._latest.get(key)

    def forget_before(self, tick: int) -> None:
        """Drop filed messages older than ``tick`` (real time keeps only what is current)."""
        with self.lock:
            for k in [k for k in self._box if k[1] < tick]:
                del self._box[k]
