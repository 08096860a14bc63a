"""What a process's logic returns for one tick: the messages to send, before numbering.

The live shell numbers and publishes them (``wire.process.Outbox``); ``eagc verify`` numbers
them the same way and compares the bytes with a recording; ``eagc simulate`` writes them
to its own recording. One numbering rule for all three: ``Numberer``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wire.protocol import Message, relative_key


class Out(NamedTuple):
    """One message to send, before numbering (a tuple: every logic builds several a tick)."""

    key: str
    kind: str
    tick: int
    t: float
    ttl: float
    val: dict[str, float]


class OutBatch(NamedTuple):
    """Messages of one kind and tick from many senders at once, before numbering: what
    ``eagc simulate``'s in-process loop passes for every unit's meas or u (agents.bank),
    column by column; each is the message ``outs()`` lists, one per key."""

    kind: str
    senders: tuple[str, ...]  # process name of each message ('plant', 'gen/G1', ...)
    keys: tuple[str, ...]
    tick: int
    t: float
    ttl: float
    fields: tuple[str, ...]  # the kind's value names
    columns: tuple[list[float], ...]  # per field, one Python float per key

    def outs(self) -> list[Out]:
        """The batch as one Out per key, in key order."""
        k, t, ttl, kind, fields = self.tick, self.t, self.ttl, self.kind, self.fields
        return [Out(key, kind, k, t, ttl, dict(zip(fields, row, strict=True)))
                for key, *row in zip(self.keys, *self.columns, strict=True)]

    def messages(self, seqs: list[int]) -> list[Message]:
        """Its messages with their sequence numbers (``Numberer.take`` of each sender)."""
        k, t, ttl, kind, fields = self.tick, self.t, self.ttl, self.kind, self.fields
        if len(fields) == 1:  # (a command, a u) one value each: no row to unpack
            (name,), (column,) = fields, self.columns
            return [Message(kind, sender, seq, k, t, ttl, {name: x})
                    for sender, seq, x in zip(self.senders, seqs, column, strict=True)]
        return [Message(kind, sender, seq, k, t, ttl, dict(zip(fields, row, strict=True)))
                for sender, seq, *row in zip(self.senders, seqs, *self.columns, strict=True)]


def batched(sender: str, outs: list[Out], smallest: int) -> list[Out | OutBatch]:
    """``outs`` in order, each run of at least ``smallest`` consecutive data messages of one
    kind, tick, time stamp, time to live and value names (an area's commands to its units)
    as one OutBatch from ``sender``, the rest as they are: the same messages, to be numbered
    in the same order."""
    out: list[Out | OutBatch] = []
    i, n = 0, len(outs)
    while i < n:
        first = outs[i]
        j = i + 1
        if first.kind != "eos" and n - i >= smallest:
            form, names = (first.kind, first.tick, first.t, first.ttl), first.val.keys()
            while j < n and (outs[j].kind, outs[j].tick, outs[j].t, outs[j].ttl) == form \
                    and outs[j].val.keys() == names:
                j += 1
        if j - i < smallest:
            out.extend(outs[i:j])
        else:
            run, fields = outs[i:j], tuple(first.val)
            out.append(OutBatch(first.kind, (sender,) * len(run), tuple(o.key for o in run),
                                first.tick, first.t, first.ttl, fields,
                                tuple([o.val[f] for o in run] for f in fields)))
        i = j
    return out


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

    def take(self, key: str) -> int:
        """The sequence number of the next data message on ``key`` (``message`` without
        building it: a batch's messages are built where they are written)."""
        seq = self.seq.get(key, self.first)
        self.seq[key] = seq + 1
        self.sent += 1
        return seq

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


class BatchNumbering:
    """The sequence numbers of batches that repeat one layout of (sender, key) rows tick
    after tick (the same ``keys`` tuple), kept as one array a layout: what ``Numberer.take``
    of each row gives, for a batch of many units at once. ``settle`` books them into each
    sender's Numberer; it must come before those number anything else on these keys or
    report their counts (the end of stream)."""

    def __init__(self, numbers: dict[str, Numberer]):
        self.numbers = numbers
        self._layouts: dict[int, list] = {}  # id(keys) -> [keys, senders, next seqs, batches]

    def take(self, batch: OutBatch) -> list[int]:
        layout = self._layouts.get(id(batch.keys))
        if layout is None or layout[0] is not batch.keys:
            nums = self.numbers
            first = [nums[s].seq.get(k, nums[s].first)
                     for s, k in zip(batch.senders, batch.keys, strict=True)]
            layout = self._layouts[id(batch.keys)] = [batch.keys, batch.senders,
                                                      np.array(first, np.int64), 0]
        seqs = layout[2].tolist()
        layout[2] += 1
        layout[3] += 1
        return seqs

    def settle(self) -> None:
        """Book every layout's numbers into the senders' Numberers (then start afresh)."""
        for keys, senders, following, batches in self._layouts.values():
            for sender, key, seq in zip(senders, keys, following.tolist(), strict=True):
                num = self.numbers[sender]
                num.seq[key] = seq
                num.sent += batches
        self._layouts = {}
