"""Wire protocol: bytes that round-trip, messages rejected with the rule they break."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wire.protocol import (
    BOUNDS,
    KINDS,
    Message,
    MessageError,
    decode,
    encode,
    expected_sender,
    json_schema,
    key,
    run_prefix,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def messages(draw):
    kind = draw(st.sampled_from(sorted(KINDS)))
    return Message(kind=kind, sender=draw(st.sampled_from(["gen/G1", "area/1", "plant", "system"])),
                   seq=draw(st.integers(0, 2**40)), tick=draw(st.integers(0, 2**31)),
                   t=draw(st.floats(0, 1e6)), ttl=draw(st.floats(1e-3, 1e3)),
                   val={f: draw(st.floats(*BOUNDS.get(f, (-1e9, 1e9)))) for f in KINDS[kind].fields})


@given(messages())
def test_round_trip_is_exact(msg):
    data = encode(msg)
    assert decode(data) == msg
    assert encode(decode(data)) == data  # bytes are canonical


@given(st.binary(max_size=300))
def test_garbage_never_escapes_as_other_exception(data):
    try:
        decode(data)
    except MessageError:
        pass


def _payload(**over):
    base = {"v": 1, "kind": "u", "from": "gen/G1", "seq": 3, "tick": 7, "t": 0.14, "ttl": 0.1,
            "val": {"u": 0.001}}
    base.update(over)
    return msgpack.packb(base)


@pytest.mark.parametrize("over,rule", [
    ({"v": 4}, "schema version 4"),
    ({"kind": "zz"}, "unknown kind 'zz'"),
    ({"seq": -1}, "negative seq"),
    ({"t": float("nan")}, "t must be finite"),
    ({"ttl": 0.0}, "ttl finite > 0"),
    ({"val": {"u": float("inf")}}, "value 'u' must be a finite number"),
    ({"val": {"u": "1"}}, "value 'u' must be a finite number"),
    ({"val": {}}, "missing value 'u'"),
    ({"val": {"u": 1.0, "w": 2.0}}, "unknown value 'w'"),
    ({"tick": True}, "field 'tick' must be int"),
    ({"extra": 1}, "unknown field 'extra'"),
    ({"val": {"u": 50.0}}, "value 'u' out of physical bounds"),
])
def test_rejections_name_the_rule(over, rule):
    with pytest.raises(MessageError, match=rule.replace("(", r"\(")):
        decode(_payload(**over))


def test_missing_field_and_non_map():
    with pytest.raises(MessageError, match="missing field 'seq'"):
        decode(msgpack.packb({"v": 1, "kind": "u", "from": "x", "tick": 0, "t": 0.0, "ttl": 1.0,
                              "val": {"u": 0.0}}))
    with pytest.raises(MessageError, match="not a map"):
        decode(msgpack.packb([1, 2, 3]))
    with pytest.raises(MessageError, match="undecodable"):
        decode(b"\xc1")


def test_key_layout_separates_runs():
    k = key("run-a", "gen", "G1", "zc")
    assert k == "eagc/run-a/gen/G1/zc"
    assert key("r1", "area", "1", "cmd", target="G1") == "eagc/r1/area/1/cmd/G1"
    assert run_prefix("run-a") == "eagc/run-a/**"
    for bad in ["a/b", "*", "", "x y", "$x"]:
        with pytest.raises(ValueError):
            key(bad, "gen", "G1", "zc")


def test_json_schema_lists_every_value_field():
    for kind, spec in KINDS.items():
        sch = json_schema(kind)
        assert sch["properties"]["val"]["required"] == list(spec.fields)
        assert sch["properties"]["kind"] == {"const": kind}


def test_protocol_page_tables_are_generated_from_the_schema():
    from pathlib import Path

    from wire.docs import render

    page = (Path(__file__).parents[1] / "docs" / "protocol.md").read_text()
    assert render(page) == page, "regenerate: python -m wire.docs"


def test_expected_senders():
    assert expected_sender("eagc/r/gen/G1/u") == "gen/G1"
    assert expected_sender("eagc/r/area/1/cmd/G1") == "area/1"
    assert expected_sender("eagc/r/plant/G1/meas") == "plant"
    assert expected_sender("eagc/r/system/coordinator/us/1") == "coordinator"
    assert expected_sender("eagc/r/fate/gen/G1/area/1/cmd/G1") is None


def test_mailbox_rejects_and_counts_by_reason():
    import queue

    from wire.mailbox import Mailbox
    from wire.transport import Received

    q: queue.Queue = queue.Queue()
    box = Mailbox(q, timeout_s=0.5)
    k = "eagc/r/gen/G1/u"
    ok = Message("u", "gen/G1", 0, 0, 0.0, 0.04, {"u": 0.0})
    for data in [encode(ok), encode(ok),  # the second is a replay
                 encode(Message("u", "gen/G2", 1, 1, 0.02, 0.04, {"u": 0.0})),  # forged sender
                 b"\x00garbage", encode(ok)[:7], msgpack.packb({"v": 1}),
                 _payload(val={"u": float("nan")})]:
        q.put(Received(k, data, 0, 0))
    box.drain()
    assert box.received == 1 and box.take(k, 0) == ok
    assert box.rejected == {"replayed sequence number": 1, "sender not allowed on key": 1,
                            "undecodable": 2, "missing field": 1, "finite number": 1}


def test_grid_carries_per_area_values_that_round_trip_and_are_checked():
    from wire.protocol import grid_area_values

    val = {"load_p": 0.8, "res_p": 0.16, "energy_residual": 1e-9,
           **grid_area_values({"1": 0.08, "2": -0.08}, {"1": 0.9999, "2": 1.0001})}
    msg = Message("grid", "plant", 4, 4, 0.08, 0.2, val)
    data = encode(msg)
    assert decode(data) == msg and encode(decode(data)) == data
    assert list(msgpack.unpackb(data)["val"])[3:] == ["freq:1", "freq:2", "tie_export:1",
                                                     "tie_export:2"]  # canonical order
    base = {"v": 2, "kind": "grid", "from": "plant", "seq": 0, "tick": 0, "t": 0.0, "ttl": 0.2}
    for bad, rule in [({"omega:1": 1.0}, "unknown value 'omega:1'"),
                      ({"tie_export:a/b": 0.1}, "unknown value 'tie_export:a/b'"),
                      ({"freq:1": 7.0}, "value 'freq:1' out of physical bounds")]:
        with pytest.raises(MessageError, match=rule):
            decode(msgpack.packb({**base, "val": {**val, **bad}}))
    # schema 1 (recordings made before the per-area values) still reads
    old = {**base, "v": 1, "val": {"load_p": 0.8, "res_p": 0.16, "energy_residual": 0.0}}
    assert decode(msgpack.packb(old)).val["load_p"] == 0.8


@given(messages(), st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1))
def test_encode_writes_msgpacks_own_bytes(msg, seq, tick):
    """The assembled encoding is byte for byte msgpack's packing of the envelope map, for
    every integer size and for the member fields of grid and eos messages."""
    val = dict(msg.val)
    if msg.kind == "grid":
        val.update({"freq:B": 1.0, "tie_export:A": -0.5, "freq:A": 0.999})
    if msg.kind == "eos":
        val.update({"n:gen/G1/u": 12.0, "r:stale": 1.0, "first": 3.0})
    msg = msg._replace(seq=seq, tick=tick, val=val)
    from wire.protocol import _FIELD_ORDER, _MEMBER_FIELD
    fields = list(_FIELD_ORDER[msg.kind])
    if (member := _MEMBER_FIELD.get(msg.kind)) is not None:
        fields += sorted(f for f in val if member(f))
    from wire.protocol import SCHEMA_VERSION
    want = msgpack.packb({"v": SCHEMA_VERSION, "kind": msg.kind, "from": msg.sender, "seq": seq,
                          "tick": tick, "t": msg.t, "ttl": msg.ttl,
                          "val": {f: float(val[f]) for f in fields}}, use_bin_type=True)
    assert encode(msg) == want
