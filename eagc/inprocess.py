"""Every process's logic in one process, messages handed over in memory, recorded to MCAP.

This is what ``eagc simulate`` records: the same logic objects, numbering and payload bytes
as the distributed lock-step run, on the same channel layout, so one analysis path
(``eagc report``, ``plot``, ``export``, ``verify``) serves both.
Order within a tick: plant measurements, generator agents, area agents, coordinator, then
the plant takes every u(k) and integrates — one order the lock-step semantics allow.
Where no generator agent's life or inbox differs from another's (no fault of one or of the
plant, no impairment), one bank runs every generator agent (agents.bank): the plant's meas
and the units' u pass as arrays and are recorded as batches (wire.outputs.OutBatch), with
the same bytes as a GenLogic per unit.
Process faults follow the same rules as the distributed run (wire.faults): a killed
process sends nothing, a restarted one starts afresh with its numbering from the restart
tick and re-synchronises from what its upper neighbour last received from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from agents.bank import GeneratorBank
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
from wire.outputs import BatchNumbering, Numberer, Out, OutBatch, batched
from wire.protocol import Keys, Message

# consecutive messages of one form a process sends that are recorded as one batch (the
# writer's bulk path: an area's commands to its units, 50 a tick on ACTIVSg2000)
GROUP_FROM = 16


def record_in_process(case: Case, control: str, path: Path, duration: float | None = None,
                      run_id: str = "simulate", scenario: str | None = None,
                      progress: Callable[[float, float], None] | None = None,
                      impairments: tuple = (), seed: int | None = None,
                      observe: Callable[[str, Message], None] | None = None,
                      summarizer: RunSummarizer | None = None,
                      generator_bank: bool = True) -> float:
    """Run the case with every layer's logic in this process; write ``path``. Returns wall s.

    ``impairments`` (rule tables) are added to the scenario's; ``seed`` replaces its seed.
    ``observe(key, message)`` sees every message as it is recorded, in the file's order.
    With ``summarizer`` the file is written by a writer process of its own
    (recordings.writer.WriterProcess), which decodes every recorded message and feeds it to
    ``summarizer`` in the file's order, on the second core; ``summarizer`` holds the run's
    summary on return (``eagc simulate`` builds its summary so, without reading the file
    back). ``generator_bank``: one bank of every generator agent where one fits
    (agents.bank; False: a GenLogic per unit, the same recording).
    """
    wall0 = time.perf_counter()
    library = f"eagc {package_version()}"
    # the writer process first: it starts its interpreter while this one builds the run
    sink = McapSink(path, library=library) if summarizer is None else WriterProcess(
        path, library, summarizer)
    try:  # a run that cannot start leaves no file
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
        plan = FaultPlan.for_case(case)
        gen_names = [f"gen/{g}" for g in case.gens.ids]
        # one bank for every generator agent while none differs from another (agents.bank)
        bankable = generator_bank and not rules and all(
            plan.kill_tick(name) is None for name in ("plant", *gen_names))
        bank = GeneratorBank(case, comp, per, control, keys) if bankable else None
        make = {} if bank is not None else {
            f"gen/{g}": (lambda g=g: GenLogic(case, comp, per, control, keys, str(g)))
            for g in case.gens.ids}
        make.update({f"area/{a}": (lambda a=a: AreaLogic(case, prm, control, keys, str(a)))
                     for a in case.areas.ids})
        make["coordinator"] = lambda: CoordinatorLogic(case, sp, per, control, keys)
        agents = {name: build() for name, build in make.items()}
        names = ["plant", *(gen_names if bank is not None else ()), *agents]
        numbers = {name: Numberer(name) for name in names}
        batch_numbers = BatchNumbering(numbers)  # the numbers of the bank's and meas batches
        seed = case.scenario.impairment_seed if seed is None else seed
        inboxes = {name: inbox_for(rules, seed, name, per.tick) for name in names}
        inbox: dict[tuple[str, int], Message] = {}
        start = dict.fromkeys(names, 0)  # tick each process's current life began
        receivers = {}  # input key -> the processes subscribed to it
        for name, logic in (("plant", plant), *agents.items()):
            for key in logic.inputs():
                receivers.setdefault(key, []).append(name)
        # the last message each process received, per key
        held: dict[str, dict[str, Message]] = {name: {} for name in names}
        sink.metadata("run", {"run_id": run_id, "case": case.name, "control": control,
                              "clock": "in-process", "speed": "", "duration_s": str(duration),
                              "eagc_version": package_version(), "git_commit": git_commit(),
                              "case_file": Path(case.source).name,
                              "scenario_file": Path(scenario).name if scenario else ""})
        describe(sink, case, scenario, {"rules": list(rules)}, seed)
    except BaseException:
        sink.discard()
        raise

    faulty = bool(plan.ticks)  # without faults nobody is ever down, nobody restarts
    # the bank's z_c go into the area agents, and the areas' batches of commands into the
    # bank, as columns (AreaLogic.take_zc_columns, GeneratorBank.take_command_columns)
    # where nothing else may see them as messages: no fault (nobody re-synchronises from
    # them), no observer
    area_names = [name for name in agents if name.startswith("area/")]
    as_columns = bank is not None and not faulty and observe is None
    zc_taken: dict[str, tuple[int, set[str]]] = {}  # per area: tick and keys taken so
    bank_cmds: dict[int, list[OutBatch]] = {}  # the areas' batches of commands, per tick
    write, receivers_of = sink.write_message, receivers.get

    def deliver(key: str, msg: Message) -> None:
        inbox[(key, msg.tick)] = msg
        if faulty:  # held for a restarted process's re-synchronisation
            for r in receivers_of(key, ()):
                if not plan.down(r, msg.tick):
                    held[r][key] = msg

    def emit(sender: str, outs: list[Out]) -> None:
        if not outs:
            return
        numberer = numbers[sender]
        now = time.time_ns()  # one wall-clock stamp per batch a process sends
        for out in batched(sender, outs, GROUP_FROM) if len(outs) >= GROUP_FROM else outs:
            if isinstance(out, OutBatch):  # numbered as one at a time would number them
                emit_batch(out, seqs=[numberer.take(key) for key in out.keys], now=now)
                continue
            msg = numberer.message(out)
            write(out.key, msg, now)  # encoded by the sink (the writer process's, if one)
            if observe is not None:
                observe(out.key, msg)
            deliver(out.key, msg)

    def emit_batch(batch: OutBatch, delivered: bool = True, seqs: list[int] | None = None,
                   now: int | None = None) -> None:
        """A batch's messages, each numbered by its sender (``seqs``: as numbered already);
        ``delivered``: into the inbox (the bank's inputs and outputs go to and from it as
        arrays)."""
        now = time.time_ns() if now is None else now
        seqs = batch_numbers.take(batch) if seqs is None else seqs
        sink.write_batch(batch, seqs, now)
        if delivered and as_columns and batch.kind == "zc":  # into the areas as columns
            f = batch.fields
            z_c, limited = batch.columns[f.index("z_c")], batch.columns[f.index("limited")]
            for name in area_names:
                zc_taken[name] = (batch.tick, agents[name].take_zc_columns(
                    batch.keys, z_c, limited, batch.t, batch.ttl))
            return
        if delivered and as_columns and batch.kind == "cmd":  # for the bank, as columns
            bank_cmds.setdefault(batch.tick, []).append(batch)
            return
        if delivered or observe is not None:
            for key, msg in zip(batch.keys, batch.messages(seqs), strict=True):
                if observe is not None:
                    observe(key, msg)
                if delivered:
                    deliver(key, msg)

    def run_bank(k: int) -> None:
        """Every generator agent's tick k (agents.bank): measurements and u as arrays."""
        due = per.command_due(k, control)
        if due is not None:  # what a down area did not send is not there
            for batch in bank_cmds.pop(due, ()):
                bank.take_command_columns(batch)
            bank.take_commands([inbox.pop((key, due), None) for key in bank.cmd_keys])
        for batch in bank.step(k, plant.generator_measurement(k).p_e):
            emit_batch(batch, delivered=batch.kind != "u")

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
        if need is not None and sender in zc_taken:  # what it took as columns at tick k
            tick, taken = zc_taken.pop(sender)
            need = [(key, t) for key, t in need if t != tick or key not in taken]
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
            if bank is None:
                emit("plant", plant.measure(k))
            else:
                emit_batch(plant.generator_batch(k), delivered=False)
                emit("plant", plant.area_local(k) + plant.monitor(k))
                run_bank(k)
            for name, logic in list(agents.items()):
                if not (faulty and plan.down(name, k)):
                    run(name, logic, k)
            if bank is None:
                plant.apply(inputs_of("plant", plant, plant.needs(k), k), k)
            else:
                plant.apply_fresh(bank.u)
            if k % per.system == 0:  # measurements nobody consumes (none is needed so old)
                for key in [key for key in inbox if key[1] <= k - 2 * per.system]:
                    del inbox[key]
                for tick in [tick for tick in bank_cmds if tick <= k - 2 * per.system]:
                    del bank_cmds[tick]
            if k < n_ticks:
                plant.advance()
            if progress:
                progress(k * per.tick, duration)
        batch_numbers.settle()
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
