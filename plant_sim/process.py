"""The plant process: a thin shell around :class:`plant_sim.logic.PlantLogic`.

Each generator's agent gets only its own measurements (``meas``); each area's agent only its
tie-line and frequency measurement (``tie``). Controls are applied with zero-order hold.
Lock-step: tick k+1 is computed only when every generator's u(k) has arrived. Real time:
ticks are paced by the wall clock (``speed`` times faster), the latest u of each generator
is applied, late or not.
"""

from __future__ import annotations

import time

from plant_sim.logic import PlantLogic
from topology import load_case
from wire.impair import receive
from wire.process import Outbox, inbox_of, subscribe_inputs, wait_for_peers
from wire.runconf import RunConfig, process_names
from wire.transport import Node


def main(conf: RunConfig, wait_for_recorder: bool = True) -> int:
    case = load_case(conf.case, conf.scenario)
    with Node(conf.endpoint, conf.run_id, "plant", auth_key=conf.auth_key) as node:
        out = Outbox(node, conf)
        logic = PlantLogic(case, out.keys)
        n_ticks = round((conf.duration or case.scenario.duration_s) / logic.tick)
        box = subscribe_inputs(node, logic.inputs(), conf.wait_timeout_s)
        inbox = inbox_of(conf, "plant", logic.tick)
        node.announce()
        peers = [p for p in process_names(logic.gens, logic.areas) if p != "plant"]
        wait_for_peers(node, peers + (["recorder"] if wait_for_recorder else []))
        wall0 = time.monotonic()
        for k in range(n_ticks + 1):
            if conf.clock == "realtime":
                _sleep_until(wall0 + k * logic.tick / conf.speed)
            for o in logic.measure(k):
                out.send(o)
            if conf.clock == "lockstep":
                physical = {key: box.take(key, tick) for key, tick in logic.needs(k)}
                msgs, fates = receive(inbox, physical, logic.inputs(), k,
                                      lambda key: out.keys.fate("plant", key))
                for o in fates:
                    out.send(o)
                logic.apply(msgs)
            else:
                box.drain()
                logic.apply({key: m for key in logic.u_keys if (m := box.latest(key))})
                box.forget_before(k)
            if k < n_ticks:
                logic.advance()
        out.end_of_stream(dict(box.rejected))
    return 0


def _sleep_until(deadline: float) -> None:
    left = deadline - time.monotonic()
    if left > 0:
        time.sleep(left)
