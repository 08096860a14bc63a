"""The plant process: a thin shell around :class:`plant_sim.logic.PlantLogic`.

Each generator's agent gets only its own measurements (``meas``); each area's agent only its
tie-line and frequency measurement (``tie``). Controls are applied with zero-order hold.
Lock-step: tick k+1 is computed only when every live generator agent's u(k) has arrived;
at the tick a faulted agent is restarted, the plant waits for it to be back. Real time:
ticks are paced by the wall clock (``speed`` times faster); after publishing tick k the
plant waits for the u(k) until it must integrate [t_k, t_k+1] to be on time, then applies
the newest u of each generator, late or not, and only then publishes the areas' tie(k) and
the grid: the generators have the cores first, and the areas act on this tick's z_c. A
generator whose u is stale falls back to primary control.
"""

from __future__ import annotations

import time

from plant_sim.logic import PlantLogic
from wire.bundle import plant_to_host_key
from wire.faults import FaultPlan
from wire.impair import receive
from wire.mailbox import Mailbox
from wire.process import (
    BundleFiler,
    LockstepTicks,
    Outbox,
    Peers,
    freeze_heap,
    inbox_of,
    plan_of,
    rejected_counts,
    run_case,
    send_fates,
    subscribe_inputs,
)
from wire.protocol import Keys
from wire.runconf import RunConfig, process_names
from wire.transport import Node


def main(conf: RunConfig) -> int:
    case = run_case(conf)
    with Node(conf.endpoint, conf.run_id, "plant", auth_key=conf.auth_key,
              express=conf.clock == "realtime", nonce=conf.run_nonce) as node:
        out = Outbox(node, conf)
        logic = PlantLogic(case, out.keys, conf.control)
        n_ticks = round((conf.duration or case.scenario.duration_s) / logic.tick)
        box = subscribe_inputs(node, logic.inputs(), conf.wait_timeout_s)
        bundle_of = _bundles_of(conf, out.keys, logic)  # hosted receivers' inputs
        if bundle_of:  # and the u of hosted generator agents come in their hosts' bundles
            node.subscribe(f"eagc/{conf.run_id}/bundle/host/*",
                           BundleFiler(box, logic.inputs()))  # type: ignore[arg-type]
        inbox = inbox_of(conf, "plant", logic.tick)
        plan = plan_of(conf)
        for key in logic.inputs():
            node.serve_latest(key, box.latest_payload)
        newest_grid: dict[str, bytes] = {}  # the launcher asks for it to show progress
        node.serve_latest(out.keys.grid(), newest_grid.get)
        if conf.clock == "realtime":
            box.impair, box.speed = inbox, conf.speed
        # when each generator's meas(k) went out, by its u key (real time, --latency-log)
        published_ns: dict[str, list[int]] = {key: [] for key in logic.u_keys}
        u_key_of = dict(zip((out.keys.meas(g) for g in logic.gens), logic.u_keys, strict=True))
        if conf.latency_log:
            box.arrivals = []
        peers = Peers(node)
        node.announce()
        others = [p for p in process_names(logic.gens, logic.areas) if p != "plant"]
        peers.wait_alive(others + (["recorder"] if conf.recorded else []))
        freeze_heap()

        def monitor(k: int) -> None:
            """Publish the monitoring values of tick k (x is still x(t_k)). Lock-step: while
            the agents compute (throughput); real time: once the u(k) are in (latency)."""
            for o in logic.monitor(k):
                newest_grid[o.key] = out.send(o)

        if conf.clock == "lockstep":
            _run_lockstep(logic, box, out, inbox, plan, peers, n_ticks, monitor, bundle_of)
            out.end_of_stream(rejected_counts(box, inbox), conf)
            return 0
        wall0 = time.monotonic()
        step_s = 1e-3  # longest integration step so far (real time keeps room for it)
        for k in range(n_ticks + 1):
            box.now = k * logic.tick
            _sleep_until(wall0 + k * logic.tick / conf.speed)
            # the areas' tie(k) once the u(k) are in (the generators have the cores first,
            # and the areas then have this tick's z_c)
            outs = logic.generator_local(k)
            if box.arrivals is not None:
                now_ns = time.time_ns()
                for o in outs:
                    if o.key in u_key_of:
                        published_ns[u_key_of[o.key]].append(now_ns)
            out.send_all(outs, bundle_of)
            # wait (GIL free, so arrivals are filed at once) for this tick's u until the
            # integration of [t_k, t_k+1] must start to end in time; then the newest
            if k < n_ticks:
                start_by = wall0 + (k + 1) * logic.tick / conf.speed - 2 * step_s
                box.wait_for([(key, k) for key, _ in plan.live_needs(logic.needs(k))],
                             start_by - time.monotonic())
            box.drain()
            out.send_all(logic.area_local(k), bundle_of)
            monitor(k)  # after the u(k) are in: the agents have the cores first
            send_fates(box, out, k)
            logic.apply({key: m for key in logic.u_keys if (m := box.latest(key))}, k)
            box.forget_before(k)
            if k < n_ticks:
                t0 = time.monotonic()
                logic.advance()
                step_s = max(step_s, time.monotonic() - t0) if k > 2 else 1e-3
        out.end_of_stream(rejected_counts(box, inbox), conf)
        if box.arrivals is not None:
            _write_latencies(conf.latency_log, box.arrivals, published_ns, n_ticks)
    return 0


class _PlantTicks(LockstepTicks):
    """Lock-step ticks ``k..stop-1`` of the plant, run where the u(k) arrive (in the Zenoh
    callback that files the last one, as the agents' ``LockstepDriver``): publish tick k
    (the agents' inputs, then the monitoring values while the agents work), and once every
    live generator's u(k) is in, apply them and integrate [t_k, t_k+1]. No hand-over to
    the main thread per tick; it only waits, and raises what went wrong."""

    def __init__(self, logic: PlantLogic, box: Mailbox, out: Outbox, inbox, plan: FaultPlan,
                 n_ticks: int, monitor, start: int, stop: int, bundle_of: dict[str, str]):
        super().__init__(box, start, time.monotonic())
        self.logic, self.out, self.inbox, self.plan = logic, out, inbox, plan
        self.bundle_of = bundle_of
        self.n_ticks, self.monitor, self.stop = n_ticks, monitor, stop
        self.published = False  # tick k's outputs are out

    def _fate_key(self, key: str) -> str:
        return self.out.keys.fate("plant", key)

    def _advance(self) -> bool:
        logic, box, out = self.logic, self.box, self.out
        while self.k < self.stop:
            k = self.k
            if not self.published:
                box.now = k * logic.tick
                # the agents' inputs: every meas as one batch (packed from its columns), ties
                out.send_all([logic.generator_batch(k), *logic.area_local(k)], self.bundle_of)
                self.monitor(k)  # while the agents work on tick k
                self.published = True
            need = self.plan.live_needs(logic.needs(k))
            physical = box.pop_ready(need)
            if physical is None:
                self.missing = need
                return False
            msgs, fates = receive(self.inbox, physical, logic.inputs(), k, self._fate_key)
            for o in fates:
                out.send(o)
            logic.apply(msgs, k)
            if k < self.n_ticks:
                logic.advance()
            self.k, self.published = k + 1, False
            self.progress = time.monotonic()
        return True


def _run_lockstep(logic: PlantLogic, box: Mailbox, out: Outbox, inbox, plan: FaultPlan,
                  peers: Peers, n_ticks: int, monitor, bundle_of: dict[str, str]) -> None:
    """Ticks 0..n_ticks in lock-step: in the callbacks (``_PlantTicks``) from one restart
    tick of a faulted agent to the next; at each, the main thread first waits for the
    restarted agents' tokens (they must hear that tick)."""
    restarts = sorted({r for _, r in plan.ticks.values() if r is not None and 0 < r <= n_ticks})
    k = 0
    for stop in [*restarts, n_ticks + 1]:
        if back := plan.restarting_at(k):
            peers.wait_back(back)
        _PlantTicks(logic, box, out, inbox, plan, n_ticks, monitor, k, stop, bundle_of).run()
        k = stop


def _bundles_of(conf: RunConfig, keys: Keys, logic: PlantLogic) -> dict[str, str]:
    """Key -> bundle key of every input the plant sends to a hosted agent (its meas, its
    area's tie): one bundle per host (wire.bundle); empty without hosts."""
    host_of = dict(conf.hosted)
    out: dict[str, str] = {}
    for key, agent in [*((keys.meas(g), f"gen/{g}") for g in logic.gens),
                       *((keys.tie(a), f"area/{a}") for a in logic.areas)]:
        if agent in host_of:
            out[key] = plant_to_host_key(conf.run_id, host_of[agent])
    return out


def _write_latencies(path: str, arrivals, published_ns: dict[str, list[int]],
                     n_ticks: int) -> None:
    """Latency of each u(k) the plant applies (k < n_ticks: nothing is integrated after the
    last tick): from the put of the meas(k) it answers (that generator's) to u(k) reaching
    the plant's mailbox (it is applied from the plant's next step), in us."""
    import json

    lat = [(recv - published_ns[key][tick]) / 1e3 for key, tick, recv in arrivals
           if key in published_ns and tick < min(n_ticks, len(published_ns[key]))]
    with open(path, "w") as fh:
        json.dump({"what": "a generator's meas(k) put -> its u(k) received by the plant",
                   "unit": "us",
                   "samples": lat}, fh)


def _sleep_until(deadline: float) -> None:
    left = deadline - time.monotonic()
    if left > 0:
        time.sleep(left)
