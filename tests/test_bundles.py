"""Bundles (wire.bundle): several samples in one put between the plant and agent hosts.

The format round-trips and rejects what is not a bundle; a hosted run that receives
garbage and forged messages on its bundle keys keeps running, each receiver rejects and
counts what it got as it would have alone, and its outputs equal a clean run's.
"""

from __future__ import annotations

import subprocess
import sys

import msgpack
import pytest
from conftest import payloads_by_channel

from eagc.inprocess import record_in_process
from recordings.report import load_run, run_summary
from topology import load_case
from wire.bundle import BundleError, host_key, is_bundle_key, pack, plant_to_host_key, unpack
from wire.protocol import Keys, Message, encode
from wire.transport import Node, free_tcp_endpoint, open_router


def test_a_bundle_round_trips_and_what_is_no_bundle_is_rejected():
    items = [("eagc/r/gen/G1/u", b"\x81\xa1u\x00", b"nonce"), ("eagc/r/gen/G2/u", b"", None)]
    assert unpack(pack(items)) == items
    assert unpack(pack([])) == []
    for bad in (b"", b"\xc1", msgpack.packb({"a": 1}), msgpack.packb([["k", b"x"]]),
                msgpack.packb([[1, b"x", None]]), msgpack.packb([["k", "text", None]]),
                msgpack.packb([["k", b"x", 5]]), msgpack.packb([["k", b"x", None, None]])):
        with pytest.raises(BundleError):
            unpack(bad)
    assert is_bundle_key(host_key("r", "area1")) and is_bundle_key(plant_to_host_key("r", "a"))
    assert not is_bundle_key(Keys("r").u("G1"))


NONCE = "0123456789abcdef"


def test_a_hosted_run_survives_garbage_and_forgeries_on_its_bundle_keys(tmp_path):
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    duration = "10"
    proc = subprocess.Popen([sys.executable, "-m", "eagc.cli", "run", "five_bus", "--duration",
                             duration, "--run-id", "bundled", "--connect", endpoint, "--hosts",
                             "per-area", "--out", str(tmp_path / "run"), "--quiet",
                             "--run-nonce", NONCE], stderr=subprocess.PIPE, text=True)
    keys = Keys("bundled")
    forged_meas = encode(Message("meas", "gen/G2", 0, 3, 0.06, 0.2,
                                 {"omega": 1.0, "p_e": 9.0, "p_m": 0.0, "valve": 0.0}))
    forged_u = encode(Message("u", "gen/G2", 0, 3, 0.06, 0.2, {"u": 5.0}))
    nonce = bytes.fromhex(NONCE)
    try:
        with Node(endpoint, "bundled", "attacker", nonce=NONCE) as node:
            node.subscribe(keys.grid()).get(timeout=120)  # the plant is ticking
            for _ in range(20):
                for key in (plant_to_host_key("bundled", "area1"), host_key("bundled", "area1")):
                    node.put_bytes(key, b"\xc1 no bundle")
                # well-formed bundles with what the receivers must reject: another sender
                # on G1's meas, garbage on it, a u for G1 from G2
                node.put_bytes(plant_to_host_key("bundled", "area1"), pack(
                    [(keys.meas("G1"), forged_meas, nonce), (keys.meas("G1"), b"\xc1", nonce)]))
                node.put_bytes(host_key("bundled", "area1"),
                               pack([(keys.u("G1"), forged_u, nonce)]))
        _, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        assert "Traceback" not in err
        assert "host/area1: rejected 20 undecodable bundle" in err
    finally:
        if proc.poll() is None:
            proc.kill()
        router.close()
    s = run_summary(load_run(tmp_path / "run" / "run.mcap"))
    rejected = s["messages"]["rejected_by_receivers"]
    assert rejected["gen/G1"] == {"sender not allowed on key": 20, "undecodable": 20}
    assert rejected["plant"] == {"undecodable bundle": 20, "sender not allowed on key": 20}
    # the outputs are those of a run without the hostile input
    clean = tmp_path / "clean.mcap"
    record_in_process(load_case("five_bus"), "eagc", clean, float(duration), run_id="bundled")
    for prefix in ("eagc/bundled/gen/", "eagc/bundled/area/"):
        a = payloads_by_channel(tmp_path / "run" / "run.mcap", prefix, skip_eos=True)
        b = payloads_by_channel(clean, prefix, skip_eos=True)
        assert set(a) == set(b), prefix
        for k in a:  # the recorder keeps the forged u too, on the channel it came on
            assert [d for d in a[k] if d != forged_u] == b[k], k
