"""Floors of the runtime's overhead: a five_bus E-AGC tick's own message pattern with nothing
computed, and the computation with no messages (results go to docs/benchmarks.md).

The overhead targets compare a run with the skeleton of bench/distributed.py: four agents
that answer one meas each, 8 messages a tick in 6 processes. A run sends more, in more
processes, and computes. These floors say how much of the gap is the pattern and how much
is the computation, so what is left is the runtime's own:

  * ``pattern_floor("process_per_agent")``: the processes of an ``eagc run five_bus
    --control eagc`` (plant, four generator agents, two area agents, the coordinator, a
    recorder-like subscriber) sending what they send, with the sizes they send, and nothing
    computed: each tick 4 meas, the grid and 4 u; every 5th tick 2 ties, 4 z_c, 4 commands
    and 2 z_r; every 50th 2 system commands (11.44 a tick, as a recorded run);
  * ``pattern_floor("one_host")``: the same with every agent on one host (``--hosts all``):
    one bundle from the plant to the host, one back, and the grid;
  * ``pattern_floor("host_per_area")``: a host per area (``--hosts per-area``): a bundle
    each way per host, z_r put alone to the coordinator's own process;
  * ``compute_floor()``: the same case's computation with no messages: ``eagc simulate``'s
    in-process loop (plant and every agent's law), per tick (``monolithic``, which
    bench/distributed.py also reports).

The skeleton itself (``skeleton``: a plant-like process, four agents that answer at once, a
recorder-like subscriber) lives here too, with the other baselines that compute nothing.

Lock-step (``gap_s`` 0): ticks as fast as the four u allow; paced (one tick per ``gap_s``):
the latency from the put of each generator's meas to its u at the plant, as a run's
``--latency-log`` measures it (the skeleton measures from the first put of the tick, a
little longer).

Usage: python bench/floors.py [--ticks 3000] [--json OUT]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np
from common import emit  # bench/common.py (scripts run from bench/)

ROOT = "eagc/bench"
GENS, AREAS = 4, 2  # five_bus: G1, G2 in area 1; G4, G5 in area 2
AREA_EVERY, SYSTEM_EVERY = 5, 50  # ticks (five_bus E-AGC: 0.1 s and 1 s at 20 ms)
SIZE = {"meas": 123, "grid": 199, "tie": 99, "u": 76, "zc": 114, "cmd": 80, "zr": 176,
        "us": 96}  # bytes: mean payloads of a recorded five_bus E-AGC run


def payload(kind: str, k: int) -> bytes:
    """A payload of ``kind``'s size carrying its tick."""
    return struct.pack("<I", k) + b"x" * (SIZE[kind] - 4)


def tick_of(data: bytes) -> int:
    return struct.unpack_from("<I", data)[0]


def area_of(g: int) -> int:
    return g * AREAS // GENS


class _Ignore:
    """Takes a sample and drops it (an input a process receives and does nothing with)."""

    def put(self, item) -> None:
        pass


def _agent(endpoint: str, role: str, index: int, lifetime_s: float, express: bool) -> None:
    """A generator agent, an area agent or the coordinator answering what it receives as
    its counterpart in a run does, with payloads of the run's sizes."""
    from wire.transport import Node

    with Node(endpoint, "bench", f"{role}{index}", express=express) as node:
        lock, seen = threading.Lock(), {}

        def arrived(k: int, needed: int) -> bool:
            """Count an input of tick k; True when the ``needed``-th arrives."""
            with lock:
                seen[k] = seen.get(k, 0) + 1
                return seen[k] == needed

        class _Gen:
            def put(self, item) -> None:
                k = tick_of(item.payload)
                node.put_bytes(f"{ROOT}/gen/{index}/u", payload("u", k))
                if k % AREA_EVERY == 0:
                    node.put_bytes(f"{ROOT}/gen/{index}/zc", payload("zc", k))

        class _Area:  # tie(k) and both z_c(k): the commands and z_r
            def put(self, item) -> None:
                k = tick_of(item.payload)
                if arrived(k, 1 + GENS // AREAS):
                    for g in range(GENS):
                        if area_of(g) == index:
                            node.put_bytes(f"{ROOT}/area/{index}/cmd/{g}", payload("cmd", k))
                    node.put_bytes(f"{ROOT}/area/{index}/zr", payload("zr", k))

        class _Coordinator:  # every area's z_r(k) at a system tick: the system commands
            def put(self, item) -> None:
                k = tick_of(item.payload)
                if k % SYSTEM_EVERY == 0 and arrived(k, AREAS):
                    for a in range(AREAS):
                        node.put_bytes(f"{ROOT}/system/us/{a}", payload("us", k))

        if role == "gen":
            node.subscribe(f"{ROOT}/plant/{index}/meas", _Gen())  # type: ignore[arg-type]
            node.subscribe(f"{ROOT}/area/{area_of(index)}/cmd/{index}", _Ignore())  # type: ignore[arg-type]
        elif role == "area":
            node.subscribe(f"{ROOT}/plant/{index}/tie", _Area())  # type: ignore[arg-type]
            for g in range(GENS):
                if area_of(g) == index:
                    node.subscribe(f"{ROOT}/gen/{g}/zc", _Area())  # type: ignore[arg-type]
            node.subscribe(f"{ROOT}/system/us/{index}", _Ignore())  # type: ignore[arg-type]
        else:
            node.subscribe(f"{ROOT}/area/*/zr", _Coordinator())  # type: ignore[arg-type]
        time.sleep(lifetime_s)


def _host(endpoint: str, name: str, lifetime_s: float, express: bool) -> None:
    """Agents on one host: the plant's bundle in, one bundle out with what they send while
    handling it (their u; at area ticks their z_c, commands and z_r; at system ticks, with
    the coordinator, the system commands), as ``--hosts all`` (host 'all') or
    ``--hosts per-area`` (host 'a<area>': that area's agent and its generators'; z_r is put
    alone, to the coordinator's process)."""
    from wire.bundle import pack, unpack
    from wire.transport import Node

    areas = range(AREAS) if name == "all" else [int(name[1:])]
    gens = [g for g in range(GENS) if area_of(g) in areas]
    with Node(endpoint, "bench", f"host{name}", express=express) as node:

        class _Bundle:
            def put(self, item) -> None:
                k = tick_of(unpack(item.payload)[0][1])
                out = [(f"{ROOT}/gen/{g}/u", payload("u", k), None) for g in gens]
                if k % AREA_EVERY == 0:
                    out += [(f"{ROOT}/gen/{g}/zc", payload("zc", k), None) for g in gens]
                    out += [(f"{ROOT}/area/{area_of(g)}/cmd/{g}", payload("cmd", k), None)
                            for g in gens]
                    zr = [(f"{ROOT}/area/{a}/zr", payload("zr", k)) for a in areas]
                    if name == "all":
                        out += [(key, d, None) for key, d in zr]
                if name == "all" and k % SYSTEM_EVERY == 0:
                    out += [(f"{ROOT}/system/us/{a}", payload("us", k), None) for a in areas]
                node.put_bytes(f"{ROOT}/bundle/host/{name}", pack(out))
                if name != "all" and k % AREA_EVERY == 0:
                    for key, d in zr:
                        node.put_bytes(key, d)

        node.subscribe(f"{ROOT}/bundle/plant/{name}", _Bundle())  # type: ignore[arg-type]
        if name != "all":
            for a in areas:
                node.subscribe(f"{ROOT}/system/us/{a}", _Ignore())  # type: ignore[arg-type]
        time.sleep(lifetime_s)


def _recorder(endpoint: str, lifetime_s: float, express: bool) -> None:
    """Subscribes to everything, like the recorder (same scheduling class), stores nothing."""
    from recordings.recorder import yield_cpu_to_control
    from wire.transport import Node

    yield_cpu_to_control()
    with Node(endpoint, "bench", "recorder", express=express) as node:
        node.subscribe(f"{ROOT}/**")
        time.sleep(lifetime_s)


def _skeleton_agent(endpoint: str, i: int, lifetime_s: float, express: bool) -> None:
    """An agent that does no work: answers meas(k) on its key with a payload of u's size."""
    from wire.transport import Node

    with Node(endpoint, "bench", f"agent{i}", express=express) as node:

        class _Reply:
            def put(self, item) -> None:
                node.put_bytes(f"eagc/bench/gen/{i}/u", item.payload[:60])

        node.subscribe(f"eagc/bench/plant/{i}/meas", _Reply())  # type: ignore[arg-type]
        time.sleep(lifetime_s)


def skeleton(n_agents: int = 4, ticks: int = 3000, gap_s: float = 0.0) -> dict:
    """Baseline: the message pattern of a five_bus tick with nothing computed. A plant-like
    process puts one 110-byte meas to each of ``n_agents`` agent processes, which answer at
    once; a recorder-like process subscribes to all. Lock-step (``gap_s`` 0): ticks as fast
    as the replies allow, the floor of the tick loop; paced (one tick per ``gap_s``): the
    latency from the first put to each reply, the floor of meas(k) -> u(k) in real time.
    Puts are batched in lock-step and express when paced, as in the runs."""
    import multiprocessing as mp
    import threading as th

    from wire.transport import Node, free_tcp_endpoint, open_router

    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    ctx = mp.get_context("spawn")
    life, express = 20.0 + ticks * max(gap_s, 0.003), gap_s > 0
    procs = [ctx.Process(target=_skeleton_agent, args=(endpoint, i, life, express), daemon=True)
             for i in range(n_agents)]
    procs.append(ctx.Process(target=_recorder, args=(endpoint, life, express),
                             daemon=True))
    for p in procs:
        p.start()
    cond = th.Condition()
    state = {"got": 0, "t0": 0.0}
    latency: list[float] = []

    class _Replies:
        def put(self, item) -> None:
            with cond:
                latency.append((time.perf_counter() - state["t0"]) * 1e6)
                state["got"] += 1
                if state["got"] >= n_agents:
                    cond.notify()

    try:
        with Node(endpoint, "bench", "plant", express=express) as node:
            node.subscribe("eagc/bench/gen/*/u", _Replies())  # type: ignore[arg-type]
            payload = b"x" * 110

            def tick(_k: int, timeout: float) -> bool:
                with cond:
                    state["got"], state["t0"] = 0, time.perf_counter()
                for i in range(n_agents):
                    node.put_bytes(f"eagc/bench/plant/{i}/meas", payload)
                with cond:
                    return cond.wait_for(lambda: state["got"] >= n_agents, timeout)

            deadline = time.monotonic() + 30.0
            while not tick(0, 0.2):  # until every agent answers
                if time.monotonic() > deadline:
                    raise RuntimeError("skeleton agents did not come up")
            for _ in range(50):  # warm up
                tick(0, 1.0)
            latency.clear()
            loop, _ = timed_ticks(tick, 0, ticks, gap_s)
    finally:
        for p in procs:
            p.kill()
        router.close()
    return {"agents": n_agents, **tick_figures(latency, loop, ticks, gap_s)}


def pattern_floor(placement: str = "process_per_agent", ticks: int = 3000,
                  gap_s: float = 0.0) -> dict:
    """A five_bus E-AGC run's message pattern with nothing computed (see the module), with
    one process per agent or on hosts; lock-step per-tick time or (paced) the latency from
    the put of each generator's meas to its u at the plant."""
    from wire.bundle import pack, unpack
    from wire.transport import Node, free_tcp_endpoint, open_router

    hosts = {"one_host": ["all"], "host_per_area": [f"a{a}" for a in range(AREAS)]
             }.get(placement, [])
    hosted = bool(hosts)
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    ctx = mp.get_context("spawn")
    life, express = 20.0 + ticks * max(gap_s, 0.004), gap_s > 0
    if hosted:
        procs = [ctx.Process(target=_host, args=(endpoint, h, life, express), daemon=True)
                 for h in hosts]
        if placement == "host_per_area":
            procs.append(ctx.Process(target=_agent, args=(endpoint, "coordinator", 0, life,
                                                          express), daemon=True))
    else:
        procs = [ctx.Process(target=_agent, args=(endpoint, role, i, life, express), daemon=True)
                 for role, n in (("gen", GENS), ("area", AREAS), ("coordinator", 1))
                 for i in range(n)]
    procs.append(ctx.Process(target=_recorder, args=(endpoint, life, express), daemon=True))
    for p in procs:
        p.start()
    cond = threading.Condition()
    state = {"got": 0, "k": -1}
    put_at = [0.0] * GENS  # when each generator's meas of the tick was put
    latency: list[float] = []

    class _U:
        def put(self, item) -> None:
            now = time.perf_counter()
            if hosted:
                us = [(int(key.split("/")[3]), d) for key, d, _ in unpack(item.payload)
                      if key.endswith("/u")]
            else:
                us = [(int(item.key.split("/")[3]), item.payload)]
            with cond:
                if tick_of(us[0][1]) != state["k"]:
                    return
                latency.extend((now - put_at[g]) * 1e6 for g, _ in us)
                state["got"] += len(us)
                if state["got"] >= GENS:
                    cond.notify()

    try:
        with Node(endpoint, "bench", "plant", express=express) as node:
            if hosted:
                node.subscribe(f"{ROOT}/bundle/host/*", _U())  # type: ignore[arg-type]
            else:
                node.subscribe(f"{ROOT}/gen/*/u", _U())  # type: ignore[arg-type]

            def inputs(k: int) -> None:
                area_tick = k % AREA_EVERY == 0
                ties = [(a, f"{ROOT}/plant/{a}/tie", payload("tie", k)) for a in range(AREAS)
                        ] if area_tick else []
                meas = [(area_of(g), f"{ROOT}/plant/{g}/meas", payload("meas", k))
                        for g in range(GENS)]
                if hosted:  # one bundle per host: its generators' meas, its areas' ties
                    for h in hosts:
                        for g in range(GENS):
                            if h == "all" or area_of(g) == int(h[1:]):
                                put_at[g] = time.perf_counter()
                        node.put_bytes(f"{ROOT}/bundle/plant/{h}", pack([
                            (key, d, None) for a, key, d in meas + ties
                            if h == "all" or a == int(h[1:])]))
                    return
                for g, (_, key, d) in enumerate(meas):
                    put_at[g] = time.perf_counter()
                    node.put_bytes(key, d)
                if not express:  # lock-step: the ties with the meas; paced: once the u are in
                    for _, key, d in ties:
                        node.put_bytes(key, d)

            def tick(k: int, timeout: float) -> bool:
                with cond:
                    state["got"], state["k"] = 0, k
                inputs(k)
                if not express:  # lock-step: the grid while the agents work
                    node.put_bytes(f"{ROOT}/plant/grid", payload("grid", k))
                with cond:
                    done = cond.wait_for(lambda: state["got"] >= GENS, timeout)
                if express:
                    if not hosted and k % AREA_EVERY == 0:
                        for a in range(AREAS):
                            node.put_bytes(f"{ROOT}/plant/{a}/tie", payload("tie", k))
                    node.put_bytes(f"{ROOT}/plant/grid", payload("grid", k))
                return done

            k, deadline = 0, time.monotonic() + 30.0
            while not tick(k, 0.2):  # until every agent answers
                k += 1
                if time.monotonic() > deadline:
                    raise RuntimeError("pattern agents did not come up")
            first = SYSTEM_EVERY * (k // SYSTEM_EVERY + 2)  # after a warm-up, a system tick
            for k in range(first - SYSTEM_EVERY, first):
                tick(k, 1.0)
            latency.clear()
            loop, missed = timed_ticks(tick, first, ticks, gap_s)
    finally:
        for p in procs:
            p.kill()
        router.close()
    if missed:  # a floor that lost answers is no floor
        raise RuntimeError(f"pattern floor ({placement}): {missed} of {ticks} ticks unanswered")
    return {"placement": placement, "processes": len(procs) + 1,
            **tick_figures(latency, loop, ticks, gap_s)}


def timed_ticks(tick, first: int, ticks: int, gap_s: float) -> tuple[float, int]:
    """``tick(k, timeout)`` for k = first .. first + ticks - 1, one every ``gap_s`` (0: back
    to back): the wall seconds they took and how many went unanswered."""
    t0, missed = time.perf_counter(), 0
    for k in range(first, first + ticks):
        if gap_s:
            time.sleep(gap_s)
        missed += not tick(k, 1.0)
    return time.perf_counter() - t0, missed


def tick_figures(latency: list[float], loop_s: float, ticks: int, gap_s: float) -> dict:
    """The latencies' percentiles (us) and, lock-step, the time a tick (ms)."""
    lat = np.array(latency)
    out = {"ticks": ticks, "unit": "us",
           **{f"p{p}": round(float(np.percentile(lat, p)), 1) for p in (50, 90, 99)}}
    if not gap_s:
        out["per_tick_ms"] = round(1e3 * loop_s / ticks, 3)
    return out


def monolithic(case_name: str, control: str, duration: float, repeat: int) -> float:
    """Best wall seconds of ``repeat`` in-process runs (``eagc simulate``'s loop), after a
    warm-up."""
    from eagc.simulate import simulate
    from topology import load_case

    case = load_case(case_name)
    simulate(case, control, 1.0)  # warm-up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        simulate(case, control, duration)
        best = min(best, time.perf_counter() - t0)
    return float(best)


def compute_floor(duration: float = 60.0, repeat: int = 3) -> dict:
    """five_bus E-AGC in process (``eagc simulate``'s loop: the plant and every agent's law,
    no messages): the best per-tick time of ``repeat`` runs."""
    best = monolithic("five_bus", "eagc", duration, repeat)
    return {"per_tick_ms": round(1e3 * best / round(duration / 0.02), 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    res: dict = {"machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg()}}
    steps = [("compute", compute_floor),  # first: before this process opens any session
             ("skeleton_lockstep", lambda: skeleton(4, args.ticks)),
             *((f"pattern_{p}_lockstep", lambda p=p: pattern_floor(p, args.ticks))
               for p in ("process_per_agent", "host_per_area", "one_host")),
             ("skeleton_paced", lambda: skeleton(4, 1000, 0.02)),
             ("pattern_process_per_agent_paced",
              lambda: pattern_floor("process_per_agent", 1000, 0.02))]
    for name, measure in steps:
        print(f"floors: {name} ...", file=sys.stderr, flush=True)
        res[name] = measure()
        print(f"floors: {name}: {res[name]}", file=sys.stderr, flush=True)
    return emit(res, args.json)


if __name__ == "__main__":
    sys.exit(main())
