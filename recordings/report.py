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
from wire.protocol import MessageError, decode


@dataclass
class LoadedRun:
    rec: Recording
    case: Case
    messages: list[tuple[str, bytes, int, int, int]]
    traj: dict[str, np.ndarray]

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
    return LoadedRun(rec, case, msgs, trajectories(case, ((k, d) for k, d, *_ in msgs)))


def message_accounting(messages) -> dict[str, Any]:
    """Per channel: messages recorded against the count its sender announced in its eos."""
    recorded: Counter[str] = Counter()
    announced: dict[str, int] = {}
    rejected: dict[str, dict[str, int]] = {}
    undecodable = 0
    for key, data, *_ in messages:
        rel = key.split("/", 2)[2] if key.count("/") >= 2 else key
        try:
            msg = decode(data)
        except MessageError:
            undecodable += 1
            continue
        if msg.kind == "eos":
            for f, n in msg.val.items():
                if f.startswith("n:"):
                    announced[f[2:]] = int(n)
                elif f.startswith("r:"):
                    rejected.setdefault(msg.sender, {})[f[2:]] = int(n)
        else:
            recorded[rel] += 1
    channels = sorted(set(recorded) | set(announced))
    per = {c: {"recorded": recorded.get(c, 0), "sent": announced.get(c)} for c in channels}
    lost = sum(max(0, (v["sent"] or 0) - v["recorded"]) for v in per.values())
    complete = all(v["sent"] is not None and v["sent"] == v["recorded"] for v in per.values())
    return {"recorded": sum(recorded.values()), "sent": sum(announced.values()), "lost": lost,
            "undecodable": undecodable, "complete": complete, "by_channel": per,
            "rejected_by_receivers": rejected}


def run_summary(run: LoadedRun) -> dict[str, Any]:
    """summary.json of a recorded run (the keys of ``eagc simulate``)."""
    out = case_summary(run.traj, run.case, run.control, run.duration_s)
    out["messages"] = message_accounting(run.messages)
    return out
