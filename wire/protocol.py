"""The message schema and the key-expression layout: the one place both are defined.

Every message is a msgpack map (the envelope) with these fields:

    v      schema version (int, SCHEMA_VERSION; decode also reads READABLE_VERSIONS)
    kind   message kind (str, a key of KINDS)
    from   sender process name (str, e.g. "gen/G1")
    seq    sender's sequence number on this key (int >= 0, +1 per message)
    tick   base tick the message belongs to (int >= 0)
    t      simulated time of that tick (float, s)
    ttl    validity horizon (float, s of simulated time): stale after t + ttl
    val    the kind's values (map str -> float), exactly the fields of KINDS[kind], plus
           per-member ones where the kind has them: eos counts ("n:<key>", "r:<reason>",
           "first"), grid's per-area tie-line values ("tie_export:<area>", "freq:<area>")

Keys: ``eagc/<run-id>/<layer>/<id>/<kind>`` (one extra chunk names the receiver of a
command), so concurrent runs with different run-ids never mix.
Encoding and decoding are pure functions; ``decode`` rejects what does not fit.
"""

from __future__ import annotations

import functools
import math
import re
import struct
import threading
from dataclasses import dataclass
from typing import Any, NamedTuple

import msgpack
import numpy as np

SCHEMA_VERSION = 3  # 3: zc carries the unit's limit flag; 2: grid carries every area's
# tie-line values, tie only at area ticks
READABLE_VERSIONS = (1, 2, 3)  # decode reads these (recordings made before the change)

ROOT = "eagc"


@dataclass(frozen=True)
class Kind:
    """One message kind: who sends it on which layer, and its value fields with units."""

    layer: str  # layer chunk of the key of its sender
    fields: dict[str, str]  # name -> unit/meaning
    info: str


# physical bounds of values (anything outside is rejected): speeds and frequencies in pu,
# powers in pu on S_b, interaction variables in pu*s
BOUNDS: dict[str, tuple[float, float]] = {
    "omega": (0.5, 1.5), "freq": (0.5, 1.5), "p_e": (-1e3, 1e3), "p_m": (-1e3, 1e3),
    "valve": (-1e3, 1e3), "u": (-10.0, 10.0), "tie_export": (-1e3, 1e3), "z_c": (-1e6, 1e6),
    "v_applied": (-1e3, 1e3), "v_up": (-1e3, 1e3), "z_r": (-1e6, 1e6), "ace": (-1e3, 1e3),
    "v_s": (-1e3, 1e3), "z_s": (-1e6, 1e6), "load_p": (-1e4, 1e4), "res_p": (-1e4, 1e4),
    "energy_residual": (-1e3, 1e3), "messages": (0.0, 1e12),
    "tie_integral": (-1e6, 1e6), "agc_integral": (-1e6, 1e6), "first": (0.0, 1e12),
    "limited": (-1.0, 1.0), "agc_filter": (-1e3, 1e3), "z_r_lowpass": (-1e6, 1e6),
}


KINDS: dict[str, Kind] = {
    "meas": Kind("plant", {"omega": "pu speed", "p_e": "pu on S_b", "p_m": "pu", "valve": "pu"},
                 "a generator's local measurements, plant -> its generator agent"),
    "tie": Kind("plant", {"tie_export": "pu net export on tie lines", "freq": "pu COI speed"},
                "an area's tie-line and frequency measurements, plant -> area agent, at the "
                "ticks the area agents act (area ticks; AGC ticks too under AGC)"),
    "zc": Kind("gen", {"z_c": "pu*s", "v_applied": "pu",
                       "limited": "+1 / -1: the unit's command was cut by its range or ramp "
                                  "upward / downward (agents.limits), 0: free"},
               "component interaction variable, generator agent -> its area (eq. 7)"),
    "u": Kind("gen", {"u": "pu speed"}, "governor input u_AGC, generator agent -> plant"),
    "cmd": Kind("area", {"v_up": "pu"},
                "upper-layer power command for one generator, area agent -> generator agent"),
    "zr": Kind("area", {"z_r": "pu*s", "ace": "pu", "tie_integral": "pu*s, integral of the "
                        "tie-line export deviation", "agc_integral": "pu*s, AGC's integral of ACE",
                        "agc_filter": "pu, AGC's filtered ACE",
                        "z_r_lowpass": "pu*s, the area term's washout memory ('system' "
                                       "coordination)"},
               "area interaction variable, area agent -> coordinator (eq. 8)"),
    "us": Kind("system", {"v_s": "pu", "z_s": "pu*s"},
               "system command for one area, coordinator -> area agent (eqs. 9, 13)"),
    "grid": Kind("plant", {"load_p": "pu total load", "res_p": "pu total RES",
                           "energy_residual": "pu"},
                 "whole-plant monitoring values every tick, plant -> recorder, with every "
                 "area's `tie_export:<area>` (pu) and `freq:<area>` (pu); the plant answers "
                 "a query on its key with the newest (the launcher's progress)"),
    "fate": Kind("fate", {"sent_tick": "tick the message was sent for", "seq": "its sequence",
                          "dropped": "1 if dropped", "delay_s": "added delay, s",
                          "copies": "2 if duplicated"},
                 "what the impairment layer did to one received message (only impaired ones)"),
    "clock": Kind("replay", {"t_sim": "s, simulated time of the replayed tick"},
                  "simulated clock published by eagc replay --clock (like ROS /clock)"),
    "eos": Kind("any", {"messages": "count of data messages this sender published"},
                "end of stream: the sender has published everything"),
}

_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


class MessageError(ValueError):
    """A payload that is not a valid message; the text says which rule it broke, with the
    values that broke it; ``rule`` names the rule alone (a stable counter key)."""

    def __init__(self, text: str, rule: str):
        super().__init__(text)
        self.rule = rule


def check_id(what: str, value: str) -> str:
    """A key chunk must be non-empty and free of Zenoh's special characters."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ValueError(f"{what} {value!r}: use letters, digits, '_', '.' or '-'")
    return value


@functools.lru_cache(maxsize=4096)  # processes name their keys every tick: checked once
def key(run_id: str, layer: str, ident: str, kind: str, target: str | None = None) -> str:
    """Key expression of a message: eagc/<run>/<layer>/<id>/<kind>[/<target>]."""
    parts = [ROOT, check_id("run id", run_id), layer, check_id("id", str(ident)), kind]
    if target is not None:
        parts.append(check_id("target", str(target)))
    return "/".join(parts)


def relative_key(key_expr: str) -> str:
    """A key without its ``eagc/<run-id>/`` prefix (the same in every run)."""
    parts = key_expr.split("/", 2)
    return parts[2] if len(parts) == 3 else key_expr


def run_prefix(run_id: str) -> str:
    """Key expression matching every message of a run."""
    return f"{ROOT}/{check_id('run id', run_id)}/**"


class Message(NamedTuple):
    """One decoded message: the envelope fields and the kind's values (immutable; a tuple,
    so the decoder, which builds one per received sample, builds it cheaply)."""

    kind: str
    sender: str
    seq: int
    tick: int
    t: float
    ttl: float
    val: dict[str, float]


def _is_eos_count(field: str) -> bool:
    """An eos value besides ``messages``: "n:<key>" sent, "r:<reason>" rejected, "first"."""
    return field[:2] in ("n:", "r:") or field == "first"


GRID_AREA_FIELDS = ("tie_export", "freq")  # grid's per-area values: "<name>:<area id>"


def grid_area_field(name: str, area: str) -> str:
    """The grid value of quantity ``name`` (one of GRID_AREA_FIELDS) for one area."""
    return f"{name}:{area}"


def _is_grid_area_value(field: str) -> bool:
    """A grid value of one area: "tie_export:<area>" or "freq:<area>"."""
    name, sep, area = field.partition(":")
    return bool(sep) and name in GRID_AREA_FIELDS and _ID.match(area) is not None


_MEMBER_FIELD = {"eos": _is_eos_count, "grid": _is_grid_area_value}  # kinds with such values


def grid_area_names(areas: list[str]) -> list[str]:
    """The per-area value names of a grid message, in order: every area's tie export, then
    every area's frequency."""
    return [grid_area_field(name, a) for name in GRID_AREA_FIELDS for a in areas]


def grid_area_values(tie_export: dict[str, float], freq: dict[str, float]) -> dict[str, float]:
    """The per-area values of a grid message, from {area id: value} of each quantity."""
    return {**{grid_area_field("tie_export", a): v for a, v in tie_export.items()},
            **{grid_area_field("freq", a): v for a, v in freq.items()}}


_FIELD_ORDER = {kind: tuple(spec.fields) for kind, spec in KINDS.items()}  # as encoded
# values added in schema 3, and what a recording made before stands for them: units had no
# limits, the AGC no ACE filter
_ADDED_IN_3 = {"zc": {"limited": lambda val: 0.0},
               "zr": {"agc_filter": lambda val: val.get("ace", 0.0),
                      "z_r_lowpass": lambda val: 0.0}}


_MEMBER_ORDER: dict[tuple[str, tuple[str, ...]], list[str]] = {}  # (kind, names) -> encoded order
_PACKERS = threading.local()  # one msgpack packer per thread, reused (packb makes one a call)
_FLOAT = struct.Struct(">Bd")  # msgpack float 64: 0xcb, then the IEEE double big-endian


def _packer() -> msgpack.Packer:
    packer = getattr(_PACKERS, "packer", None)
    if packer is None:
        packer = _PACKERS.packer = msgpack.Packer(use_bin_type=True)
    return packer


@functools.lru_cache(maxsize=4096)
def _envelope_head(kind: str, sender: str) -> bytes:
    """msgpack of the envelope up to the value of "seq": the map header, "v", "kind" and
    "from" with their values (the same for every message of a sender and kind)."""
    pack = _packer().pack
    return (_packer().pack_map_header(8) + pack("v") + pack(SCHEMA_VERSION) + pack("kind")
            + pack(kind) + pack("from") + pack(sender) + pack("seq"))


@functools.lru_cache(maxsize=4096)
def _value_heads(fields: tuple[str, ...]) -> tuple[bytes, tuple[bytes, ...]]:
    """msgpack of ``"val"`` and its map header, and of each value's name then 0xcb."""
    pack = _packer().pack
    return (pack("val") + _packer().pack_map_header(len(fields)),
            tuple(pack(f) + b"\xcb" for f in fields))


_TICK, _T, _TTL = (msgpack.packb(k) for k in ("tick", "t", "ttl"))
_DOUBLE = struct.Struct(">d")


def _uint(n: int) -> bytes:
    """msgpack of a non-negative int, smallest form (as msgpack's packer writes it)."""
    if n < 0x80:
        return _FIXINT[n]
    if n < 0x100:
        return b"\xcc" + _FIXINT_BYTE[n]
    if n < 0x10000:
        return _UINT16.pack(0xCD, n)
    if n < 0x100000000:
        return _UINT32.pack(0xCE, n)
    return _packer().pack(n)


_FIXINT = [bytes([i]) for i in range(0x80)]
_FIXINT_BYTE = [bytes([i]) for i in range(0x100)]
_UINT16, _UINT32 = struct.Struct(">BH"), struct.Struct(">BI")


def encode(msg: Message) -> bytes:
    """msgpack bytes of a message (fields in a fixed order, floats as float64).

    Byte for byte what ``msgpack.packb`` writes for the envelope map {"v", "kind", "from",
    "seq", "tick", "t", "ttl", "val"} (tests/test_protocol.py compares them), assembled
    from cached pieces: every process encodes every message it sends, every tick."""
    fields = _FIELD_ORDER[msg.kind]
    if (member := _MEMBER_FIELD.get(msg.kind)) is not None:
        names = tuple(msg.val)  # a grid message has the same names every tick: sorted once
        if (fields := _MEMBER_ORDER.get((msg.kind, names))) is None:
            fields = _MEMBER_ORDER[(msg.kind, names)] = (
                *_FIELD_ORDER[msg.kind], *sorted(f for f in names if member(f)))
    seq, tick = int(msg.seq), int(msg.tick)
    if seq < 0 or tick < 0:  # not a message anyone sends; the packer's own forms
        return _packer().pack({
            "v": SCHEMA_VERSION, "kind": msg.kind, "from": msg.sender, "seq": seq,
            "tick": tick, "t": float(msg.t), "ttl": float(msg.ttl),
            "val": {f: float(msg.val[f]) for f in fields}})
    val_head, names_cb = _value_heads(fields)
    dbl, val = _DOUBLE.pack, msg.val
    return b"".join([
        _envelope_head(msg.kind, msg.sender), _uint(seq), _TICK, _uint(tick),
        _T, _FLOAT.pack(0xCB, float(msg.t)), _TTL, _FLOAT.pack(0xCB, float(msg.ttl)), val_head,
        *[x for name, f in zip(names_cb, fields, strict=True)
          for x in (name, dbl(float(val[f])))]])


OUTSIDE_WINDOW = "timestamp outside validity window"  # the rejection reason


def stale(msg: Message, now: float) -> bool:
    """Older than its time to live at simulated time ``now`` (s): not to be acted on."""
    return past_lifetime(msg.t, msg.ttl, now)


def past_lifetime(t, ttl, now: float):
    """``stale``'s rule on time stamps and times to live (s): floats, or arrays of them
    elementwise (a bank of generator agents, agents.bank)."""
    return now - t > ttl + 1e-9


def outside_window(msg: Message, now: float) -> bool:
    """Its time stamp is not within +-ttl of the receiver's simulated time ``now``."""
    return abs(msg.t - now) > msg.ttl + 1e-9


_ENVELOPE = {"v": int, "kind": str, "from": str, "seq": int, "tick": int, "t": float,
             "ttl": float, "val": dict}
_ENVELOPE_KEYS = frozenset(_ENVELOPE)
_NUMBER = (int, float)


def _check_envelope(obj: Any) -> None:
    """The first envelope rule ``obj`` breaks, raised as MessageError (none: returns)."""
    if not isinstance(obj, dict):
        raise MessageError("not a map", "not a map")
    if obj.keys() != _ENVELOPE_KEYS:
        missing = sorted(_ENVELOPE_KEYS - set(obj))
        if missing:
            raise MessageError(f"missing field '{missing[0]}'", "missing field")
        unknown = sorted(set(obj) - _ENVELOPE_KEYS)[0]
        raise MessageError(f"unknown field '{unknown}'", "unknown field")
    for name, typ in _ENVELOPE.items():
        value = obj[name]
        ok = isinstance(value, _NUMBER if typ is float else typ) and not isinstance(value, bool)
        if not ok:
            raise MessageError(f"field '{name}' must be {typ.__name__}", "must be")


def _envelope_ok(obj: Any) -> bool:
    """The common case in one expression: a map of exactly the envelope fields, each of its
    type (msgpack yields exact int, float, str and dict; ``type(True)`` is not int)."""
    return (type(obj) is dict and obj.keys() == _ENVELOPE_KEYS
            and type(obj["v"]) is int and type(obj["kind"]) is str
            and type(obj["from"]) is str and type(obj["seq"]) is int
            and type(obj["tick"]) is int and type(obj["t"]) in _REAL
            and type(obj["ttl"]) in _REAL and type(obj["val"]) is dict)


def _value_checks(fields) -> tuple[tuple[str, float, float], ...]:
    """(field, lower, upper bound) of each value; a per-member field ("tie_export:1",
    "n:<key>") has the bounds of its name before the colon."""
    return tuple((f, *BOUNDS.get(f.partition(":")[0], _UNBOUNDED)) for f in fields)


def decode(data: bytes) -> Message:
    """Parse and validate a payload; raises MessageError naming the first rule broken.

    The checks are ordered cheapest first and written for the hot path: every process
    decodes every message it receives, every tick."""
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise MessageError(f"undecodable: {type(exc).__name__}", "undecodable") from None
    if not _envelope_ok(obj):
        _check_envelope(obj)  # raises, naming the rule
    kind, t, ttl = obj["kind"], obj["t"], obj["ttl"]
    if obj["v"] not in READABLE_VERSIONS:
        raise MessageError(f"schema version {obj['v']} (this build reads "
                           f"{', '.join(map(str, READABLE_VERSIONS))})", "schema version")
    spec = KINDS.get(kind)
    if spec is None:
        raise MessageError(f"unknown kind {kind!r}", "unknown kind")
    if obj["seq"] < 0 or obj["tick"] < 0:
        raise MessageError("negative seq or tick", "negative")
    if not (math.isfinite(t) and t >= 0 and math.isfinite(ttl) and ttl > 0):
        raise MessageError("t must be finite >= 0 and ttl finite > 0", "t must be")
    val = obj["val"]
    fields = spec.fields
    checks = _VALUE_CHECKS[kind]
    if kind == "eos":  # the total, "n:<key>" sent and "r:<reason>" rejected counts,
        extra = set(val) - set(fields)  # and "first" seq of a restarted process's life
        bad = [f for f in extra
               if not (isinstance(f, str) and _is_eos_count(f))]
        if bad or "messages" not in val:
            raise MessageError("eos: values are 'messages', 'first', 'n:<key>' and "
                               "'r:<reason>' counts", "eos: values")
        fields = {**fields, **{f: "count" for f in sorted(extra)}}
        checks = _value_checks(fields)
    elif obj["v"] < 3 and kind in _ADDED_IN_3 and not val.keys() & _ADDED_IN_3[kind]:
        val = {**val, **{f: fill(val) for f, fill in _ADDED_IN_3[kind].items()}}
    elif kind == "grid" and len(val) > len(fields):  # and every area's tie-line values
        fields = {**fields, **{f: "per area" for f in sorted(val)
                               if isinstance(f, str) and _is_grid_area_value(f)}}
        checks = _value_checks(fields)
    if val.keys() != fields.keys():
        missing = sorted(set(fields) - set(val))
        if missing:
            raise MessageError(f"{kind}: missing value '{missing[0]}'", "missing value")
        unknown = sorted(set(val) - set(fields))[0]
        raise MessageError(f"{kind}: unknown value '{unknown}'", "unknown value")
    out: dict[str, float] = {}
    for f, lo, hi in checks:
        x = val[f]
        if type(x) is float and lo <= x <= hi and math.isfinite(x):
            out[f] = x  # the common case: a finite float64 within its bounds
            continue
        if isinstance(x, bool) or not isinstance(x, _NUMBER) or not math.isfinite(x):
            raise MessageError(f"{kind}: value '{f}' must be a finite number", "finite number")
        if not lo <= x <= hi:
            raise MessageError(f"{kind}: value '{f}' out of physical bounds",
                               "out of physical bounds")
        out[f] = float(x)
    return Message(kind, obj["from"], obj["seq"], obj["tick"], float(t), float(ttl), out)


_UNBOUNDED = (-math.inf, math.inf)
_REAL = (float, int)
_VALUE_CHECKS = {kind: _value_checks(spec.fields) for kind, spec in KINDS.items()}


def encode_batch(kind: str, senders: tuple[str, ...], seqs: list[int], tick: int, t: float,
                 ttl: float, fields: tuple[str, ...], columns) -> list[bytes]:
    """``encode`` of each message of a batch (wire.outputs.OutBatch: one kind and tick, a
    sender, sequence number and row of ``columns`` each), byte for byte: many messages as
    each one's ``BatchForm`` prefix and its row of ``batch_tails``, a few (or sequence
    numbers of several widths) packed one at a time from cached pieces; a kind whose values
    ``encode`` orders otherwise, or a negative number, takes ``encode`` itself for each."""
    if (tick < 0 or fields != _FIELD_ORDER.get(kind) or kind in _MEMBER_FIELD
            or min(seqs, default=0) < 0):
        return [encode(Message(kind, s, q, tick, t, ttl, dict(zip(fields, row, strict=True))))
                for s, q, *row in zip(senders, seqs, *columns, strict=True)]
    form = batch_form(kind, senders, fields, seqs, tick) if len(seqs) >= BULK_FROM else None
    if form is None:  # a few messages (or numbers of several widths): one at a time
        val_head, names_cb = _value_heads(fields)
        shared = _tick_t_ttl(tick, t, ttl) + val_head
        pack = _values_struct(names_cb).pack
        return [b"".join((_envelope_head(kind, sender), _uint(seq), shared,
                          pack(*[x for pair in zip(names_cb, map(float, row), strict=True)
                                 for x in pair])))
                for sender, seq, *row in zip(senders, seqs, *columns, strict=True)]
    block, width = batch_tails(form, seqs, tick, t, ttl, columns).tobytes(), form.width
    return [prefix + block[i * width:(i + 1) * width]
            for i, prefix in enumerate(form.prefixes)]


BULK_FROM = 16  # messages of a batch from which its rows are packed by numpy at once


def _tick_t_ttl(tick: int, t: float, ttl: float) -> bytes:
    """msgpack of "tick", "t" and "ttl" with their values: what a batch's messages share."""
    return b"".join([_TICK, _uint(int(tick)), _T, _FLOAT.pack(0xCB, float(t)), _TTL,
                     _FLOAT.pack(0xCB, float(ttl))])


@functools.lru_cache(maxsize=64)
def _values_struct(names_cb: tuple[bytes, ...]) -> struct.Struct:
    """Each value's name (and 0xcb) then its float64, packed in one call."""
    return struct.Struct(">" + "".join(f"{len(n)}sd" for n in names_cb))


class BatchForm(NamedTuple):
    """The bytes of a batch's messages whose sequence numbers share one msgpack width: the
    payload of message i is ``prefixes[i]`` (its envelope up to the sequence number's value:
    the map header, "v", "kind", "from" and the number's marker) then row i of
    ``batch_tails``, every row ``width`` bytes: the number's value, "tick", "t", "ttl", "val"
    and the values, each a name, 0xcb and a big-endian float64."""

    prefixes: tuple[bytes, ...]
    seq_dtype: str  # the sequence number's value after its marker (numpy dtype)
    width: int  # bytes of a row
    shared_at: int  # where the batch's tick, t and ttl begin in a row
    values_at: tuple[int, ...]  # where each value's float64 begins in a row
    rest: np.ndarray  # a row's bytes that no batch of this form changes (uint8, width)


# a non-negative int's msgpack form by size: its upper bound, marker and value's dtype
_UINT_FORMS = ((0x80, b"", ">u1"), (0x100, b"\xcc", ">u1"), (0x10000, b"\xcd", ">u2"),
               (0x100000000, b"\xce", ">u4"))


def _uint_form(n: int) -> int:
    """Index in _UINT_FORMS of the form msgpack writes ``n`` in (len: none fits)."""
    for i, (bound, _, _) in enumerate(_UINT_FORMS):
        if 0 <= n < bound:
            return i
    return len(_UINT_FORMS)


def batch_form(kind: str, senders: tuple[str, ...], fields: tuple[str, ...], seqs: list[int],
               tick: int) -> BatchForm | None:
    """The form of a batch's messages (see BatchForm), or None where there is none: a kind
    whose values ``encode`` orders otherwise, other fields, a tick or sequence number that
    is negative or past 32 bits, or sequence numbers of more than one width."""
    if not seqs or fields != _FIELD_ORDER.get(kind) or kind in _MEMBER_FIELD:
        return None
    lo, hi = min(seqs), max(seqs)
    form, tick_form = _uint_form(lo), _uint_form(tick)
    if form == len(_UINT_FORMS) or form != _uint_form(hi) or tick_form == len(_UINT_FORMS):
        return None
    return _batch_form(kind, senders, fields, form, tick_form)


@functools.lru_cache(maxsize=256)
def _batch_form(kind: str, senders: tuple[str, ...], fields: tuple[str, ...], form: int,
                tick_form: int) -> BatchForm:
    _, marker, seq_dtype = _UINT_FORMS[form]
    seq_width = np.dtype(seq_dtype).itemsize
    # tick, t and ttl at shared_at, as long as those of any tick of this width
    shared = len(_tick_t_ttl(_UINT_FORMS[tick_form][0] - 1, 0.0, 0.0))
    val_head, names_cb = _value_heads(fields)
    rest = bytearray(seq_width + shared) + val_head
    values_at = []
    for name in names_cb:
        rest += name
        values_at.append(len(rest))
        rest += bytes(8)
    return BatchForm(tuple(_envelope_head(kind, s) + marker for s in senders), seq_dtype,
                     len(rest), seq_width, tuple(values_at),
                     np.frombuffer(bytes(rest), np.uint8))


def batch_tails(form: BatchForm, seqs: list[int], tick: int, t: float, ttl: float,
                columns) -> np.ndarray:
    """Every message's row of a batch of ``form`` (uint8, one row of ``form.width`` bytes a
    message; see BatchForm), built column by column."""
    n = len(seqs)
    rows = np.empty((n, form.width), np.uint8)
    rows[:] = form.rest
    at = form.shared_at
    rows[:, :at] = np.asarray(seqs, form.seq_dtype).view(np.uint8).reshape(n, at)
    shared = _tick_t_ttl(tick, t, ttl)
    rows[:, at:at + len(shared)] = np.frombuffer(shared, np.uint8)
    for start, column in zip(form.values_at, columns, strict=True):
        rows[:, start:start + 8] = np.asarray(column, ">f8").view(np.uint8).reshape(n, 8)
    return rows


def columns_pass(kind: str, fields: tuple[str, ...], columns) -> bool:
    """Whether every value of a batch of ``kind`` messages (``fields``, a column of values
    per field) passes ``decode``'s value checks: a float, finite, within BOUNDS. A process
    checks so the messages it built itself (wire.outputs.OutBatch) without decoding each."""
    if fields != tuple(KINDS[kind].fields):
        return False
    for (_, lo, hi), column in zip(_VALUE_CHECKS[kind], columns, strict=True):
        # at C speed: only floats; their sum finite (no NaN or infinity among them, the
        # bounds being far below overflow), so min and max compare them all
        if column and (set(map(type, column)) != _FLOAT_ONLY
                       or not math.isfinite(sum(column))
                       or min(column) < lo or max(column) > hi):
            return False
    return True


_FLOAT_ONLY = {float}


def batch_passes(kind: str, seqs: list[int], tick: int, t: float, ttl: float,
                 fields: tuple[str, ...], columns) -> bool:
    """Whether every message of a batch (one kind and tick, a sequence number and a row of
    ``columns`` each; wire.outputs.OutBatch) passes ``decode``'s checks, envelope and
    values, so that decoding each would return it as built."""
    return (tick >= 0 and min(seqs, default=0) >= 0 and 0.0 <= t < math.inf and ttl > 0
            and math.isfinite(ttl) and columns_pass(kind, fields, columns))


def decode_or_none(data: bytes | Message | None) -> Message | None:
    """The message of a payload, or None if it is not a valid one (a Message passes as is)."""
    if data is None or isinstance(data, Message):
        return data
    try:
        return decode(data)
    except MessageError:
        return None


_MEMBER_PATTERNS = {
    "eos": {"^(n|r):": {"type": "number"}, "^first$": {"type": "number"}},
    "grid": {f"^({'|'.join(GRID_AREA_FIELDS)}):{_ID.pattern[1:]}": {"type": "number"}},  # id
}


def json_schema(kind: str) -> dict[str, Any]:
    """JSON Schema of one message kind (for MCAP schema records and docs/protocol.md)."""
    spec = KINDS[kind]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"eagc.{kind}", "description": spec.info, "type": "object",
        "required": list(_ENVELOPE), "additionalProperties": False,
        "properties": {
            "v": {"enum": list(READABLE_VERSIONS)}, "kind": {"const": kind}, "from": {"type": "string"},
            "seq": {"type": "integer", "minimum": 0}, "tick": {"type": "integer", "minimum": 0},
            "t": {"type": "number", "minimum": 0}, "ttl": {"type": "number", "exclusiveMinimum": 0},
            "val": {"type": "object", "additionalProperties": False, "required": list(spec.fields),
                    "properties": {f: {"type": "number", "description": u}
                                   for f, u in spec.fields.items()},
                    **({"patternProperties": _MEMBER_PATTERNS[kind]}
                       if kind in _MEMBER_PATTERNS else {})},
        },
    }


class Keys:
    """Every key expression of one run (the layout of docs/protocol.md)."""

    def __init__(self, run_id: str):
        self.run = check_id("run id", run_id)

    def meas(self, gen: str) -> str:
        return key(self.run, "plant", gen, "meas")

    def tie(self, area: str) -> str:
        return key(self.run, "plant", area, "tie")

    def grid(self) -> str:
        return key(self.run, "plant", "grid", "grid")

    def zc(self, gen: str) -> str:
        return key(self.run, "gen", gen, "zc")

    def u(self, gen: str) -> str:
        return key(self.run, "gen", gen, "u")

    def cmd(self, area: str, gen: str) -> str:
        return key(self.run, "area", area, "cmd", target=gen)

    def zr(self, area: str) -> str:
        return key(self.run, "area", area, "zr")

    def us(self, area: str) -> str:
        return key(self.run, "system", "coordinator", "us", target=area)

    def eos(self, process: str) -> str:
        layer, _, ident = process.partition("/")
        return key(self.run, layer, ident or layer, "eos")

    def fate(self, receiver: str, key: str) -> str:
        """Fate record of a message on ``key`` as ``receiver`` saw it."""
        return f"{ROOT}/{self.run}/fate/{receiver}/{relative_key(key)}"

    def clock(self) -> str:
        return key(self.run, "replay", "clock", "clock")

    def all(self) -> str:
        return run_prefix(self.run)


def peek(data: bytes) -> tuple[str, str, int] | None:
    """(kind, sender, seq) of a payload without full validation, or None if it is no envelope.

    For the recorder, which stores every payload verbatim and only needs these to index it.
    """
    try:
        obj = msgpack.unpackb(data, raw=False)
        kind, sender, seq = obj["kind"], obj["from"], obj["seq"]
    except Exception:
        return None
    if not (isinstance(kind, str) and isinstance(sender, str) and isinstance(seq, int)):
        return None
    return kind, sender, seq


@functools.lru_cache(maxsize=4096)
def expected_sender(key_expr: str) -> str | None:
    """The only process allowed to publish on a key (None: any, e.g. fate records)."""
    parts = key_expr.split("/")
    if len(parts) < 5 or parts[0] != ROOT:
        return None
    layer, ident = parts[2], parts[3]
    if layer in ("gen", "area"):
        return f"{layer}/{ident}"
    return {"plant": "plant", "system": "coordinator", "coordinator": "coordinator",
            "recorder": "recorder", "replay": "replay"}.get(layer)
