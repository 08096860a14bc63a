"""What can be measured on the plant: pure functions of the state (no I/O).

Each generator's agent may see only its own block of ``generator_measurements``; each
area's agent only its row of ``area_measurements`` (tie-line flows metered at the area's
own end, and the area's centre-of-inertia frequency).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.loads import controlled_load_powers
from plant_sim.model import Plant, electrical_power


@dataclass(frozen=True)
class GeneratorMeasurement:
    omega: np.ndarray  # pu speed
    p_e: np.ndarray  # electrical power, pu on S_b
    p_m: np.ndarray  # governor output deviation P_m, pu
    valve: np.ndarray  # valve position a


@dataclass(frozen=True)
class AreaMeasurement:
    tie_export: np.ndarray  # net active power leaving the area on its tie lines, pu
    freq: np.ndarray  # centre-of-inertia speed of the area's generators, pu


def generator_measurements(p: Plant, x: np.ndarray) -> GeneratorMeasurement:
    lay = p.lay
    return GeneratorMeasurement(x[lay.omega].copy(), electrical_power(p, x),
                                x[lay.p_m].copy(), x[lay.valve].copy())


def area_measurements(p: Plant, x: np.ndarray) -> AreaMeasurement:
    """Each area's net export on its tie lines, Re(v conj(i)) at its own end of each, and
    its centre-of-inertia speed (real arithmetic: this runs every tick)."""
    g = _tie_gather(p)
    id_, iq = x[g.il_d] * g.on, x[g.il_q] * g.on
    leaving = (x[g.vd_from] * id_ + x[g.vq_from] * iq) / g.tap  # entering at its from end
    arriving = x[g.vd_to] * id_ + x[g.vq_to] * iq  # leaving it at its to end
    export = p.tie_from_area @ leaving - p.tie_to_area @ arriving
    freq = p.area_inertia_share @ x[p.lay.omega]
    return AreaMeasurement(export, freq)


@dataclass(frozen=True)
class _TieGather:
    """State rows of each tie line's current and its end voltages; its status and tap."""

    il_d: np.ndarray
    il_q: np.ndarray
    vd_from: np.ndarray
    vq_from: np.ndarray
    vd_to: np.ndarray
    vq_to: np.ndarray
    on: np.ndarray
    tap: np.ndarray


def _tie_gather(p: Plant) -> _TieGather:
    """Computed once per plant (a line trip makes a new plant)."""
    g = p.__dict__.get("_tie_gather")
    if g is None:
        lay = p.lay
        tie, f, t = p.tie_lines
        g = p.__dict__["_tie_gather"] = _TieGather(
            lay.il_d.start + tie, lay.il_q.start + tie, lay.v_d.start + f, lay.v_q.start + f,
            lay.v_d.start + t, lay.v_q.start + t, p.line_on[tie], p.case.lines.tap[tie])
    return g


def load_powers(p: Plant, x: np.ndarray) -> np.ndarray:
    """Active power drawn by each load at its terminals, Re(v conj(i)), pu (its RL branch
    and its controlled part)."""
    lay = p.lay
    out = x[lay.v_d][p.load_bus] * x[lay.iload_d] + x[lay.v_q][p.load_bus] * x[lay.iload_q]
    if p.zload is not None:  # the constant-current/power part of ZIP loads
        out = out + controlled_load_powers(p, x)
    return out


def res_powers(p: Plant, x: np.ndarray) -> np.ndarray:
    """Active power injected by each renewable, Re(v conj(i)), pu."""
    lay = p.lay
    return x[lay.v_d][p.res_bus] * x[lay.ires_d] + x[lay.v_q][p.res_bus] * x[lay.ires_q]


def operating_point(p: Plant, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P_m^ref per generator, scheduled net export per area), pu, at the initial state x0."""
    return p.p_ref.copy(), area_measurements(p, x0).tie_export
