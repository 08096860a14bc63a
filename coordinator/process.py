"""The coordinator process: aggregates z_r into z_s, runs the system LQR, sends u_s to the areas.

Lock-step: at each system tick it waits for z_r(k) of every area. Real time: it acts when a
z_r of a new system tick arrives, giving the other areas up to half a base tick of wall
time, and uses the newest z_r of each.
"""

from __future__ import annotations

import queue
import time

import numpy as np

from agents.params import periods_of
from coordinator.system import system_params, system_step
from topology import load_case
from wire.mailbox import Mailbox
from wire.process import Outbox
from wire.runconf import RunConfig
from wire.transport import Node


def main(conf: RunConfig) -> int:
    case = load_case(conf.case, conf.scenario)
    per = periods_of(case)
    sp = system_params(per.system * per.tick, float(case.control["eagc"]["Q_system"]),
                       case.areas.R_system)
    n_ticks = per.n_ticks(conf.duration or case.scenario.duration_s)
    areas = [str(a) for a in case.areas.ids]
    eagc = conf.control == "eagc"
    with Node(conf.endpoint, conf.run_id, "coordinator") as node:
        out = Outbox(node, conf)
        keys = out.keys
        q: queue.Queue = queue.Queue()
        for a in areas:
            node.subscribe(keys.zr(a), q)
        node.subscribe(keys.eos("plant"), q)
        box = Mailbox(q, conf.wait_timeout_s)
        node.announce()
        last_tick = (n_ticks // per.system) * per.system
        k = -per.system
        while k < last_tick:
            if conf.clock == "lockstep":
                k += per.system
                z_r = np.array([box.take(keys.zr(a), k).val["z_r"] for a in areas])
            else:
                k_new = _wait_new_system_tick(box, keys, areas, k, per.system, n_ticks,
                                              0.5 * per.tick / conf.speed)
                if k_new is None:
                    break
                k = k_new
                z_r = np.array([box.latest(keys.zr(a)).val["z_r"] if box.latest(keys.zr(a))
                                else 0.0 for a in areas])
                box.forget_before(k)
            z_s, v_s = system_step(sp, z_r)
            if not eagc:
                v_s = np.zeros(len(areas))
            for j, a in enumerate(areas):
                out.send(keys.us(a), "us", k, k * per.tick, per.system * per.tick * 2,
                         {"v_s": v_s[j], "z_s": z_s})
        out.end_of_stream()
    return 0


def _wait_new_system_tick(box: Mailbox, keys, areas: list[str], after: int, every: int,
                          n_ticks: int, grace_s: float) -> int | None:
    """Real time: the newest system tick some area has reported after ``after``."""
    while True:
        box.drain()
        ticks = [m.tick for a in areas if (m := box.latest(keys.zr(a))) is not None]
        newest = max((t for t in ticks if t > after and t % every == 0), default=None)
        if newest is not None:
            deadline = time.monotonic() + grace_s
            while time.monotonic() < deadline and min(
                    (m.tick if (m := box.latest(keys.zr(a))) else -1) for a in areas) < newest:
                box.pump(timeout=max(deadline - time.monotonic(), 0.0))
            return newest
        if after + every > n_ticks or box.latest(keys.eos("plant")) is not None:
            return None
        box.pump(timeout=0.05)
