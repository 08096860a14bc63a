"""Children never outlive the process that started them.

The launcher of a run exports its pid in ``EAGC_SUPERVISOR_PID`` while it starts a
child; every child calls :func:`die_with_supervisor` first thing. On Linux it asks the
kernel (``prctl(PR_SET_PDEATHSIG, SIGTERM)``) to send it SIGTERM when its parent dies,
whatever killed the parent (SIGKILL included); elsewhere a thread watches the parent pid.
Either way a child whose parent is already gone by then (the race between its start and
the prctl) ends at once. SIGTERM stops a child as Ctrl-C does (the recorder finishes its
file). A process started by hand has no supervisor and is left alone.

The kernel sends the signal each time the child is handed to a new parent: from the
launcher's thread that started it to another of its threads as they die, then to init
(measured: three SIGTERMs a child after a launcher's SIGKILL); a child takes the first
(wire.process). A supervised child told to stop ends within the grace its launcher gives
it (``STOP_GRACE_S``), even when that launcher is gone and its stop hangs: ``bound_stop``
has the kernel end it (SIGALRM, whose default action ends a process whatever its threads
are doing) one second after the grace.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator

SUPERVISOR_ENV = "EAGC_SUPERVISOR_PID"
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
STOP_GRACE_S = 5  # s a stopped child has to end before its launcher kills it


@contextlib.contextmanager
def supervising() -> Iterator[None]:
    """Children started inside this block are supervised by this process (the variable is
    set only meanwhile, so nothing else this process starts inherits it)."""
    before = os.environ.get(SUPERVISOR_ENV)
    os.environ[SUPERVISOR_ENV] = str(os.getpid())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(SUPERVISOR_ENV, None)
        else:
            os.environ[SUPERVISOR_ENV] = before


def supervised() -> bool:
    """This process was started by a supervisor (``eagc run``)."""
    return bool(os.environ.get(SUPERVISOR_ENV))


def die_with_supervisor() -> None:
    """In a child: be stopped (SIGTERM) when the supervisor that started it dies."""
    pid = os.environ.get(SUPERVISOR_ENV)
    if not pid or not pid.isdigit():
        return
    parent = int(pid)
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # gone before the prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)
        return
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # Ctrl-C, kill, closed terminal


def ignore_stop_signals() -> None:
    """Ignore every stop signal from now on (a process whose outcome is decided); one taken
    just before, whose KeyboardInterrupt comes while this runs, is absorbed."""
    while True:
        try:
            for sig in STOP_SIGNALS:
                signal.signal(sig, signal.SIG_IGN)
            return
        except KeyboardInterrupt:
            continue


def bound_stop() -> None:
    """In a supervised child told to stop: be ended by the kernel if still there one second
    after ``STOP_GRACE_S`` (the launcher, alive, acts first; gone, nothing else would)."""
    if supervised():
        signal.alarm(STOP_GRACE_S + 1)


def _watch_parent(parent: int, every_s: float = 0.2) -> None:
    while os.getppid() == parent:
        time.sleep(every_s)
    os.kill(os.getpid(), signal.SIGTERM)
