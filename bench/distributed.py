"""Benchmarks of the distributed runtime (results go to docs/benchmarks.md).

  * five_bus E-AGC lock-step, every process separate, 60 s: wall time, start-up, tick loop,
    with the monolithic run (``eagc simulate``'s vectorised loop) measured in the same run;
  * real time at speed 1, --repeat runs: latency from the put of a generator's meas(k) to
    its u(k) reaching the plant, its distribution over all runs and each run's p50 and p99
    (histogram figure docs/figures/latency_realtime.png);
  * the floor of both on this machine: the skeleton of a five_bus tick (bench/floors.py:
    one plant-like process, four agents that answer at once, a recorder-like subscriber),
    lock-step
    and paced at 20 ms, through the same transport, with nothing computed; and paced, the
    run's own message pattern with nothing computed (bench/floors.py);
  * ieee39 with one process per generator agent: wall time and memory per process
    (peak RSS and PSS, read from /proc while the run goes).

Usage: python bench/distributed.py [--repeat 2] [--json OUT] [--figure PNG]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from common import EAGC, checkout_env, emit  # bench/common.py (scripts run from bench/)
from floors import monolithic, pattern_floor, skeleton  # bench/floors.py

ROOT = Path(__file__).resolve().parent.parent


def lockstep(case_name: str, control: str, duration: float, repeat: int,
             extra: tuple[str, ...] = ()) -> dict:
    """`eagc run` lock-step: total wall, start-up (launch to first recorded message), tick loop
    (first to last recorded message) and the end (summary, exits); best of N, with every
    run's wall time and their median. ``extra``: more options (e.g. ``--hosts all``)."""
    from recordings.mcapio import iter_messages

    best: dict = {}
    walls: list[float] = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as d:
            t0_ns = time.time_ns()
            t0 = time.perf_counter()
            subprocess.run([*EAGC, "run", case_name, "--control", control, "--duration",
                            str(duration), "--out", d, "--quiet", *extra], check=True,
                           env=checkout_env())
            total = time.perf_counter() - t0
            walls.append(round(total, 3))
            times = [lt for _, _, lt, *_ in iter_messages(Path(d) / "run.mcap")]
            loop = (max(times) - min(times)) / 1e9
            startup = (min(times) - t0_ns) / 1e9
            if not best or total < best["wall_s"]:
                best = {"wall_s": round(total, 3), "startup_s": round(startup, 3),
                        "loop_s": round(loop, 3), "end_s": round(total - startup - loop, 3),
                        "messages": len(times),
                        "per_tick_ms": round(1e3 * loop / round(duration / 0.02), 3)}
    return {**best, "median_wall_s": round(float(np.median(walls)), 3), "runs_wall_s": walls}


def realtime_latency(duration: float, repeat: int, figure: Path | None) -> dict:
    """Real-time five_bus E-AGC at speed 1, ``repeat`` runs; the plant logs every u(k)'s
    latency. The percentiles are of all runs' samples together, with each run's p50 and
    p99 (the VM's wake-up latency wanders between runs)."""
    runs = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as d:
            log = Path(d) / "latency.json"
            subprocess.run([*EAGC, "run", "five_bus", "--control", "eagc", "--clock",
                            "realtime", "--duration", str(duration), "--out", d, "--quiet",
                            "--latency-log", str(log)], check=True, env=checkout_env())
            runs.append(np.array(json.loads(log.read_text())["samples"]))
    lat = np.concatenate(runs)
    pct = {f"p{p}": round(float(np.percentile(lat, p)), 1) for p in (50, 90, 99, 99.9)}
    out = {"samples": int(lat.size), "runs": repeat, "unit": "us", **pct,
           "max": round(float(lat.max()), 1), "mean": round(float(lat.mean()), 1),
           "runs_p50": [round(float(np.percentile(r, 50)), 1) for r in runs],
           "runs_p99": [round(float(np.percentile(r, 99)), 1) for r in runs]}
    if figure is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.ticker import NullFormatter

        fig, ax = plt.subplots(figsize=(7, 3.6))
        bins = np.logspace(np.log10(max(lat.min(), 10.0)), np.log10(lat.max()), 60)
        ax.hist(lat, bins=bins, color="tab:blue")
        ax.set_xscale("log")
        ticks = [t for t in (100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000)
                 if bins[0] <= t <= bins[-1]]
        ax.set_xticks(ticks, [f"{t / 1000:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(NullFormatter())
        for p, style in (("p50", "-"), ("p99", "--")):
            ax.axvline(out[p], color="k", ls=style, lw=1, label=f"{p} = {out[p] / 1000:.2f} ms")
        ax.axvline(1000, color="tab:green", ls=":", label="p50 target 1 ms")
        ax.axvline(5000, color="tab:red", ls=":", label="p99 target 5 ms")
        ax.set_xlabel("a generator's meas(k) put → its u(k) at the plant (ms)")
        ax.set_ylabel("messages")
        ax.set_title(f"five_bus E-AGC, real time x1, {repeat} runs of {duration:g} s: "
                     f"{lat.size} u messages, 9 processes, loopback", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(figure, dpi=120)
        plt.close(fig)
    return out


def _echo(endpoint: str) -> None:
    """Baseline peer: publishes back every payload it receives."""
    from wire.transport import Node

    with Node(endpoint, "bench", "echo", express=True) as node:
        node.subscribe("eagc/bench/ping", _Echo(node))
        time.sleep(60)


class _Echo:
    def __init__(self, node):
        self.node = node

    def put(self, item) -> None:
        self.node.put_bytes("eagc/bench/pong", item.payload)


def bare_round_trip(n: int = 400, gap_s: float = 0.02) -> dict:
    """Baseline: a 100-byte Zenoh round trip between two idle processes (one ping per
    ``gap_s``, as a tick), the floor of meas -> agent -> u (two hops)."""
    import multiprocessing as mp
    import queue

    from wire.transport import Node, free_tcp_endpoint, open_router

    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    proc = mp.get_context("spawn").Process(target=_echo, args=(endpoint,), daemon=True)
    proc.start()
    try:
        with Node(endpoint, "bench", "ping", express=True) as node:
            q = node.subscribe("eagc/bench/pong")
            for _ in range(300):  # until the echo is up
                node.put_bytes("eagc/bench/ping", b"x")
                try:
                    q.get(timeout=0.1)
                    break
                except queue.Empty:
                    continue
            rtt = []
            for _ in range(n):
                time.sleep(gap_s)
                t0 = time.perf_counter()
                node.put_bytes("eagc/bench/ping", b"x" * 100)
                try:
                    q.get(timeout=1.0)
                except queue.Empty:
                    continue
                rtt.append((time.perf_counter() - t0) * 1e6)
    finally:
        proc.kill()
        router.close()
    r = np.array(rtt)
    return {"samples": int(r.size), "unit": "us",
            **{f"p{p}": round(float(np.percentile(r, p)), 1) for p in (50, 99)}}


def _memory_of(pid: int) -> tuple[int, int]:
    """(peak RSS, current PSS) of a process in kB (0, 0 once it is gone)."""
    try:
        hwm = re.search(r"VmHWM:\s+(\d+)", Path(f"/proc/{pid}/status").read_text())
        pss = re.search(r"Pss:\s+(\d+)", Path(f"/proc/{pid}/smaps_rollup").read_text())
    except OSError:
        return 0, 0
    return (int(hwm.group(1)) if hwm else 0), (int(pss.group(1)) if pss else 0)


def ieee39_memory(duration: float) -> dict:
    """One process per generator agent on ieee39: wall time, peak RSS and PSS per process."""
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        proc = subprocess.Popen([*EAGC, "run", "ieee39", "--control", "eagc", "--duration",
                                 str(duration), "--out", d], stderr=subprocess.PIPE, text=True,
                                env=checkout_env())
        names: dict[int, str] = {}
        peak: dict[int, list[int]] = {}

        def read_names() -> None:
            for line in proc.stderr:
                m = re.match(r"eagc run: started (\S+) \(pid (\d+)\)", line)
                if m:
                    names[int(m.group(2))] = m.group(1)

        reader = threading.Thread(target=read_names, daemon=True)
        reader.start()
        while proc.poll() is None:
            for pid in list(names):
                hwm, pss = _memory_of(pid)
                old = peak.setdefault(pid, [0, 0])
                peak[pid] = [max(old[0], hwm), max(old[1], pss)]
            time.sleep(0.1)
        wall = time.perf_counter() - t0
        reader.join(1.0)
        summary = json.loads((Path(d) / "summary.json").read_text())
    by_role: dict[str, list[tuple[int, int]]] = {}
    for pid, (hwm, pss) in peak.items():
        role = names[pid].split("/")[0]
        by_role.setdefault(role, []).append((hwm, pss))
    roles = {r: {"processes": len(v), "peak_rss_mb": round(max(h for h, _ in v) / 1024, 1),
                 "pss_mb": round(max(p for _, p in v) / 1024, 1)} for r, v in by_role.items()}
    return {"duration_s": duration, "wall_s": round(wall, 2), "processes": len(peak),
            "total_pss_mb": round(sum(p for _, p in peak.values()) / 1024, 1),
            "by_role": roles, "messages": summary["messages"]["recorded"],
            "complete": summary["messages"]["complete"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=ROOT / "docs/figures/latency_realtime.png")
    args = ap.parse_args()
    res: dict = {"machine": {"cpus": os.cpu_count()}}
    mono = monolithic("five_bus", "eagc", 60.0, args.repeat)
    ls = lockstep("five_bus", "eagc", 60.0, args.repeat)
    ls["monolithic_s"] = round(mono, 3)
    ls["ratio_to_monolithic"] = round(ls["wall_s"] / mono, 2)
    floor = skeleton(4, 3000)
    ls["skeleton_per_tick_ms"] = floor["per_tick_ms"]
    ls["ratio_per_tick_to_skeleton"] = round(ls["per_tick_ms"] / floor["per_tick_ms"], 2)
    res["five_bus_eagc_60s_lockstep"] = ls
    print(f"lock-step five_bus 60 s: {ls}", file=sys.stderr)
    lat = realtime_latency(20.0, args.repeat, args.figure)
    base = bare_round_trip()
    lat["baseline_bare_round_trip"] = base
    lat["ratio_p50_to_bare_round_trip"] = round(lat["p50"] / base["p50"], 2)
    paced = skeleton(4, 1000, 0.02)
    lat["baseline_skeleton_paced"] = paced
    lat["ratio_p50_to_skeleton"] = round(lat["p50"] / paced["p50"], 2)
    # the run's own message pattern, nothing computed (bench/floors.py), and the skeleton again
    pattern = pattern_floor("process_per_agent", 1000, 0.02)
    again = skeleton(4, 1000, 0.02)
    lat["floor_pattern_paced"] = pattern
    lat["floor_pattern_ratio_p50_to_skeleton"] = round(
        pattern["p50"] / ((paced["p50"] + again["p50"]) / 2), 2)
    lat["ratio_p50_to_pattern"] = round(lat["p50"] / pattern["p50"], 2)
    res["realtime_latency_five_bus_20s"] = lat
    print(f"real-time latency: {lat}", file=sys.stderr)
    res["ieee39_eagc_10s_lockstep"] = ieee39_memory(10.0)
    print(f"ieee39: {res['ieee39_eagc_10s_lockstep']}", file=sys.stderr)
    return emit(res, args.json)


if __name__ == "__main__":
    sys.exit(main())
