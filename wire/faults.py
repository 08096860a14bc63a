"""Process faults of a scenario in ticks, and what they mean for who waits for what (pure).

A process faulted at ``kill_at`` is killed (SIGKILL) when its own clock reaches that tick:
it sends nothing for that tick or later. Restarted at ``restart_at``, it sends again from
that tick on, and gets nothing sent for a tick before it (it may have missed it while it
started). Every other process knows the schedule, so in lock-step nobody waits for a dead
peer and the run stays reproducible bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

from wire.protocol import expected_sender


@dataclass(frozen=True)
class FaultPlan:
    """The faults of a run in base ticks: process -> (kill tick, restart tick or None)."""

    ticks: dict[str, tuple[int, int | None]]

    @classmethod
    def of(cls, faults, tick: float) -> FaultPlan:
        """From the scenario's ``Fault`` records (times in s) and the base tick (s)."""
        return cls({f.process: (round(f.kill_at / tick),
                                None if f.restart_at is None else round(f.restart_at / tick))
                    for f in faults})

    @classmethod
    def for_case(cls, case) -> FaultPlan:
        """The faults of a loaded case's scenario, in its base ticks."""
        return cls.of(case.scenario.faults, float(case.control["component_period_s"]))

    def down(self, process: str, tick: int) -> bool:
        """Whether ``process`` sends nothing for ``tick`` (killed and not yet restarted)."""
        span = self.ticks.get(process)
        if span is None:
            return False
        kill, restart = span
        return kill <= tick and (restart is None or tick < restart)

    def kill_tick(self, process: str) -> int | None:
        span = self.ticks.get(process)
        return None if span is None else span[0]

    def restart_tick(self, process: str) -> int | None:
        span = self.ticks.get(process)
        return None if span is None else span[1]

    def never_back(self) -> list[str]:
        """Processes killed and not restarted (they never send an end of stream)."""
        return [p for p, (_, r) in self.ticks.items() if r is None]

    def restarting_at(self, tick: int) -> list[str]:
        return [p for p, (_, r) in self.ticks.items() if r == tick]

    def live_needs(self, need: list[tuple[str, int]], start: int = 0) -> list[tuple[str, int]]:
        """The (key, tick) messages still to wait for: not from a dead sender, not sent before
        the receiver's own (re)start tick ``start``."""
        if not self.ticks and not start:
            return need
        return [(key, t) for key, t in need
                if t >= start and not self.down(expected_sender(key) or "", t)]


NO_FAULTS = FaultPlan({})
