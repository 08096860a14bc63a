"""Starting a run's processes: each one is spawned before its work is known, imports its
code while the launcher prepares the run (power flow, router), then takes its entry point
and arguments over a pipe. Imports nothing heavy: ``eagc run`` starts the children first.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import pickle
import signal
import subprocess
import sys
from multiprocessing.connection import Connection
from typing import Any

from wire.supervision import supervising

# entry points ("module:function") by layer: each process imports its own code, the
# launcher none of it
ENTRY = {"plant": "plant_sim.process:main", "gen": "agents.process:gen_main",
         "area": "agents.process:area_main", "coordinator": "coordinator.process:main",
         "recorder": "recordings.recorder:main", "host": "agents.host:main"}


def entry_point(process: str) -> str:
    """The entry point of a process named like 'gen/G1', 'plant'."""
    return ENTRY[process.partition("/")[0]]


def start_order(gen_ids: list[str], area_ids: list[str]) -> list[str]:
    """Every process of a run, in the order they are started: recorder first, plant last."""
    return (["recorder", "coordinator", *(f"area/{a}" for a in area_ids),
             *(f"gen/{g}" for g in gen_ids), "plant"])


def start_ignoring_sigint(p: mp.process.BaseProcess | ExecProcess) -> None:
    """Start a child that ignores SIGINT and SIGHUP (the disposition survives the exec). A Ctrl-C in a
    terminal reaches the whole process group; the launcher alone takes it and stops every
    child with SIGTERM, so none is interrupted in the middle of its imports (a traceback).
    A SIGINT meanwhile stays pending for the launcher (blocked, not lost)."""
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGHUP})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    hangup = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with supervising():  # it dies with this process (wire.supervision)
            p.start()
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGHUP, hangup)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def wait_for_work(name: str, module: str, conn: Connection) -> None:
    """A pre-started process: import ``module``, then run what the launcher sends
    ((entry point, args) for ``wire.process.run_process``); end quietly on no work."""
    from wire.supervision import die_with_supervisor

    die_with_supervisor()
    importlib.import_module(module)
    from wire.process import run_process

    try:
        fn, args = conn.recv()
    except (EOFError, OSError):  # the launcher stopped before the run (bad input, Ctrl-C)
        return
    finally:
        conn.close()
    run_process(name, fn, *args)


def stop_resource_tracker() -> None:
    """End multiprocessing's resource tracker (a process the first spawned child starts) once
    no spawned child is left: left to see its last user's exit by itself, it outlived the
    launcher by a few milliseconds, a process of the run still in its process group
    (measured). Spawned children hold its pipe too, so it would wait for them: with one
    alive it is left alone. multiprocessing starts it again when it spawns once more."""
    from multiprocessing import resource_tracker

    if mp.active_children():
        return
    stop = getattr(resource_tracker._resource_tracker, "_stop", None)
    if stop is not None:
        stop()


class Prestarted:
    """Processes spawned (``spawn`` start method) before the run is configured, one per
    name; ``give(name, fn, *args)`` hands one its work, ``release()`` ends the others."""

    def __init__(self, names: list[str]):
        ctx = mp.get_context("spawn")
        self.waiting: dict[str, tuple[mp.process.BaseProcess, Connection]] = {}
        for name in names:
            recv, send = ctx.Pipe(duplex=False)
            module = entry_point(name).partition(":")[0]
            p = ctx.Process(target=wait_for_work, args=(name, module, recv), name=name)
            start_ignoring_sigint(p)
            recv.close()
            self.waiting[name] = (p, send)

    def give(self, name: str, fn: str, *args: Any) -> mp.process.BaseProcess | None:
        """The process pre-started for ``name``, now running ``fn(*args)`` (None: none left)."""
        if name not in self.waiting:
            return None
        p, conn = self.waiting.pop(name)
        try:
            conn.send((fn, args))
        finally:
            conn.close()
        return p

    def release(self) -> None:
        """End every process still waiting for work (the run stopped before it started):
        SIGTERM, which ends it silently wherever it is in its imports."""
        waiting, self.waiting = self.waiting, {}
        for p, conn in waiting.values():
            conn.close()
            p.terminate()
        for p, _ in waiting.values():
            p.join(2.0)
            if p.is_alive():
                p.kill()
                p.join()


class ExecProcess:
    """A child started by a fresh exec of ``prefix + [python, -m, eagc.child, NAME]`` (e.g.
    ``ip netns exec NS`` in front: a process of another network namespace), its work
    (entry point and arguments, pickled) on its stdin. Offers what the launcher uses of a
    ``multiprocessing`` process: pid, sentinel, exitcode, join, is_alive, terminate, kill."""

    def __init__(self, name: str, fn: str, args: tuple, prefix: list[str]):
        self.name, self.fn, self.args, self.prefix = name, fn, args, prefix
        self.popen: subprocess.Popen | None = None
        self.pid: int | None = None
        self.sentinel: int | None = None

    def start(self) -> None:
        self.popen = subprocess.Popen([*self.prefix, sys.executable, "-m", "eagc.child",
                                       self.name], stdin=subprocess.PIPE)
        self.pid = self.popen.pid
        self.sentinel = os.pidfd_open(self.pid)  # readable once it has ended
        try:
            self.popen.stdin.write(pickle.dumps((self.fn, self.args)))  # type: ignore[union-attr]
            self.popen.stdin.close()  # type: ignore[union-attr]
        except BrokenPipeError:  # ended at once (a namespace that is not there): exit code says
            pass

    @property
    def exitcode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def join(self, timeout: float | None = None) -> None:
        try:
            self.popen.wait(timeout)  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            pass

    def is_alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def terminate(self) -> None:
        if self.is_alive():
            self.popen.terminate()  # type: ignore[union-attr]

    def kill(self) -> None:
        if self.is_alive():
            self.popen.kill()  # type: ignore[union-attr]


def exec_main(name: str) -> None:
    """The far side of ``ExecProcess``: read the work from stdin and run it."""
    from wire.supervision import die_with_supervisor

    die_with_supervisor()
    fn, args = pickle.loads(sys.stdin.buffer.read())
    from wire.process import run_process

    run_process(name, fn, *args)


if __name__ == "__main__":
    exec_main(sys.argv[1])
