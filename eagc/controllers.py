"""Controller parameters of every layer, derived once from the case and the operating point.

Both ``eagc simulate`` and the distributed processes build their parameters here, so the
two run the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.area import AgcParams, AreaParams, area_params
from agents.component import ComponentParams
from coordinator.system import SystemParams, system_params
from plant_sim.measure import area_measurements
from plant_sim.model import Plant
from topology.case import Case

CONTROL_MODES = ("primary", "agc", "eagc")


@dataclass(frozen=True)
class Periods:
    """Layer periods as whole numbers of the base tick (component period)."""

    tick: float
    area: int
    system: int
    agc: int


@dataclass(frozen=True)
class ControllerSet:
    periods: Periods
    component: ComponentParams
    area: list[AreaParams]
    system: SystemParams
    agc: list[AgcParams]
    area_gens: list[np.ndarray]  # generator indices of each area
    natural_bias: np.ndarray  # beta_a = sum(K_t/r + D), pu/pu


def natural_bias(case: Case) -> np.ndarray:
    """Area frequency response characteristic beta_a = sum over its generators of K_t/r + D."""
    g = case.gens
    return np.bincount(g.area, weights=g.K_t / g.r + g.D, minlength=case.n_areas)


def build_controllers(case: Case, plant: Plant, x0: np.ndarray) -> ControllerSet:
    ctl, eg, ag = case.control, case.control["eagc"], case.control["agc"]
    tick = float(ctl["component_period_s"])
    periods = Periods(tick, round(ctl["area_period_s"] / tick), round(ctl["system_period_s"] / tick),
                      round(ctl["agc_period_s"] / tick))
    g = case.gens
    comp = ComponentParams(p_ref=plant.p_ref.copy(), K_t=g.K_t, r=g.r, period=tick,
                           washout=float(eg["washout_s"]), gain=float(eg["component_gain"]),
                           u_max=float(ctl["u_max"]))
    schedule = area_measurements(plant, x0).tie_export
    beta = natural_bias(case)
    gens_of = [case.area_gens(a) for a in range(case.n_areas)]
    areas = [area_params(periods.area * tick, float(schedule[a]), float(case.areas.Q_area[a]),
                         g.R[gens_of[a]]) for a in range(case.n_areas)]
    system = system_params(periods.system * tick, float(eg["Q_system"]), case.areas.R_system)
    agc = []
    for a in range(case.n_areas):
        bias = case.areas.bias[a]
        agc.append(AgcParams(period=periods.agc * tick, tie_schedule=float(schedule[a]),
                             bias=float(beta[a] if bias == "natural" else bias),
                             kp=float(ag["kp"]), ki=float(ag["ki"]),
                             limit=float(case.areas.agc_limit[a]),
                             participation=g.participation[gens_of[a]]))
    return ControllerSet(periods, comp, areas, system, agc, gens_of, beta)
