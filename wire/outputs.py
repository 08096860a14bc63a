"""What a process's logic returns for one tick: the messages to send, before numbering.

The live shell numbers and publishes them (``wire.process.Outbox``); ``eagc verify`` numbers
them the same way and compares the bytes with a recording; ``eagc simulate`` writes them
to its own recording. One numbering rule for all three: ``Numberer``.
"""

from __future__ import annotations

from typing import NamedTuple

from wire.protocol import Message, relative_key


class Out(NamedTuple):
    """One message to send, before numbering (a tuple: every logic builds several a tick)."""

    key: str
    kind: str
    tick: int
    t: float
    ttl: float
    val: dict[str, float]


class Numberer:
    """Sequence numbers per key (first, first + 1, ...) and the count of data messages.

    A process restarted at tick r numbers from ``first = r``: its first life sent at most one
    message per key and tick before r, so receivers never see a sequence number twice.
    """

    def __init__(self, sender: str, first: int = 0):
        self.sender, self.first = sender, first
        self.seq: dict[str, int] = {}
        self.sent = 0

    def message(self, out: Out) -> Message:
        seq = self.seq.get(out.key, self.first)
        self.seq[out.key] = seq + 1
        if out.kind != "eos":
            self.sent += 1
        return Message(out.kind, self.sender, seq, out.tick, out.t, out.ttl, out.val)

    def end_of_stream(self, key: str, rejected: dict[str, int] | None = None) -> Message:
        """The eos message: total and per-key counts of the data messages published (keys
        without their ``eagc/<run-id>/`` prefix, so the bytes do not depend on the run id)."""
        val = {"messages": float(self.sent)}
        val.update({f"n:{relative_key(k)}": float(n - self.first)
                    for k, n in sorted(self.seq.items())})
        if self.first:  # this life's numbers start here (the report accounts from it)
            val["first"] = float(self.first)
        val.update({f"r:{reason}": float(n) for reason, n in sorted((rejected or {}).items())})
        return self.message(Out(key, "eos", 0, 0.0, 1.0, val))
