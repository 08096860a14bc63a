"""The plant process: advances the plant, publishes local measurements, applies received controls.

Each generator's agent gets only its own measurements (``meas``); each area's agent only its
tie-line and frequency measurement (``tie``). Controls are applied with zero-order hold.
Lock-step: tick k+1 is computed only when every generator's u(k) has arrived. Real time:
ticks are paced by the wall clock (``speed`` times faster), the latest u of each generator
is applied, late or not.
"""

from __future__ import annotations

import queue
import time

import numpy as np

from plant_sim.energy import energy_balance
from plant_sim.measure import area_measurements, generator_measurements, load_powers, res_powers
from plant_sim.simulator import PlantSimulator
from topology import load_case
from wire.mailbox import Mailbox
from wire.process import Outbox, wait_for_peers
from wire.runconf import RunConfig, process_names
from wire.transport import Node


def main(conf: RunConfig, wait_for_recorder: bool = True) -> int:
    case = load_case(conf.case, conf.scenario)
    sim = PlantSimulator(case)
    tick = float(case.control["component_period_s"])
    n_ticks = round((conf.duration or case.scenario.duration_s) / tick)
    gens = [str(g) for g in case.gens.ids]
    areas = [str(a) for a in case.areas.ids]
    ttl = 2 * tick
    with Node(conf.endpoint, conf.run_id, "plant") as node:
        out = Outbox(node, conf)
        keys = out.keys
        q: queue.Queue = queue.Queue()
        for g in gens:
            node.subscribe(keys.u(g), q)
        box = Mailbox(q, conf.wait_timeout_s)
        node.announce()
        peers = [p for p in process_names(gens, areas) if p != "plant"]
        wait_for_peers(node, peers + (["recorder"] if wait_for_recorder else []))
        u = np.zeros(len(gens))
        wall0 = time.monotonic()
        for k in range(n_ticks + 1):
            t = k * tick
            if conf.clock == "realtime":
                _sleep_until(wall0 + t / conf.speed)
            x = sim.x
            gm = generator_measurements(sim.plant, x)
            am = area_measurements(sim.plant, x)
            for i, g in enumerate(gens):
                out.send(keys.meas(g), "meas", k, t, ttl, {
                    "omega": gm.omega[i], "p_e": gm.p_e[i], "p_m": gm.p_m[i], "valve": gm.valve[i]})
            for a, aid in enumerate(areas):
                out.send(keys.tie(aid), "tie", k, t, ttl,
                         {"tie_export": am.tie_export[a], "freq": am.freq[a]})
            # network energy balance: independent of u, so sent before waiting for it
            eb = energy_balance(sim.plant, x, sim.derivative(u))
            out.send(keys.grid(), "grid", k, t, ttl, {
                "load_p": float(np.sum(load_powers(sim.plant, x))),
                "res_p": float(np.sum(res_powers(sim.plant, x))),
                "energy_residual": eb.residual})
            if conf.clock == "lockstep":
                u = np.array([box.take(keys.u(g), k).val["u"] for g in gens])
            else:
                box.drain()
                for i, g in enumerate(gens):
                    m = box.latest(keys.u(g))
                    if m is not None:
                        u[i] = m.val["u"]
                box.forget_before(k)
            if k == n_ticks:
                break
            sim.advance(u, tick)
        out.end_of_stream()
    return 0


def _sleep_until(deadline: float) -> None:
    left = deadline - time.monotonic()
    if left > 0:
        time.sleep(left)
