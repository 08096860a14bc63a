"""Generator-agent and area-agent processes: receive, call the pure law, publish.

Lock-step: a generator computes tick k from meas(k) and, when one is due, the command its
area sent at tick k-1; an area computes its tick k from tie(k), every z_c(k) of its
generators and the coordinator's last command before k. Real time: each acts on its
newest trigger (meas, resp. tie) with the newest inputs it has.
"""

from __future__ import annotations

import queue
import sys
import threading

import numpy as np

from agents.area import AgcState, AreaState, agc_step, area_step
from agents.component import ComponentParams, component_step, initial_component_state
from agents.params import build_agent_params, component_params, periods_of
from topology import load_case
from topology.case import Case
from wire.mailbox import Mailbox
from wire.process import Outbox
from wire.protocol import Keys, Message, MessageError, decode
from wire.runconf import RunConfig
from wire.transport import Node


def operating_point_of(conf: RunConfig, case: Case) -> tuple[np.ndarray, np.ndarray]:
    """The operating point the launcher passed, or (started by hand) the power flow's."""
    if conf.p_ref is not None and conf.tie_schedule is not None:
        return np.array(conf.p_ref), np.array(conf.tie_schedule)
    from plant_sim.measure import operating_point
    from plant_sim.model import build_plant

    return operating_point(*build_plant(case))


def _setup(conf: RunConfig):
    case = load_case(conf.case, conf.scenario)
    prm = build_agent_params(case, *operating_point_of(conf, case))
    n_ticks = prm.periods.n_ticks(conf.duration or case.scenario.duration_s)
    return case, prm, n_ticks


def _next_trigger(box: Mailbox, key: str, after: int, last: int, plant_eos: str
                  ) -> Message | None:
    """Real time: the newest message on ``key`` with a tick after ``after``; None once the run
    is over (last tick handled, or the plant has ended and nothing newer came)."""
    while True:
        box.drain()
        m = box.latest(key)
        if m is not None and m.tick > after:
            return m
        if after >= last or box.latest(plant_eos) is not None:
            return None
        box.pump(timeout=0.05)


def gen_main(conf: RunConfig, gen_id: str) -> int:
    case = load_case(conf.case, conf.scenario)
    ids = [str(g) for g in case.gens.ids]
    if gen_id not in ids:
        raise SystemExit(f"gen/{gen_id}: no such generator in {case.name} ({', '.join(ids)})")
    i = ids.index(gen_id)
    area_id = str(case.areas.ids[case.gens.area[i]])
    c = component_params(case, operating_point_of(conf, case)[0])
    own = ComponentParams(c.p_ref[i:i + 1], c.K_t[i:i + 1], c.r[i:i + 1], c.period, c.washout,
                          c.gain, c.u_max)
    per = periods_of(case)
    tick = per.tick
    n_ticks = per.n_ticks(conf.duration or case.scenario.duration_s)
    local = conf.control == "eagc"
    with Node(conf.endpoint, conf.run_id, f"gen/{gen_id}") as node:
        out = Outbox(node, conf)
        keys = out.keys
        q: queue.Queue = queue.Queue()
        node.subscribe(keys.meas(gen_id), q)
        node.subscribe(keys.cmd(area_id, gen_id), q)
        node.subscribe(keys.eos("plant"), q)
        box = Mailbox(q, conf.wait_timeout_s)
        node.announce()
        state = initial_component_state(1)
        v_up = 0.0
        k = -1
        while k < n_ticks:
            if conf.clock == "lockstep":
                k += 1
                meas = box.take(keys.meas(gen_id), k)
                due = per.command_due(k, conf.control)
                if due is not None:
                    v_up = box.take(keys.cmd(area_id, gen_id), due).val["v_up"]
            else:
                meas = _next_trigger(box, keys.meas(gen_id), k, n_ticks, keys.eos("plant"))
                if meas is None:
                    break
                k = meas.tick
                cmd = box.latest(keys.cmd(area_id, gen_id))
                v_up = cmd.val["v_up"] if cmd is not None else v_up
                box.forget_before(k)
            state, u = component_step(own, state, np.array([meas.val["p_e"]]), np.array([v_up]),
                                      local_control=local)
            if per.is_area_tick(k):  # the area reads z_c at its own period only
                out.send(keys.zc(gen_id), "zc", k, k * tick, per.area * tick * 2,
                         {"z_c": state.z_c[0], "v_applied": state.v_applied[0]})
            out.send(keys.u(gen_id), "u", k, k * tick, 2 * tick, {"u": u[0]})
        out.end_of_stream()
    return 0


def area_main(conf: RunConfig, area_id: str) -> int:
    case, prm, n_ticks = _setup(conf)
    ids = [str(a) for a in case.areas.ids]
    if area_id not in ids:
        raise SystemExit(f"area/{area_id}: no such area in {case.name} ({', '.join(ids)})")
    a = ids.index(area_id)
    gens = [str(case.gens.ids[i]) for i in prm.area_gens[a]]
    per, tick = prm.periods, prm.periods.tick
    eagc, agc = conf.control == "eagc", conf.control == "agc"
    area_prm, agc_prm = prm.area[a], prm.agc[a]
    with Node(conf.endpoint, conf.run_id, f"area/{area_id}") as node:
        out = Outbox(node, conf)
        keys = out.keys
        q: queue.Queue = queue.Queue()
        node.subscribe(keys.tie(area_id), q)
        for g in gens:
            node.subscribe(keys.zc(g), q)
        node.subscribe(keys.us(area_id), q)
        node.subscribe(keys.eos("plant"), q)
        _watch_generators(node, area_id, gens)
        box = Mailbox(q, conf.wait_timeout_s)
        node.announce()
        st, agc_st = AreaState(0.0, 0.0), AgcState(0.0, 0.0)
        v_up = np.zeros(len(gens))
        v_s, us_tick = 0.0, None
        k = -1
        while k < n_ticks:
            if conf.clock == "lockstep":
                k += 1
                if not per.sends_commands(k, conf.control):
                    continue
                tie = box.take(keys.tie(area_id), k)
            else:
                tie = _next_trigger(box, keys.tie(area_id), k, n_ticks, keys.eos("plant"))
                if tie is None:
                    break
                k = tie.tick
                if not per.sends_commands(k, conf.control):
                    continue
            if per.is_area_tick(k):
                due = per.system_command_due(k)
                if conf.clock == "lockstep":
                    if due is not None and due != us_tick:
                        v_s, us_tick = box.take(keys.us(area_id), due).val["v_s"], due
                    z_c = np.array([box.take(keys.zc(g), k).val["z_c"] for g in gens])
                else:
                    us = box.latest(keys.us(area_id))
                    v_s = us.val["v_s"] if us is not None else v_s
                    z_c = np.array([_latest_value(box, keys.zc(g), "z_c") for g in gens])
                    box.forget_before(k)
                st, cmd = area_step(area_prm, st, z_c, tie.val["tie_export"], v_s)
                if eagc:
                    v_up = cmd
                ace = (tie.val["tie_export"] - area_prm.tie_schedule
                       + prm.natural_bias[a] * (tie.val["freq"] - 1.0))
                out.send(keys.zr(area_id), "zr", k, k * tick, per.system * tick * 2,
                         {"z_r": st.z_r, "ace": ace})
            if agc and per.is_agc_tick(k):
                agc_st, v_up = agc_step(agc_prm, agc_st, tie.val["tie_export"], tie.val["freq"])
            for j, g in enumerate(gens):
                out.send(keys.cmd(area_id, g), "cmd", k, k * tick, per.area * tick * 2,
                         {"v_up": v_up[j]})
        out.end_of_stream()
    return 0


def _latest_value(box: Mailbox, key: str, field: str) -> float:
    m = box.latest(key)
    return 0.0 if m is None else m.val[field]


def _watch_generators(node: Node, area_id: str, gens: list[str], grace_s: float = 0.05) -> None:
    """Report on stderr, with the wall time its token vanished, a generator agent that is lost
    (its liveliness token gone without its end-of-stream message within ``grace_s``)."""
    own = {f"gen/{g}" for g in gens}
    finished: set[str] = set()
    keys = Keys(node.run_id)

    class _Eos:
        def put(self, item) -> None:
            try:
                finished.add(decode(item.payload).sender)
            except MessageError:
                pass

    class _Lost:
        def put(self, item: tuple[str, bool, int]) -> None:
            who, up, t_ns = item
            if who in own and not up:
                threading.Timer(grace_s, _report, (who, t_ns)).start()

    def _report(who: str, t_ns: int) -> None:
        if who not in finished:
            print(f"area/{area_id}: lost {who} at {t_ns / 1e9:.6f}", file=sys.stderr, flush=True)

    for g in gens:
        node.subscribe(keys.eos(f"gen/{g}"), _Eos())  # type: ignore[arg-type]
    node.watch_liveliness(f"eagc/{node.run_id}/alive/gen/*", _Lost())  # type: ignore[arg-type]
