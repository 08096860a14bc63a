"""An agent host: one process that carries many agents (generator agents, area agents, the
coordinator) on one Zenoh session.

Each hosted agent is the same shell as an agent process of its own (wire.process.serve) on
a ``Node`` of its own name: its own key expressions, sequence numbers, liveliness token,
fault plan entry, impairment streams and recording identity, so a recording does not
show how agents were placed. The host loads no case: the launcher, which loaded it once,
builds each agent's logic (its pure per-agent parameters, agents.params) and sends it
pickled with the run's fault plan and impairment rules (``HostWork``). Each agent runs
in a thread of its own (in lock-step it computes in the Zenoh callbacks anyway). A
scheduled fault of a hosted agent ends that agent alone (token undeclared, no end of
stream); the host starts it again at its restart tick. Killing the host is the fault of
every agent on it. In lock-step the host's generator agents without a fault run as one
bank, the same law over arrays (agents.host_bank): each keeps its node, mailbox and
numbering, and the recording is the same.
"""

from __future__ import annotations

import pickle
import sys
import threading
import time
from dataclasses import dataclass

from agents.host_bank import HostedBank, bankable, serve_bank
from wire.faults import FaultPlan
from wire.process import (
    AgentKilledError,
    Hosting,
    await_recording,
    end_process,
    freeze_heap,
    serve,
    watch_recording,
)
from wire.protocol import Keys, decode_or_none
from wire.runconf import RunConfig
from wire.transport import HostSession, Node


@dataclass(frozen=True)
class HostedAgent:
    name: str  # process name: 'gen/G1', 'area/1', 'coordinator'
    logic: bytes  # its logic object at rest (pickled), built by the launcher
    n_ticks: int


@dataclass(frozen=True)
class HostWork:
    """Everything a host needs to run its agents (plain values: picklable for a pipe)."""

    host: str  # 'host/NAME'
    agents: tuple[HostedAgent, ...]  # each run by a shell of its own
    plan: FaultPlan
    rules: tuple  # impairment rules in force (scenario's, then the command line's)
    seed: int
    bank: HostedBank | None = None  # generator agents run as one bank (agents.host_bank)


def build_host_work(conf: RunConfig, case, hosts: dict[str, list[str]]) -> dict[str, HostWork]:
    """The work of every host (name -> agents' process names), from the case loaded once
    (with ``control=conf.control``) and the operating point in ``conf``."""
    import numpy as np

    from agents.bank import GeneratorBank
    from agents.logic import AreaLogic, GenLogic
    from agents.params import build_agent_params
    from coordinator.logic import CoordinatorLogic
    from coordinator.system import system_params
    from wire.runconf import impairment_setup

    if conf.p_ref is not None and conf.tie_schedule is not None:
        op = (np.array(conf.p_ref), np.array(conf.tie_schedule))
    else:
        from plant_sim.measure import operating_point
        from plant_sim.model import build_plant

        op = operating_point(*build_plant(case))
    prm = build_agent_params(case, *op)
    per = prm.periods
    n_ticks = per.n_ticks(conf.duration or case.scenario.duration_s)
    keys = Keys(conf.run_id)
    plan = FaultPlan.for_case(case)
    rules, seed = impairment_setup(conf, case.scenario.impairments, case.scenario.impairment_seed)

    def logic_of(name: str):
        layer, _, ident = name.partition("/")
        if layer == "gen":  # its own unit's constants only (GenLogic keeps of_unit(i))
            return GenLogic(case, prm.component, per, conf.control, keys, ident)
        if layer == "area":
            return AreaLogic(case, prm, conf.control, keys, ident)
        sp = system_params(per.system * per.tick, float(case.control["eagc"]["Q_system"]),
                           case.areas.R_system)
        return CoordinatorLogic(case, sp, per, conf.control, keys)

    def work_of(host: str, names: list[str]) -> HostWork:
        banked = bankable(conf, plan, rules, names)
        bank = None if not banked else HostedBank(tuple(banked), pickle.dumps(GeneratorBank(
            case, prm.component, per, conf.control, keys,
            [n.partition("/")[2] for n in banked])), n_ticks)
        return HostWork(host, tuple(HostedAgent(n, pickle.dumps(logic_of(n)), n_ticks)
                                    for n in names if n not in banked),
                        plan, tuple(rules), seed, bank)

    return {host: work_of(host, names) for host, names in hosts.items()}


def _realtime_of(name: str):
    layer = name.partition("/")[0]
    if layer == "gen":
        from agents.process import _gen_realtime

        return _gen_realtime
    if layer == "area":
        from agents.process import _area_realtime

        return _area_realtime
    from coordinator.process import _realtime

    return _realtime


def _watch_of(name: str):
    if not name.startswith("area/"):
        return None
    from agents.process import _watch_generators

    area_id = name.partition("/")[2]
    return lambda node, logic: _watch_generators(node, area_id, logic.gens)


def _plant_tick(node: Node, conf: RunConfig) -> int | None:
    answer = node.ask(Keys(conf.run_id).grid(), timeout_s=0.2)
    return decode_or_none(answer).tick if answer else None  # type: ignore[union-attr]


class _Agent(threading.Thread):
    """One hosted agent's lives: serve until done; after a scheduled fault, again from its
    restart tick (lock-step: at once, it waits for that tick; real time: once the plant
    is there)."""

    def __init__(self, conf: RunConfig, agent: HostedAgent, hosting: Hosting,
                 failed: threading.Event, probe: Node):
        super().__init__(name=agent.name, daemon=True)
        self.conf, self.agent, self.hosting, self.failed = conf, agent, hosting, failed
        self.probe = probe
        self.error: BaseException | None = None

    def run(self) -> None:
        a, resume = self.agent, None
        realtime, watch = _realtime_of(a.name), _watch_of(a.name)
        try:
            while True:
                logic = pickle.loads(a.logic)
                try:
                    serve(self.conf, a.name, lambda keys, lg=logic: (lg, a.n_ticks), realtime,
                          watch=watch, resume=resume, hosting=self.hosting)
                    return
                except AgentKilledError:
                    resume = self.hosting.plan.restart_tick(a.name)
                    if resume is None:
                        return
                    self._await_restart(resume, logic.per.tick)
        except BaseException as exc:  # the host reports it and ends
            self.error = exc
            self.failed.set()

    def _await_restart(self, k: int, tick: float) -> None:
        if self.conf.clock == "lockstep":
            return
        duration = self.agent.n_ticks * tick
        while k * tick <= duration:
            now = _plant_tick(self.probe, self.conf)
            if now is not None and now * tick >= k * tick - 1e-9:
                return
            time.sleep(0.02)


class _Bank(threading.Thread):
    """The host's bank of generator agents (agents.host_bank), until done."""

    def __init__(self, conf: RunConfig, bank: HostedBank, hosting: Hosting,
                 failed: threading.Event):
        super().__init__(name="bank", daemon=True)
        self.conf, self.bank, self.hosting, self.failed = conf, bank, hosting, failed
        self.agent = bank  # named by its agents when it fails
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            serve_bank(self.conf, pickle.loads(self.bank.logic), self.bank.n_ticks,
                       self.hosting)
        except BaseException as exc:  # the host reports it and ends
            self.error = exc
            self.failed.set()


def main(conf: RunConfig, work: HostWork) -> int:
    """Run every agent of ``work`` until all are done; the first one that fails ends the
    host (its line on stderr names the agent), exit code 1."""
    session = HostSession(conf.endpoint, conf.run_id, work.host.partition("/")[2],
                          conf.run_nonce)
    agents: list[_Agent] = []
    try:
        hosting = Hosting(session, work.plan, work.rules, work.seed)
        probe = Node(conf.endpoint, conf.run_id, work.host, nonce=conf.run_nonce, host=session)
        # the host's session stays open until the recorder has every message (wire.process)
        recorded = watch_recording(probe) if conf.recorded else None
        failed = threading.Event()
        agents = [_Agent(conf, a, hosting, failed, probe) for a in work.agents]
        if work.bank is not None:
            agents.append(_Bank(conf, work.bank, hosting, failed))
        freeze_heap()
        for t in agents:
            t.start()
        while any(t.is_alive() for t in agents) and not failed.wait(0.25):
            pass
        bad = [t for t in agents if t.error is not None]
        if bad:
            t = bad[0]
            why = str(t.error) if isinstance(t.error, RuntimeError) else (
                f"{type(t.error).__name__}: {t.error}")
            print(f"{work.host}: {t.agent.name}: {why}", file=sys.stderr, flush=True)
            end_process(1)
    except KeyboardInterrupt:  # stopped (SIGTERM) while its agents run
        end_process(130)
    if recorded is not None:
        await_recording(recorded, conf)
    if session.rejected:  # what reached no agent: payloads on its bundle key that were none
        print(f"{work.host}: rejected {', '.join(f'{n} {why}' for why, n in session.rejected.items())}",
              file=sys.stderr, flush=True)
    session.close()  # every agent is done: nothing uses the session any more
    return 0
