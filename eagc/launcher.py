"""``eagc run``: start every process of a run, watch them, stop them, summarise the recording.

The launcher opens an embedded Zenoh router on loopback (unless ``--connect`` names one),
starts the recorder, the coordinator, the area agents, the generator agents and the plant
as separate processes with the ``spawn`` start method, shows progress (it asks the plant
for its newest grid message twice a second), reports a process that dies (its name and
exit code, or the loss of its liveliness token), stops everything on Ctrl-C, and finally
writes ``summary.json``: the summary the recorder built from every message it wrote to
``run.mcap`` (stored in the file), or, if the file has none, one read back from it. The
processes themselves are spawned beforehand (eagc.child). A process the scenario faults
kills itself at its fault time; the launcher starts it again at the restart time (in
lock-step at once: it waits for the restart tick itself, and the plant waits for it).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, replace
from multiprocessing.connection import wait as wait_for_exits
from pathlib import Path

from eagc.child import (
    ExecProcess,
    Prestarted,
    entry_point,
    start_ignoring_sigint,
    start_order,
    stop_resource_tracker,
)
from eagc.errors import UsageError
from eagc.safefiles import write_atomically
from topology import load_case
from topology.case import Case
from wire.faults import FaultPlan
from wire.process import freeze_heap, run_case, run_process
from wire.protocol import Keys, decode, decode_or_none
from wire.runconf import RunConfig, new_nonce, new_run_id, process_names
from wire.supervision import STOP_GRACE_S, STOP_SIGNALS, ignore_stop_signals
from wire.transport import Node, free_tcp_endpoint, open_router


class Stopped(KeyboardInterrupt):
    """The launcher got SIGTERM or SIGHUP: the run stops as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_stopped(signum: int, frame: object) -> None:
    raise Stopped(signum)


def stop_on_signals() -> None:
    """SIGTERM (a plain kill, a container stop) and SIGHUP (a closed terminal) stop the
    run as Ctrl-C does: the children are stopped, the recording finished, and
    summary.json says the run is incomplete and why."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_stopped)
        signal.signal(signal.SIGHUP, _raise_stopped)


HOSTED_GRACE_S = 10.0  # a hosted agent's token gone, its host alive: how long until it counts
_failure: list[str] = []  # why the run failed, for its summary.json (set by _died)


@dataclass
class Child:
    name: str
    proc: mp.process.BaseProcess


def _target(conf: RunConfig, name: str, mcap_path: Path, resume: int | None = None,
            work: dict | None = None) -> tuple:
    """(entry point, args...) of process ``name``; ``resume``: the tick a faulted agent or
    coordinator is started again at; ``work``: what each host of the run carries."""
    layer, _, ident = name.partition("/")
    if layer == "host":
        args = (conf, work[name])  # type: ignore[index]
    elif layer == "recorder":
        args: tuple = (conf, str(mcap_path))
    else:  # an agent names its generator or area; the plant and the coordinator nothing
        args = (conf, ident) if ident else (conf,)
    return (entry_point(name), *args, *(() if resume is None else (resume,)))


def launch(conf: RunConfig, out_dir: Path, connect: str | None = None,
           quiet: bool = False, prestarted: Prestarted | None = None,
           deployment=None) -> int:
    """Run every process of ``conf``; returns the exit code of the run. ``prestarted``:
    processes already spawned (eagc.child), which then get their work instead of new ones.
    ``deployment`` (eagc.deployment.Deployment): agents on hosts, processes at sites (each
    site a router of its own, in its network namespace if it names one). The caller's
    handlers of the stop signals are its own again when it returns."""
    main = threading.current_thread() is threading.main_thread()
    handlers = [signal.getsignal(sig) for sig in STOP_SIGNALS] if main else []
    try:
        return _launch(conf, out_dir, connect, quiet, prestarted, deployment)
    finally:
        for sig, handler in zip(STOP_SIGNALS, handlers, strict=False):
            signal.signal(sig, handler)


def _ignore_stop_signals() -> None:
    """While the run stops and its summary is written: a second Ctrl-C or kill would cut
    that short (measured: a second Ctrl-C 0.3 s after the first, and no summary.json)."""
    if threading.current_thread() is threading.main_thread():
        ignore_stop_signals()


def _launch(conf: RunConfig, out_dir: Path, connect: str | None, quiet: bool,
            prestarted: Prestarted | None, deployment) -> int:
    case = load_case(conf.case, conf.scenario)
    duration = conf.duration or case.scenario.duration_s
    mcap_path = out_dir / "run.mcap"
    stop_on_signals()
    _failure.clear()
    router = None
    ctx = mp.get_context("spawn")
    children: dict[str, Child] = {}
    status = 0
    t_start = time.monotonic()
    host_of = {} if deployment is None else deployment.host_of()
    site_routers: list = []
    names = start_order([str(g) for g in case.gens.ids], [str(a) for a in case.areas.ids])
    if deployment is not None:
        names = deployment.processes(names)
        if deployment.sites:  # the launcher joins the first site's router
            conf = replace(conf, endpoint=deployment.sites[0].router)
    try:
        work = None
        if host_of:  # the plant bundles each host's inputs (wire.bundle)
            conf = replace(conf, hosted=tuple((a, h.partition("/")[2])
                                              for a, h in host_of.items()))
        if host_of:  # the case loaded once more, as the agents run it (control mode and the
            # lifetimes the delays need: wire.process.run_case); each host gets its part
            from agents.host import build_host_work

            work = build_host_work(conf, run_case(conf), deployment.hosts)
        if deployment is not None and deployment.sites:
            site_routers = _open_site_routers(deployment)
        router = None if connect or site_routers else open_router(conf.endpoint)
        with Node(conf.endpoint, conf.run_id, "launcher", nonce=conf.run_nonce) as node:
            if connect and (live := node.live(f"eagc/{conf.run_id}/alive/**")):
                raise UsageError(f"run id {conf.run_id} is already live on {connect} "
                                 f"({', '.join(live)}); choose another --run-id")
            node.announce(unique=bool(connect))  # a second launcher of this id is refused
            lq = node.watch_liveliness(f"eagc/{conf.run_id}/alive/**")
            eq = node.subscribe(f"eagc/{conf.run_id}/*/*/eos")
            def conf_of(name: str) -> RunConfig:  # its site's router
                return conf if deployment is None else replace(
                    conf, endpoint=deployment.endpoint_of(name, conf.endpoint))

            def start(name: str, fn, *args) -> None:
                site = None if deployment is None else deployment.site(name)
                p = prestarted.give(name, fn, *args) if prestarted else None
                if p is None and site is not None and site.namespace:  # a fresh exec there
                    p = ExecProcess(name, fn, args, ["ip", "netns", "exec", site.namespace])
                    start_ignoring_sigint(p)
                elif p is None:  # not pre-started, or a faulted process's second life
                    p = ctx.Process(target=run_process, args=(name, fn, *args), name=name)
                    start_ignoring_sigint(p)
                children[name] = Child(name, p)
                if not quiet:
                    print(f"eagc run: started {name} (pid {p.pid})", file=sys.stderr, flush=True)

            for name in names:
                start(name, *_target(conf_of(name), name, mcap_path, work=work))
            # what the summary at the end needs, imported while the run goes
            threading.Thread(target=_import_for_summary, daemon=True).start()
            freeze_heap()  # the launcher, too, waits and exits cheaper
            if not quiet:
                print(f"eagc run: {len(children)} processes, run id {conf.run_id}, "
                      f"endpoint {conf.endpoint}", file=sys.stderr, flush=True)
            status = _monitor(children, lq, lambda: _plant_tick(node, conf), eq, case,
                              duration, conf, quiet,
                              lambda name, k: start(name, *_target(conf_of(name), name,
                                                                   mcap_path, k)),
                              ours=node.ours, host_of=host_of)
            if status == 0:  # while the processes close their sessions
                from recordings.report import recorded_summary, summarize_recording

                summary = (recorded_summary(mcap_path)  # the recorder's, from every message
                           or summarize_recording(mcap_path, case).summary)
                status = _await_exits(children, set(FaultPlan.for_case(case).ticks))
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Stopped) else signal.SIGINT
        status = 128 + signum
        _failure[:] = [f"interrupted by {signal.Signals(signum).name}"]
        print(f"eagc run: {_failure[0]}, stopping every process", file=sys.stderr, flush=True)
    finally:
        _ignore_stop_signals()  # until launch returns
        _stop_all(children)
        stop_resource_tracker()
        if router is not None:
            router.close()
        _close_site_routers(site_routers)
    wall_s = round(time.monotonic() - t_start, 3)
    if status == 0:
        summary["wall_s"] = wall_s
        try:
            write_atomically(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
        except OSError as exc:  # a full disk: said in one line, nothing half-written
            raise UsageError(f"cannot write {out_dir / 'summary.json'} ({exc.strerror}); "
                             f"the recording is in {mcap_path}") from None
        if not quiet:
            worst = max(abs(v) for v in summary["freq_dev_final_hz"].values()) * 1e3
            print(f"{case.name} {conf.control} ({conf.clock}): {duration:g} s simulated in "
                  f"{summary['wall_s']:.2f} s wall; max |df| at the end {worst:.3f} mHz; "
                  f"wrote {out_dir}/summary.json and {mcap_path}", file=sys.stderr)
        if conf.clock == "realtime" and duration / wall_s < conf.speed / 2:
            print(f"eagc run: warning: ran at {duration / wall_s:.1f}x the wall clock, not "
                  f"the --speed {conf.speed:g} asked for (the processes could not keep up)",
                  file=sys.stderr)
    else:
        why = _failure[0] if _failure else "failed"
        _write_incomplete_summary(out_dir, mcap_path, case, conf, duration, why, wall_s)
        if status < 128:
            print(f"eagc run: failed; the recording so far is in {mcap_path}", file=sys.stderr)
    return status


def _write_incomplete_summary(out_dir: Path, mcap_path: Path, case: Case, conf: RunConfig,
                              duration: float, why: str, wall_s: float) -> None:
    """summary.json of a run that did not finish: ``complete: false`` and why, with what
    the recording so far holds (its metrics, when they can be computed)."""
    summary: dict = {"case": case.name, "control": conf.control, "duration_s": duration}
    try:
        from recordings.report import summarize_recording

        summary.update(summarize_recording(mcap_path, case).summary)
    except Exception as exc:  # nothing usable recorded: say so, keep the reason
        summary["metrics_unavailable"] = f"{type(exc).__name__}: {exc}"
    summary["complete"] = False
    summary["incomplete_reason"] = why
    summary["wall_s"] = wall_s
    try:
        write_atomically(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    except OSError as exc:
        print(f"eagc run: cannot write {out_dir / 'summary.json'} ({exc.strerror})",
              file=sys.stderr)


def _import_for_summary() -> None:
    import recordings.report  # noqa: F401


def _plant_tick(node: Node, conf: RunConfig) -> int | None:
    """The tick of the plant's newest grid message (None before the first or no answer)."""
    answer = node.ask(Keys(conf.run_id).grid(), timeout_s=0.2)
    return decode_or_none(answer).tick if answer else None  # type: ignore[union-attr]


def _monitor(children: dict[str, Child], lq: queue.Queue, plant_tick, eq: queue.Queue,
             case: Case, duration: float, conf: RunConfig, quiet: bool, restart,
             grace_s: float = 0.05, ours=lambda item: True,
             host_of: dict[str, str] | None = None) -> int:
    """Watch exit codes, liveliness and progress until every child has ended or the recorder
    has closed its complete file; start a faulted
    process again when its restart is due (``restart(name, tick)``). Sleeps on the children's
    exit (``wait`` on their sentinels) between checks; asks the plant for its tick
    (``plant_tick()``) only to show progress or to time a real-time restart. ``host_of``:
    hosted agent -> its host (a hosted agent's lost token is its host's loss; its host
    restarts it after a scheduled fault)."""
    host_of = host_of or {}
    tick = float(case.control["component_period_s"])
    plan = FaultPlan.for_case(case)
    lead = 1 + round(max(float(case.control[p]) for p in (
        "area_period_s", "system_period_s", "agc_period_s")) / tick)
    label = f"run {case.name} {conf.control} {conf.clock}"
    last_print, t_sim = 0.0, 0.0
    ended: set[str] = set()
    finished: set[str] = set()  # sent their end-of-stream message
    vanished: dict[str, int] = {}  # token gone at (ns), not yet explained
    faulted: set[str] = set()  # killed by their scheduled fault
    pending: dict[str, int] = {}  # faulted, to start again at this tick
    restarted_ns: dict[str, int] = {}  # when a faulted process was started again
    while True:
        _drain(eq, lambda item: finished.add(decode(item.payload).sender)
               if ours(item) else None)  # another run's or a replay's eos: not ours
        _drain(lq, lambda item: vanished.setdefault(item[0], item[2])
               if not item[1] and (item[0] in children or item[0] in host_of) else None)
        now = time.monotonic()
        show = not quiet and now - last_print > 0.5
        timing = conf.clock == "realtime" and bool(pending)
        if (show or timing) and (k_now := plant_tick()) is not None:
            t_sim = k_now * tick
        for name, k in list(pending.items()):
            # lock-step: at once (it waits for its tick); real time: when the plant is there,
            # or at once if that is past the end (it then just ends, with its eos)
            if conf.clock == "lockstep" or t_sim >= k * tick - 1e-9 or k * tick > duration:
                del pending[name]
                ended.discard(name)
                restarted_ns[name] = time.time_ns()
                restart(name, k)
        for who, t_ns in list(vanished.items()):
            if who in finished or (who in plan.ticks and t_ns < restarted_ns.get(who, 1 << 62)):
                del vanished[who]  # ended, or the life its scheduled fault ends (exit code)
            elif who in host_of and (host_code := children[host_of[who]].proc.exitcode) == 0:
                del vanished[who]  # its host ended well: so did it
            elif (who in host_of and host_code is None
                  and time.time_ns() - t_ns < HOSTED_GRACE_S * 1e9):
                pass  # its host lives on: an agent ending (its eos on the way), or one whose
                # failure its host is about to report (its exit code then says)
            elif time.time_ns() - t_ns > grace_s * 1e9:
                k_lost = plant_tick()
                proc = children[host_of.get(who, who)].proc
                proc.join(2.0)
                code = proc.exitcode
                if code == 0:  # ended normally without an end-of-stream (the recorder)
                    del vanished[who]
                    continue
                if who in host_of:  # every agent of the host is lost with it
                    _lost_agents(host_of, host_of[who], vanished, t_ns)
                return _died(host_of.get(who, who), code,
                             None if k_lost is None else k_lost * tick, proc.pid, t_ns)
        for c in list(children.values()):
            code = c.proc.exitcode
            if code is None or c.name in ended:
                continue
            ended.add(c.name)
            k_plant = plant_tick() if c.name in plan.ticks else None
            if (code == -signal.SIGKILL and c.name in plan.ticks and c.name not in faulted
                    and (k_plant is None or k_plant >= plan.ticks[c.name][0] - lead)):
                # its scheduled fault (killed before the plant got near it: someone else;
                # a process's clock leads the plant's by at most its period)
                faulted.add(c.name)
                k_kill, k_back = plan.ticks[c.name]
                again = "" if k_back is None else f", back at {k_back * tick:g} s"
                if not quiet:
                    print(f"eagc run: {c.name} killed at {k_kill * tick:g} s (scenario "
                          f"fault{again})", file=sys.stderr, flush=True)
                if k_back is not None:
                    pending[c.name] = k_back
                continue
            if code != 0:
                k_lost = k_plant if k_plant is not None else plant_tick()
                if c.name.startswith("host/"):
                    time.sleep(grace_s)  # its agents' tokens vanish with it
                    _drain(lq, lambda item: vanished.setdefault(item[0], item[2])
                           if not item[1] else None)
                    _lost_agents(host_of, c.name, vanished, time.time_ns())
                return _died(c.name, code, None if k_lost is None else k_lost * tick,
                             lost_ns=vanished.get(c.name, time.time_ns()))
        # done when all have ended, or (sooner) when the recorder has closed its complete
        # file: the others are then only closing their sessions (checked in _await_exits)
        if not pending and (len(ended) == len(children) or "recorder" in finished):
            if not quiet:
                print(f"{label}: {duration:6.1f}/{duration:.1f} s (100 %)", file=sys.stderr)
            return 0
        if show:
            last_print = now
            print(f"{label}: {t_sim:6.1f}/{duration:.1f} s ({100 * t_sim / duration:3.0f} %)",
                  file=sys.stderr, flush=True)
        running = [c.proc.sentinel for c in children.values() if c.name not in ended]
        wait_for_exits(running, timeout=0.02 if timing else 0.05)


def _await_exits(children: dict[str, Child], faulted: set[str], grace_s: float = 10.0) -> int:
    """After a complete run: wait for every process to exit; 1 (and the reason on stderr)
    if one ends with an error meanwhile. A process in ``faulted`` may have ended by its
    scheduled SIGKILL."""
    deadline = time.monotonic() + grace_s
    for c in children.values():
        c.proc.join(max(0.0, deadline - time.monotonic()))
        code = c.proc.exitcode
        if code is None:
            print(f"eagc run: process {c.name} did not exit within {grace_s:g} s of the "
                  "end", file=sys.stderr, flush=True)
            return 1
        if code != 0 and not (code == -signal.SIGKILL and c.name in faulted):
            return _died(c.name, code)
    return 0


def _died(name: str, code: int | None, t_sim: float | None = None,
          pid: int | None = None, lost_ns: int | None = None) -> int:
    """Report a process that died (when it was seen lost: the plant's simulated time, if
    it answers, and the wall clock) and its exit code, or one that still runs but lost
    its token (stopped, hung); the run's exit status 1."""
    at = "" if t_sim is None else f" at t = {t_sim:.2f} s simulated"
    if lost_ns is not None:
        print(f"eagc run: lost {name}{at} (wall clock {lost_ns / 1e9:.6f})", file=sys.stderr,
              flush=True)
    if code is None:
        what = "is stopped (SIGSTOP)" if _proc_state(pid) == "T" else "no longer answers"
        _failure[:] = [f"process {name} {what}: its liveliness token vanished{at}"]
    else:
        how = (f", {signal.Signals(-code).name}" if code < 0 and -code in
               signal.valid_signals() else "")
        _failure[:] = [f"process {name} died{at} (exit code {code}{how})"]
    print(f"eagc run: {_failure[0]}", file=sys.stderr, flush=True)
    return 1


def _lost_agents(host_of: dict[str, str], host: str, vanished: dict[str, int],
                 t_ns: int) -> None:
    """Say that every agent of a dead host is lost (when its token vanished, if seen)."""
    for agent, h in host_of.items():
        if h == host:
            at = vanished.get(agent, t_ns)
            print(f"eagc run: lost {agent} on {host} (wall clock {at / 1e9:.6f})",
                  file=sys.stderr, flush=True)


def _open_site_routers(deployment) -> list:
    """A Zenoh router per site, each joining the routers of the sites before it: embedded
    here for a site without a namespace, else a router process started in its namespace
    (a fresh exec). Returns them once each answers."""
    from wire.transport import probe

    routers: list = []
    try:
        for i, site in enumerate(deployment.sites):
            others = [s.router for s in deployment.sites[:i]]
            if site.namespace is None:
                routers.append(open_router(site.router, others))
            else:
                p = ExecProcess(f"router/{site.name}", "wire.transport:run_router",
                                (site.router, others),
                                ["ip", "netns", "exec", site.namespace])
                start_ignoring_sigint(p)
                routers.append(p)
        for site, r in zip(deployment.sites, routers, strict=True):
            deadline = time.monotonic() + 20.0
            while isinstance(r, ExecProcess):
                if r.exitcode is not None:
                    raise UsageError(f"the router of site {site.name} (namespace "
                                     f"{site.namespace}) ended at once (exit code {r.exitcode})")
                try:
                    probe(site.router)
                    break
                except Exception:
                    if time.monotonic() > deadline:
                        raise UsageError(f"the router of site {site.name} does not answer on "
                                         f"{site.router}") from None
                    time.sleep(0.1)
    except BaseException:
        _close_site_routers(routers)
        raise
    return routers


def _close_site_routers(routers: list) -> None:
    for r in routers:
        if isinstance(r, ExecProcess):
            r.terminate()
        else:
            r.close()
    for r in routers:
        if isinstance(r, ExecProcess):
            r.join(3.0)
            if r.is_alive():
                r.kill()
                r.join()


def _proc_state(pid: int | None) -> str:
    """A Linux process's state letter (R, S, T...), '' if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rpartition(")")[2].split()[0]
    except (OSError, IndexError, TypeError):
        return ""


def _drain(q: queue.Queue, fn) -> None:
    while True:
        try:
            item = q.get_nowait()
        except queue.Empty:
            return
        try:
            fn(item)
        except ValueError:
            pass


def _stop_all(children: dict[str, Child], grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM to every live child (the recorder last, so it records their ends), then wait.
    A running process takes it like Ctrl-C; one still starting up just ends, silently."""
    order = [c for n, c in children.items() if n != "recorder"]
    if "recorder" in children:
        order.append(children["recorder"])
    for c in order:
        # a child may end (and be reaped) between the check and the signal: nothing to stop
        if c.proc.is_alive():
            with contextlib.suppress(ProcessLookupError):
                os.kill(c.proc.pid, signal.SIGTERM)
                os.kill(c.proc.pid, signal.SIGCONT)  # a stopped (SIGSTOP) one takes it too
        if c.name == "recorder":
            c.proc.join(grace_s)
    deadline = time.monotonic() + grace_s
    for c in order:
        c.proc.join(max(0.0, deadline - time.monotonic()))
        if c.proc.is_alive():
            c.proc.terminate()
            c.proc.join(1.0)
        if c.proc.is_alive():
            c.proc.kill()
            c.proc.join()


def default_config(case: str, control: str, clock: str, speed: float, duration: float | None,
                   scenario: str | None, run_id: str | None, connect: str | None,
                   solve_operating_point: bool = True, nonce: str | None = None) -> RunConfig:
    """The run's configuration; validates the case. With ``solve_operating_point`` the power
    flow is solved once here and its operating point handed to every agent. ``nonce``: the
    run nonce (hex; default a fresh one)."""
    loaded = load_case(case, scenario)
    p_ref = schedule = None
    if solve_operating_point:
        from plant_sim.measure import operating_point
        from plant_sim.model import build_plant

        p, s = operating_point(*build_plant(loaded))
        p_ref, schedule = tuple(float(v) for v in p), tuple(float(v) for v in s)
    return RunConfig(case=case, control=control, run_id=run_id or new_run_id(loaded.name, control),
                     endpoint=connect or free_tcp_endpoint(), clock=clock, speed=speed,
                     duration=duration, scenario=scenario, p_ref=p_ref, tie_schedule=schedule,
                     nonce=nonce or new_nonce())


__all__ = ["default_config", "launch", "process_names"]
