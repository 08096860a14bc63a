"""Communication impairments, applied where a message is received (pure and seeded).

A rule matches links by key pattern (fnmatch on the key without ``eagc/<run-id>/``) and
receiver pattern, and gives each message on them a fate: dropped, delayed (constant,
uniform, normal, exponential, each optionally bounded), duplicated, held back one period
(reordering), or lost in an outage window. Every (receiver, key) link has its own random
stream, seeded from (seed, receiver, key) and drawn in sequence order, so a lock-step run
gives every message the same fate each time, whatever the wall-clock timing.

In lock-step a delay is in simulated time: a message sent at tick k becomes usable at
tick k + ceil(delay / tick). A receiver always uses the newest usable message of each
input (by send tick) and holds it until a newer one becomes usable; one that is already
older than its time to live when it becomes usable is rejected (outside its validity
window) and counted. In real time the mailbox draws the same fates and holds a message
back for its delay in wall-clock time (wire.mailbox).
"""

from __future__ import annotations

import fnmatch
import math
import zlib
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wire.outputs import Out
from wire.protocol import OUTSIDE_WINDOW, Message, relative_key, stale

DELAY_KINDS = ("const", "uniform", "normal", "exponential")
# the links that cross between layers (a generator agent sits at its unit: meas and u stay local)
COMMUNICATION_KEYS = ("*/zc", "*/zr", "*/us/*", "*/cmd/*", "*/tie")


class ImpairmentError(ValueError):
    """A rule that cannot be applied; the message names the entry."""


@dataclass(frozen=True)
class Rule:
    keys: tuple[str, ...] = ("*",)
    receivers: tuple[str, ...] = ("*",)
    delay: dict[str, float] = field(default_factory=lambda: {"kind": "const", "value": 0.0})
    loss: float = 0.0  # Bernoulli drop probability
    gilbert: tuple[float, float, float, float] | None = None  # p_gb, p_bg, loss_good, loss_bad
    duplicate: float = 0.0
    reorder: float = 0.0  # probability of one extra period of delay
    outages: tuple[tuple[float, float], ...] = ()

    def applies(self, receiver: str, rel_key: str) -> bool:
        return (any(fnmatch.fnmatchcase(rel_key, p) for p in self.keys)
                and any(fnmatch.fnmatchcase(receiver, p) for p in self.receivers))


@dataclass(frozen=True)
class Fate:
    dropped: bool
    delay_s: float
    copies: int  # 1 normally, 2 when duplicated
    cause: str  # "" | "loss" | "burst" | "outage"

    @property
    def impaired(self) -> bool:
        return self.dropped or self.delay_s > 0 or self.copies > 1


CLEAN = Fate(False, 0.0, 1, "")


def _num(where: str, raw: dict, name: str, lo: float, hi: float = math.inf, default=None) -> float:
    v = raw.get(name, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
        raise ImpairmentError(f"{where}: '{name}' must be a number in [{lo}, {hi}] (got {v!r})")
    return float(v)


def parse_rules(raw: list[Any], where: str = "impairment") -> tuple[Rule, ...]:
    """Validate ``[[scenario.impairment]]`` entries."""
    known = {"keys", "receivers", "delay_s", "delay", "loss", "gilbert", "duplicate", "reorder",
             "outages"}
    rules = []
    for i, r in enumerate(raw):
        w = f"{where}[{i}]"
        if not isinstance(r, dict):
            raise ImpairmentError(f"{w}: expected a table")
        unknown = set(r) - known
        if unknown:
            raise ImpairmentError(f"{w}: unknown key '{sorted(unknown)[0]}' (expected "
                                  f"{', '.join(sorted(known))})")
        keys = r.get("keys", "*")
        keys = tuple(keys.split(",")) if isinstance(keys, str) else tuple(keys)
        recv = r.get("receivers", "*")
        recv = tuple(recv.split(",")) if isinstance(recv, str) else tuple(recv)
        if "delay" in r:
            d = r["delay"]
            if not isinstance(d, dict) or d.get("kind") not in DELAY_KINDS:
                raise ImpairmentError(f"{w}: delay.kind must be one of {', '.join(DELAY_KINDS)}")
            need = {"const": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std"),
                    "exponential": ("mean",)}[d["kind"]]
            delay = {"kind": d["kind"]}
            for n in need:
                delay[n] = _num(f"{w}.delay", d, n, 0.0)
            if "max" in d:
                delay["max"] = _num(f"{w}.delay", d, "max", 0.0)
            if d["kind"] == "uniform" and delay["high"] < delay["low"]:
                raise ImpairmentError(f"{w}.delay: high must be >= low")
        else:
            delay = {"kind": "const", "value": _num(w, r, "delay_s", 0.0, default=0.0)}
        gil = None
        if "gilbert" in r:
            g = r["gilbert"]
            if not isinstance(g, dict):
                raise ImpairmentError(f"{w}: gilbert must be a table")
            gil = (_num(f"{w}.gilbert", g, "p_good_bad", 0, 1), _num(f"{w}.gilbert", g, "p_bad_good", 0, 1),
                   _num(f"{w}.gilbert", g, "loss_good", 0, 1, 0.0),
                   _num(f"{w}.gilbert", g, "loss_bad", 0, 1, 1.0))
        outages = []
        for o in r.get("outages", []):
            if not (isinstance(o, list) and len(o) == 2 and all(isinstance(x, (int, float)) for x in o)
                    and o[0] < o[1]):
                raise ImpairmentError(f"{w}: outages are [t_start, t_end] pairs with t_start < t_end")
            outages.append((float(o[0]), float(o[1])))
        rules.append(Rule(keys, recv, delay, _num(w, r, "loss", 0, 1, 0.0), gil,
                          _num(w, r, "duplicate", 0, 1, 0.0), _num(w, r, "reorder", 0, 1, 0.0),
                          tuple(outages)))
    return tuple(rules)


class Link:
    """One (receiver, key) link: its rule, its random stream and its Gilbert-Elliott state."""

    def __init__(self, rule: Rule, seed: int, receiver: str, key: str, period: float):
        self.rule, self.period = rule, period
        self.rng = np.random.default_rng([seed, zlib.crc32(receiver.encode()),
                                          zlib.crc32(key.encode())])
        self.bad = False

    def fate(self, t: float) -> Fate:
        r, rng = self.rule, self.rng
        u = rng.random(5)  # always five draws: one message's fate never shifts another's
        if any(a <= t < b for a, b in r.outages):
            return Fate(True, 0.0, 1, "outage")
        if r.gilbert is not None:
            p_gb, p_bg, l_good, l_bad = r.gilbert
            self.bad = (u[0] >= p_bg) if self.bad else (u[0] < p_gb)
            if u[1] < (l_bad if self.bad else l_good):
                return Fate(True, 0.0, 1, "burst")
        if u[1] < r.loss:
            return Fate(True, 0.0, 1, "loss")
        delay = self._delay(u[2])
        if u[3] < r.reorder:
            delay += self.period
        return Fate(False, delay, 2 if u[4] < r.duplicate else 1, "")

    def _delay(self, u: float) -> float:
        d = self.rule.delay
        kind = d["kind"]
        if kind == "const":
            x = d["value"]
        elif kind == "uniform":
            x = d["low"] + u * (d["high"] - d["low"])
        elif kind == "normal":
            from statistics import NormalDist

            q = min(max(u, 1e-12), 1 - 1e-12)
            x = NormalDist(d["mean"], d["std"]).inv_cdf(q) if d["std"] > 0 else d["mean"]
        else:
            x = -d["mean"] * math.log(1.0 - u)
        x = max(0.0, x)
        return min(x, d["max"]) if "max" in d else x


class ImpairedInbox:
    """A receiver's view of its inputs under impairments (the same in every shell and in verify).

    ``offer`` gives the fate of a received message; ``usable(key, k)`` the newest message of a
    key that is usable at tick k (held until a newer one is).
    """

    def __init__(self, rules: tuple[Rule, ...], seed: int, receiver: str, tick: float):
        self.rules, self.seed, self.receiver, self.tick = rules, seed, receiver, tick
        self._links: dict[str, Link | None] = {}
        self._pending: dict[str, list[tuple[int, Message]]] = {}
        self._current: dict[str, Message] = {}
        self.rejected: Counter[str] = Counter()  # expired by the time they became usable

    def _link(self, key: str) -> Link | None:
        if key not in self._links:
            rk = relative_key(key)
            rule = next((r for r in self.rules if r.applies(self.receiver, rk)), None)
            self._links[key] = None if rule is None else Link(rule, self.seed, self.receiver, rk,
                                                              self.tick)
        return self._links[key]

    def draw(self, key: str, msg: Message) -> Fate:
        """The fate of the next message on ``key`` (in sequence order on each link)."""
        link = self._link(key)
        return CLEAN if link is None else link.fate(msg.t)

    def offer(self, key: str, msg: Message) -> Fate:
        fate = self.draw(key, msg)
        if not fate.dropped:
            ready = msg.tick + math.ceil(fate.delay_s / self.tick - 1e-9)
            self._pending.setdefault(key, []).append((ready, msg))
        return fate

    def usable(self, key: str, k: int) -> Message | None:
        pend = self._pending.get(key)
        if pend:
            ready = [m for r, m in pend if r <= k]
            if ready:
                newest = max(ready, key=lambda m: m.tick)
                cur = self._current.get(key)
                if stale(newest, k * self.tick):
                    self.rejected[OUTSIDE_WINDOW] += len(ready)
                elif cur is None or newest.tick > cur.tick:
                    self._current[key] = newest
                self._pending[key] = [(r, m) for r, m in pend if r > k]
        return self._current.get(key)


def receive(inbox: ImpairedInbox | None, physical: dict[str, Message], inputs: list[str], k: int,
            fate_key) -> tuple[dict[str, Message], list]:
    """The inputs a logic uses at tick k from the messages received for it, and the fate records.

    Without impairments (``inbox`` None) the received messages are used as they are.
    ``fate_key(key)`` names the fate channel of an input key.
    """
    if inbox is None:
        return physical, []
    fates = []
    for key, msg in physical.items():
        f = inbox.offer(key, msg)
        if f.impaired:
            fates.append(fate_record(fate_key(key), k, msg, f))
    msgs = {key: m for key in inputs if (m := inbox.usable(key, k)) is not None}
    return msgs, fates


def fate_record(key: str, k: int, msg: Message, f: Fate):
    """The ``fate`` message telling what happened to ``msg`` (recorded at the receiver's tick k)."""
    return Out(key, "fate", k, msg.t, 1.0, {
        "sent_tick": float(msg.tick), "seq": float(msg.seq), "dropped": float(f.dropped),
        "delay_s": f.delay_s, "copies": float(f.copies)})


def inbox_for(rules_raw: list | tuple, seed: int, receiver: str, tick: float) -> ImpairedInbox | None:
    """The receiver's impaired inbox, or None when no rule exists (then nothing is changed)."""
    rules = parse_rules(list(rules_raw)) if rules_raw else ()
    return ImpairedInbox(rules, seed, receiver, tick) if rules else None


def parse_seconds(text: str) -> float:
    """'50ms', '0.2s' or '0.05' as seconds."""
    t = text.strip().lower()
    scale = 1e-3 if t.endswith("ms") else 1.0
    t = t.removesuffix("ms").removesuffix("s")
    value = float(t) * scale
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(text)
    return value


def command_line_rule(delay_s: float | None, loss: float | None,
                      keys: str | None) -> dict | None:
    """The rule of ``--delay``/``--loss`` (on the communication links unless ``--impair-keys``)."""
    if delay_s is None and loss is None:
        return None
    rule: dict = {"keys": keys.split(",") if keys else list(COMMUNICATION_KEYS)}
    if delay_s:
        rule["delay_s"] = delay_s
    if loss:
        rule["loss"] = loss
    parse_rules([rule], "command line")
    return rule
