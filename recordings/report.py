"""Everything a run's numbers need, from its recording alone: case, trajectories, summary,
and the check that every message a sender published is in the file."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eagc.metrics import case_summary
from recordings.mcapio import Recording, case_from_recording, iter_messages, open_recording
from recordings.trajectory import trajectories
from topology.case import Case
from wire.faults import FaultPlan
from wire.protocol import Message, decode_or_none, relative_key


@dataclass
class LoadedRun:
    rec: Recording
    case: Case
    messages: list[tuple[str, bytes, int, int, int]]
    traj: dict[str, np.ndarray]
    decoded: list[tuple[str, Message | None]] | None = None  # the payloads, decoded once

    @property
    def control(self) -> str:
        return self.rec.metadata.get("run", {}).get("control", "")

    @property
    def duration_s(self) -> float:
        return float(self.rec.metadata.get("run", {}).get("duration_s", self.traj["t"][-1]))


def load_run(path: Path, case: Case | None = None) -> LoadedRun:
    rec = open_recording(Path(path))
    case = case or case_from_recording(rec)
    msgs = list(iter_messages(Path(path)))
    decoded = [(k, decode_or_none(d)) for k, d, *_ in msgs]
    return LoadedRun(rec, case, msgs, trajectories(case, decoded), decoded)


def message_accounting(messages, faulted: tuple[str, ...] = ()) -> dict[str, Any]:
    """Per channel: messages recorded against the count its sender announced in its eos.

    A restarted process announces what it sent in its new life (from sequence number
    ``first``); what it sent before it was killed is counted apart (``before_restart``).
    Channels of the processes in ``faulted`` (killed for good by the scenario) have no
    announced count and do not make the accounting incomplete.
    """
    recorded: Counter[str] = Counter()
    earlier: Counter[str] = Counter()
    announced: dict[str, int] = {}
    first: dict[str, int] = {}
    rejected: dict[str, dict[str, int]] = {}
    sender_of: dict[str, str] = {}
    undecodable = 0
    decoded = []
    for key, data, *_ in messages:
        rel = relative_key(key)
        msg = decode_or_none(data)
        if msg is None:
            undecodable += 1
            continue
        if msg.kind == "eos":
            first[msg.sender] = int(msg.val.get("first", 0))
            for f, n in msg.val.items():
                if f.startswith("n:"):
                    announced[f[2:]] = int(n)
                elif f.startswith("r:"):
                    rejected.setdefault(msg.sender, {})[f[2:]] = int(n)
        else:
            decoded.append((rel, msg))
            sender_of[rel] = msg.sender
    for rel, msg in decoded:
        if msg.seq < first.get(msg.sender, 0):
            earlier[rel] += 1
        else:
            recorded[rel] += 1
    channels = sorted(set(recorded) | set(announced) | set(earlier))
    # a sender whose eos does not list a channel sent nothing on it (in its last life)
    per = {c: {"recorded": recorded.get(c, 0),
               "sent": announced.get(c, 0 if sender_of.get(c) in first else None)}
           for c in channels}
    for c, n in earlier.items():
        per[c]["before_restart"] = n
    lost = sum(max(0, (v["sent"] or 0) - v["recorded"]) for v in per.values())
    complete = all(v["sent"] is not None and v["sent"] == v["recorded"]
                   for c, v in per.items() if sender_of.get(c) not in faulted)
    out = {"recorded": sum(recorded.values()) + sum(earlier.values()),
           "sent": sum(announced.values()), "lost": lost, "undecodable": undecodable,
           "complete": complete, "by_channel": per, "rejected_by_receivers": rejected}
    if faulted:
        out["killed_by_fault"] = list(faulted)
    return out


def run_summary(run: LoadedRun) -> dict[str, Any]:
    """summary.json of a recorded run (the keys of ``eagc simulate``)."""
    out = case_summary(run.traj, run.case, run.control, run.duration_s)
    gone = tuple(FaultPlan.for_case(run.case).never_back())
    out["messages"] = message_accounting(
        run.decoded if run.decoded is not None else run.messages, gone)
    return out
