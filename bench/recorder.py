"""Recorder throughput: one process publishes N messages of the run's message mix as fast as
Zenoh lets it (reliable, congestion control BLOCK), the recorder process writes them to MCAP;
the rate is what the recorder wrote per second of its own log time, and every message must
be in the file. Also: size of a 60 s five_bus E-AGC recording and the time ``report`` takes.

Usage: python bench/recorder.py [--messages 100000] [--json OUT]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

from common import EAGC, checkout_env, emit  # bench/common.py (scripts run from bench/)

from recordings.mcapio import iter_messages
from recordings.recorder import main as recorder_main
from wire.process import run_process, wait_for_peers
from wire.protocol import Keys, Message, encode
from wire.runconf import RunConfig
from wire.transport import Node, free_tcp_endpoint, open_router

MIX = [("meas", {"omega": 1.0, "p_e": 0.2, "p_m": 0.0, "valve": 0.0}), ("u", {"u": 1e-3}),
       ("tie", {"tie_export": 0.08, "freq": 1.0}), ("grid", {"load_p": 0.8, "res_p": 0.16,
                                                            "energy_residual": 0.0}),
       ("zc", {"z_c": 0.01, "v_applied": 0.02}), ("cmd", {"v_up": 0.01})]


def publisher(conf: RunConfig, n: int) -> int:
    keys = Keys(conf.run_id)
    key_of = {"meas": keys.meas("G1"), "u": keys.u("G1"), "tie": keys.tie("1"),
              "grid": keys.grid(), "zc": keys.zc("G1"), "cmd": keys.cmd("1", "G1")}
    with Node(conf.endpoint, conf.run_id, "bench", nonce=conf.run_nonce) as node:
        node.announce()
        wait_for_peers(node, ["recorder"])
        seq: dict[str, int] = {}
        for i in range(n):
            kind, val = MIX[i % len(MIX)]
            key = key_of[kind]
            s = seq.get(key, 0)
            seq[key] = s + 1
            node.put_bytes(key, encode(Message(kind, "bench", s, i, i * 0.02, 0.04, val)))
        node.put(keys.eos("bench"), Message("eos", "bench", 0, 0, 0.0, 1.0,
                                            {"messages": float(n)}))
    return 0


def throughput(n: int) -> dict:
    ep = free_tcp_endpoint()
    router = open_router(ep)
    conf = RunConfig(case="five_bus", control="eagc", run_id="bench", endpoint=ep)
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        rec = ctx.Process(target=run_process, args=("recorder", recorder_main, conf, str(path),
                                                    ["bench"]))
        pub = ctx.Process(target=run_process, args=("bench", publisher, conf, n))
        rec.start()
        pub.start()
        t0 = time.perf_counter()
        pub.join()
        rec.join()
        wall = time.perf_counter() - t0
        times = [lt for key, _, lt, _, _ in iter_messages(path) if not key.endswith("/eos")]
        size = path.stat().st_size
    router.close()
    span = (max(times) - min(times)) / 1e9
    return {"published": n, "recorded": len(times), "lost": n - len(times),
            "rate_msgs_per_s": round(len(times) / span), "wall_s": round(wall, 2),
            "file_mb": round(size / 1e6, 2)}


def recording_size_and_report() -> dict:
    from recordings.report import load_run, run_summary

    with tempfile.TemporaryDirectory() as d:
        import subprocess

        subprocess.run([*EAGC, "run", "five_bus", "--control", "eagc",
                        "--duration", "60", "--out", d, "--quiet"], check=True, env=checkout_env())
        path = Path(d) / "run.mcap"
        size = path.stat().st_size
        t0 = time.perf_counter()
        summary = run_summary(load_run(path))
        report_s = time.perf_counter() - t0
    return {"five_bus_eagc_60s_mcap_mb": round(size / 1e6, 2),
            "messages": summary["messages"]["recorded"], "report_s": round(report_s, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=100_000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    out = {"throughput": throughput(args.messages), "recording": recording_size_and_report()}
    return emit(out, args.json)


if __name__ == "__main__":
    sys.exit(main())
