"""A process's inbox: received samples decoded and filed by key and tick.

Lock-step processes ``take`` exactly the message of a given key and tick (waiting for it);
real-time processes read the ``latest`` one. Payloads that fail validation are dropped
and counted by reason; they never reach the control law.
"""

from __future__ import annotations

import queue
import time
from collections import Counter

from wire.auth import check
from wire.protocol import Message, MessageError, decode, expected_sender
from wire.transport import Received


class WaitTimeoutError(RuntimeError):
    """A message a lock-step process needs did not arrive in time."""


class Mailbox:
    def __init__(self, q: queue.Queue, timeout_s: float = 30.0, auth_key: str | None = None):
        self.q = q
        self.auth_key = auth_key  # with a key, unsigned and forged payloads are rejected
        self.timeout_s = timeout_s
        self._box: dict[tuple[str, int], Message] = {}
        self._latest: dict[str, Message] = {}
        self.rejected: Counter[str] = Counter()
        self.received = 0
        self._last_seq: dict[str, int] = {}

    def pump(self, block: bool = True, timeout: float | None = None) -> bool:
        """File one queued sample (waiting up to ``timeout`` if ``block``); False if none came."""
        try:
            item: Received = self.q.get(block=block, timeout=timeout)
        except queue.Empty:
            return False
        self._file(item)
        return True

    def drain(self) -> None:
        """File everything queued now, without waiting."""
        while self.pump(block=False):
            pass

    def _file(self, item: Received) -> None:
        if self.auth_key is not None:
            bad = check(self.auth_key, item.key, item.payload, item.attachment)
            if bad is not None:
                self.rejected[bad] += 1
                return
        try:
            msg = decode(item.payload)
        except MessageError as exc:
            self.rejected[_reason(str(exc))] += 1
            return
        allowed = expected_sender(item.key)
        if allowed is not None and msg.sender != allowed:
            self.rejected["sender not allowed on key"] += 1
            return
        last = self._last_seq.get(item.key)
        if last is not None and msg.seq <= last:
            self.rejected["replayed sequence number"] += 1
            return
        self._last_seq[item.key] = msg.seq
        self.received += 1
        self._box[(item.key, msg.tick)] = msg
        old = self._latest.get(item.key)
        if old is None or msg.tick >= old.tick:
            self._latest[item.key] = msg

    def take(self, key: str, tick: int) -> Message:
        """The message on ``key`` for ``tick``, waiting for it (lock-step)."""
        deadline = time.monotonic() + self.timeout_s
        while (key, tick) not in self._box:
            left = deadline - time.monotonic()
            if left <= 0:
                raise WaitTimeoutError(f"no message on {key} for tick {tick} within {self.timeout_s:g} s")
            self.pump(timeout=min(left, 0.5))
        return self._box.pop((key, tick))

    def has(self, key: str, tick: int) -> bool:
        return (key, tick) in self._box

    def latest(self, key: str) -> Message | None:
        """The newest message received on ``key`` (real time), or None."""
        return self._latest.get(key)

    def forget_before(self, tick: int) -> None:
        """Drop filed messages older than ``tick`` (real time keeps only what is current)."""
        for k in [k for k in self._box if k[1] < tick]:
            del self._box[k]


def _reason(text: str) -> str:
    """The rule a payload broke, without the values that broke it (a stable counter key)."""
    head = text.split(" (")[0]
    for rule in ("undecodable", "not a map", "missing field", "unknown field", "finite number",
                 "out of physical bounds", "schema version", "unknown kind", "negative",
                 "t must be", "missing value", "unknown value", "eos: values", "must be"):
        if rule in head:
            return rule
    return head[:40]
