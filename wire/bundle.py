"""Bundles: several samples of a run carried in one Zenoh put (agent hosts, docs/protocol.md).

A bundle is a msgpack array of ``[key, payload, attachment]`` triples, each exactly the
sample it stands for: the message's own key expression, its payload bytes (as
``wire.protocol.encode`` made them, numbered by its sender) and its attachment (run nonce,
HMAC tag). A receiver files each triple as if it had arrived alone, with every check of
its mailbox; the recorder writes each on its own channel. Only the transport differs:

* ``eagc/<run>/bundle/plant/<host>``: the plant's inputs for the agents on host ``<host>``
  (their meas, their areas' tie), one put per host and tick instead of one per agent;
* ``eagc/<run>/bundle/host/<host>``: what the agents on a host sent while handling one
  delivery: the u for the plant, the messages between agents on the same host (z_c,
  cmd, z_r, us), which the host also hands to their receivers in memory, and their fate
  records; the plant takes the u it subscribes to, the recorder records all. A message
  for a process elsewhere (z_r to a coordinator of its own, ...) is put alone, as is
  everything an agent sends outside a delivery (its first tick, its end of stream).
"""

from __future__ import annotations

import msgpack

from wire.protocol import ROOT, check_id

UNDECODABLE = "undecodable bundle"  # the rejection reason of a payload that is no bundle


class BundleError(ValueError):
    """A payload on a bundle key that is not an array of [key, payload, attachment]."""


def plant_to_host_key(run_id: str, host: str) -> str:
    """Key of the plant's bundle for the agents on host ``host`` (its bare name)."""
    return f"{ROOT}/{check_id('run id', run_id)}/bundle/plant/{check_id('host', host)}"


def host_key(run_id: str, host: str) -> str:
    """Key of the bundles host ``host`` (its bare name) sends."""
    return f"{ROOT}/{check_id('run id', run_id)}/bundle/host/{check_id('host', host)}"


def is_bundle_key(key_expr: str) -> bool:
    parts = key_expr.split("/", 3)
    return len(parts) == 4 and parts[0] == ROOT and parts[2] == "bundle"


def for_plant(key_expr: str) -> bool:
    """A key the plant subscribes to: a generator agent's u (eagc/<run>/gen/<id>/u)."""
    parts = key_expr.split("/")
    return len(parts) == 5 and parts[2] == "gen" and parts[4] == "u"


def only_recorded(key_expr: str) -> bool:
    """A key nobody but the recorder subscribes to: a fate record (eagc/<run>/fate/...)."""
    parts = key_expr.split("/", 3)
    return len(parts) == 4 and parts[2] == "fate"


def pack(items: list[tuple[str, bytes, bytes | None]]) -> bytes:
    """The bundle of ``items`` ((key, payload, attachment), in the order they were sent)."""
    return msgpack.packb([list(i) for i in items], use_bin_type=True)


def unpack(data: bytes) -> list[tuple[str, bytes, bytes | None]]:
    """The (key, payload, attachment) triples of a bundle; BundleError if it is none."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception:  # msgpack raises several unrelated types on garbage
        raise BundleError(UNDECODABLE) from None
    if type(obj) is not list:
        raise BundleError(UNDECODABLE)
    out = []
    for item in obj:
        if not (type(item) is list and len(item) == 3 and type(item[0]) is str
                and type(item[1]) is bytes and (item[2] is None or type(item[2]) is bytes)):
            raise BundleError(UNDECODABLE)
        out.append((item[0], item[1], item[2]))
    return out
