"""Shared fixtures: closed-loop runs are computed once per session and reused."""

from __future__ import annotations

import functools

import pytest

from eagc.simulate import SimulationResult, simulate
from topology import load_case


@functools.cache
def run(case: str, control: str, duration: float = 60.0) -> SimulationResult:
    return simulate(load_case(case), control, duration)


@pytest.fixture(scope="session")
def closed_loop():
    """``closed_loop(case, control, duration=60)`` -> cached SimulationResult."""
    return run
