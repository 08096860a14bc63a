"""Controller parameters of every layer and the tick schedule, derived once from the case and
the operating point.

``eagc simulate`` and every distributed process build their parameters here, so they run
the same numbers. The schedule says at which base ticks each layer runs and which message
a process must hold before it may compute a tick (lock-step semantics, docs/protocol.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.area import AgcParams, AreaParams, area_params
from agents.component import ComponentParams
from topology.case import Case

CONTROL_MODES = ("primary", "agc", "eagc")


@dataclass(frozen=True)
class Periods:
    """Layer periods as whole numbers of the base tick (component period)."""

    tick: float
    area: int
    system: int
    agc: int
    stale: int = 10  # time to live of a message, in periods of the layer that uses it
    decay_s: float = 1.0  # time constant of a stale command's decay to zero, s

    def ttl(self, period: int) -> float:
        """Time to live (s) of a message used every ``period`` base ticks."""
        return self.stale * period * self.tick

    def decay(self, period: int) -> float:
        """Factor on a stale command per ``period`` base ticks: exp(-T / stale_decay_s)."""
        return math.exp(-period * self.tick / self.decay_s)

    def n_ticks(self, duration: float) -> int:
        return round(duration / self.tick)

    def is_area_tick(self, k: int) -> bool:
        return k % self.area == 0

    def is_system_tick(self, k: int) -> bool:
        return k % self.system == 0

    def is_agc_tick(self, k: int) -> bool:
        return k % self.agc == 0

    def sends_commands(self, k: int, control: str) -> bool:
        """Whether area agents send their generators a command at tick k."""
        return self.is_area_tick(k) or (control == "agc" and self.is_agc_tick(k))

    def command_due(self, k: int, control: str) -> int | None:
        """The tick of the area command a generator must hold before computing tick k."""
        return k - 1 if k >= 1 and self.sends_commands(k - 1, control) else None

    def system_command_due(self, k: int) -> int | None:
        """The tick of the coordinator command an area uses at tick k (the last one before k)."""
        return None if k < 1 else ((k - 1) // self.system) * self.system


@dataclass(frozen=True)
class AgentParams:
    """What the generator and area agents hold (the coordinator adds the system layer)."""

    periods: Periods
    component: ComponentParams
    area: list[AreaParams]
    agc: list[AgcParams]
    area_gens: list[np.ndarray]  # generator indices of each area
    natural_bias: np.ndarray  # beta_a = sum(K_t/r + D), pu/pu
    tie_schedule: np.ndarray  # scheduled net export of each area (operating point), pu


def natural_bias(case: Case) -> np.ndarray:
    """Area frequency response characteristic beta_a = sum over its generators of K_t/r + D."""
    g = case.gens
    return np.bincount(g.area, weights=g.K_t / g.r + g.D, minlength=case.n_areas)


def periods_of(case: Case) -> Periods:
    """The layer periods of the case's [control] table in base ticks."""
    ctl = case.control
    tick = float(ctl["component_period_s"])
    return Periods(tick, round(ctl["area_period_s"] / tick), round(ctl["system_period_s"] / tick),
                   round(ctl["agc_period_s"] / tick), int(ctl["stale_periods"]),
                   float(ctl["stale_decay_s"]))


def component_params(case: Case, p_ref: np.ndarray) -> ComponentParams:
    """What every generator agent knows of its own unit (all generators, as arrays)."""
    ctl, eg, g = case.control, case.control["eagc"], case.gens
    return ComponentParams(p_ref=np.asarray(p_ref, float).copy(), K_t=g.K_t, r=g.r,
                           period=float(ctl["component_period_s"]),
                           washout=float(eg["washout_s"]), gain=float(eg["component_gain"]),
                           u_max=float(ctl["u_max"]))


def build_agent_params(case: Case, p_ref: np.ndarray, schedule: np.ndarray) -> AgentParams:
    """Parameters of every agent from the case and the operating point: P_m^ref of each
    generator and the scheduled net export of each area (pu, from the power flow)."""
    ag = case.control["agc"]
    periods = periods_of(case)
    tick = periods.tick
    g = case.gens
    schedule = np.asarray(schedule, float)
    comp = component_params(case, p_ref)
    beta = natural_bias(case)
    gens_of = [case.area_gens(a) for a in range(case.n_areas)]
    areas = [area_params(periods.area * tick, float(schedule[a]), float(case.areas.Q_area[a]),
                         g.R[gens_of[a]]) for a in range(case.n_areas)]
    agc = []
    for a in range(case.n_areas):
        bias = case.areas.bias[a]
        agc.append(AgcParams(period=periods.agc * tick, tie_schedule=float(schedule[a]),
                             bias=float(beta[a] if bias == "natural" else bias),
                             kp=float(ag["kp"]), ki=float(ag["ki"]),
                             limit=float(case.areas.agc_limit[a]),
                             participation=g.participation[gens_of[a]]))
    return AgentParams(periods, comp, areas, agc, gens_of, beta, schedule)
