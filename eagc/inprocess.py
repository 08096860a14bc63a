"""Every process's logic in one process, messages handed over in memory, recorded to MCAP.

This is what ``eagc simulate`` records: the same logic objects, numbering and payload bytes
as the distributed lock-step run, on the same channel layout, so one analysis path
(``eagc report``, ``plot``, ``export``, ``verify``) serves both.
Order within a tick: plant measurements, generator agents, area agents, coordinator, then
the plant takes every u(k) and integrates — one order the lock-step semantics allow.
Process faults follow the same rules as the distributed run (wire.faults): a killed
process sends nothing, a restarted one starts afresh with its numbering from the restart
tick and re-synchronises from what its upper neighbour last received from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from agents.logic import AreaLogic, GenLogic
from agents.params import build_agent_params, component_params, periods_of
from coordinator.logic import CoordinatorLogic
from coordinator.system import system_params
from plant_sim.logic import PlantLogic
from plant_sim.measure import operating_point
from recordings.mcapio import McapSink
from recordings.recorder import describe, git_commit, package_version
from recordings.report import RunSummarizer
from recordings.writer import WriterProcess
from topology.case import Case
from topology.delay_budget import with_delay_rules
from topology.load import resolve_scenario, with_control_mode
from wire.faults import FaultPlan
from wire.impair import inbox_for, receive
from wire.outputs import Numberer, Out
from wire.protocol import Keys, Message


def record_in_process(case: Case, control: str, path: Path, duration: float | None = None,
                      run_id: str = "simulate", scenario: str | None = None,
                      progress: Callable[[float, float], None] | None = None,
                      impairments: tuple = (), seed: int | None = None,
                      observe: Callable[[str, Message], None] | None = None,
                      summarizer: RunSummarizer | None = None) -> float:
    """Run the case with every layer's logic in this process; write ``path``. Returns wall s.

    ``impairments`` (rule tables) are added to the scenario's; ``seed`` replaces its seed.
    ``observe(key, message)`` sees every message as it is recorded, in the file's order.
    With ``summarizer`` the file is written by a writer process of its own
    (recordings.writer.WriterProcess), which decodes every recorded message and feeds it to
    ``summarizer`` in the file's order, on the second core; ``summarizer`` holds the run's
    summary on return (``eagc simulate`` builds its summary so, without reading the file
    back).
    """
    wall0 = time.perf_counter()
    case = with_control_mode(case, control)
    scenario = resolve_scenario(scenario) if scenario else None
    duration = float(duration if duration is not None else case.scenario.duration_s)
    rules = tuple(case.scenario.impairments) + tuple(impairments)
    case = with_delay_rules(case, rules)  # the lifetimes cover every configured delay
    keys = Keys(run_id)
    plant = PlantLogic(case, keys, control)
    p_ref, schedule = operating_point(plant.sim.plant, plant.sim.x)
    prm = build_agent_params(case, p_ref, schedule)
    per = periods_of(case)
    comp = component_params(case, p_ref)
    sp = system_params(per.system * per.tick, float(case.control["eagc"]["Q_system"]),
                       case.areas.R_system)
    make = {f"gen/{g}": (lambda g=g: GenLogic(case, comp, per, control, keys, str(g)))
            for g in case.gens.ids}
    make.update({f"area/{a}": (lambda a=a: AreaLogic(case, prm, control, keys, str(a)))
                 for a in case.areas.ids})
    make["coordinator"] = lambda: CoordinatorLogic(case, sp, per, control, keys)
    agents = {name: build() for name, build in make.items()}
    names = ["plant", *agents]
    numbers = {name: Numberer(name) for name in names}
    seed = case.scenario.impairment_seed if seed is None else seed
    inboxes = {name: inbox_for(rules, seed, name, per.tick) for name in names}
    inbox: dict[tuple[str, int], Message] = {}
    plan = FaultPlan.for_case(case)
    start = dict.fromkeys(names, 0)  # tick each process's current life began
    receivers = {}  # input key -> the processes subscribed to it
    for name, logic in (("plant", plant), *agents.items()):
        for key in logic.inputs():
            receivers.setdefault(key, []).append(name)
    held: dict[str, dict[str, Message]] = {name: {} for name in names}  # last received, per key
    library = f"eagc {package_version()}"
    sink = McapSink(path, library=library) if summarizer is None else WriterProcess(
        path, library, summarizer)
    sink.metadata("run", {"run_id": run_id, "case": case.name, "control": control,
                          "clock": "in-process", "speed": "", "duration_s": str(duration),
                          "eagc_version": package_version(), "git_commit": git_commit(),
                          "case_file": Path(case.source).name,
                          "scenario_file": Path(scenario).name if scenario else ""})
    describe(sink, case, scenario, {"rules": list(rules)}, seed)

    faulty = bool(plan.ticks)  # without faults nobody is ever down, nobody restarts
    write, receivers_of = sink.write_message, receivers.get

    def emit(sender: str, outs: list[Out]) -> None:
        if not outs:
            return
        number = numbers[sender].message
        now = time.time_ns()  # one wall-clock stamp per batch a process sends
        for out in outs:
            msg = number(out)
            write(out.key, msg, now)  # encoded by the sink (the writer process's, if one)
            if observe is not None:
                observe(out.key, msg)
            inbox[(out.key, msg.tick)] = msg
            if faulty:  # held for a restarted process's re-synchronisation
                for r in receivers_of(out.key, ()):
                    if not plan.down(r, msg.tick):
                        held[r][out.key] = msg

    def inputs_of(name: str, logic, need, k: int):
        physical = {key: inbox.pop((key, t)) for key, t in plan.live_needs(need, start[name])}
        box = inboxes[name]
        if box is None:  # no impairment: what arrived is what is used
            return physical
        msgs, fates = receive(box, physical, logic.inputs(), k,
                              lambda key: keys.fate(name, key))
        emit(name, fates)
        return msgs

    def run(sender: str, logic, k: int) -> None:
        need = logic.needs(k)
        if need is not None:
            emit(sender, logic.step(k, inputs_of(sender, logic, need, k)))

    def restart(name: str, k: int) -> None:
        """A fresh process at tick k, re-synchronised like wire.process.serve does it."""
        logic = agents[name] = make[name]()
        key = getattr(logic, "resync_key", None)
        holder = getattr(logic, "resync_from", None)
        last = None
        if key is not None and holder is not None and not plan.down(holder, k):
            last = held[holder].get(key)
        logic.resume(last)
        numbers[name] = Numberer(name, k)
        inboxes[name] = inbox_for(rules, seed, name, per.tick)
        start[name], held[name] = k, {}

    n_ticks = per.n_ticks(duration)
    try:
        for k in range(n_ticks + 1):
            for name in plan.restarting_at(k):
                restart(name, k)
            emit("plant", plant.measure(k))
            for name, logic in list(agents.items()):
                if not (faulty and plan.down(name, k)):
                    run(name, logic, k)
            plant.apply(inputs_of("plant", plant, plant.needs(k), k), k)
            if k % per.system == 0:  # measurements nobody consumes (none is needed so old)
                for key in [key for key in inbox if key[1] <= k - 2 * per.system]:
                    del inbox[key]
            if k < n_ticks:
                plant.advance()
            if progress:
                progress(k * per.tick, duration)
        for name, num in numbers.items():
            if name in plan.never_back():
                continue  # killed: no end of stream
            back = plan.restart_tick(name)
            if back is not None and back > n_ticks:  # restarted after the end: an empty life
                num = Numberer(name, back)
            key = keys.eos(name)
            box = inboxes[name]
            msg = num.end_of_stream(key, dict(box.rejected) if box is not None else None)
            now = time.time_ns()
            sink.write_message(key, msg, now)
            if observe is not None:
                observe(key, msg)
    finally:
        fed = sink.close()
    if summarizer is not None and fed is not None:
        summarizer.take(fed)
    return time.perf_counter() - wall0
