"""Optional cProfile of a run's processes, Zenoh callbacks included (a development aid).

With ``EAGC_PROFILE_DIR`` set, every process started through ``wire.process.run_process``
profiles its main thread and every subscriber callback (each on the Zenoh thread that runs
it: a thread's profiler is switched on for the callback and off after it), and writes one
pstats file per process, ``<dir>/<process name with / as _>.prof``, when it ends. Unset,
nothing is wrapped and nothing is measured.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

PROFILE_DIR = os.environ.get("EAGC_PROFILE_DIR")  # read once, at import
_profiles: dict[int, cProfile.Profile] = {}  # by OS thread id
_lock = threading.Lock()


def enabled() -> bool:
    return PROFILE_DIR is not None


def problem() -> str | None:
    """Why ``EAGC_PROFILE_DIR`` cannot take the profiles (None: unset, or a writable folder,
    made if need be): a run checks it before it starts any process."""
    if PROFILE_DIR is None:
        return None
    try:
        Path(PROFILE_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"EAGC_PROFILE_DIR={PROFILE_DIR}: {exc.strerror or exc}"
    if not os.access(PROFILE_DIR, os.W_OK):
        return f"EAGC_PROFILE_DIR={PROFILE_DIR}: not writable"
    return None


def _profile_of_thread() -> cProfile.Profile:
    tid = threading.get_ident()
    prof = _profiles.get(tid)
    if prof is None:
        with _lock:
            prof = _profiles.setdefault(tid, cProfile.Profile())
    return prof


def profiled(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` itself, or (profiling on) ``fn`` measured on the thread that calls it."""
    if PROFILE_DIR is None:
        return fn

    def wrapper(*args: Any) -> Any:
        prof = _profile_of_thread()
        prof.enable()
        try:
            return fn(*args)
        finally:
            prof.disable()

    return wrapper


def dump(process: str) -> None:
    """Write every thread's profile of this process as one pstats file (profiling on)."""
    if PROFILE_DIR is None or not _profiles:
        return
    with _lock:
        profs = list(_profiles.values())
    for p in profs:
        p.disable()
    stats = pstats.Stats(profs[0])
    for p in profs[1:]:
        stats.add(p)
    Path(PROFILE_DIR).mkdir(parents=True, exist_ok=True)
    stats.dump_stats(str(Path(PROFILE_DIR) / f"{process.replace('/', '_')}.prof"))
