"""What can be measured on the plant: pure functions of the state (no I/O).

Each generator's agent may see only its own block of ``generator_measurements``; each
area's agent only its row of ``area_measurements`` (tie-line flows metered at the area's
own end, and the area's centre-of-inertia frequency).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def line_end_powers(p: Plant, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Complex power entering each line at its from end and leaving it at its to end."""
    lay, ln = p.lay, p.case.lines
    v = x[lay.v_d] + 1j * x[lay.v_q]
    i = (x[lay.il_d] + 1j * x[lay.il_q]) * p.line_on
    return v[ln.f] * np.conj(i) / ln.tap, v[ln.t] * np.conj(i)


def area_measurements(p: Plant, x: np.ndarray) -> AreaMeasurement:
    case = p.case
    ln = case.lines
    s_from, s_to = line_end_powers(p, x)
    na = case.n_areas
    area = case.buses.area
    export = np.zeros(na)
    tie = ln.tie
    np.add.at(export, area[ln.f[tie]], s_from.real[tie])
    np.add.at(export, area[ln.t[tie]], -s_to.real[tie])
    w = x[p.lay.omega]
    m_area = np.bincount(case.gens.area, weights=p.M, minlength=na)
    freq = np.bincount(case.gens.area, weights=p.M * w, minlength=na) / m_area
    return AreaMeasurement(export, freq)


def load_powers(p: Plant, x: np.ndarray) -> np.ndarray:
    """Active power drawn by each load at its terminals, pu."""
    lay = p.lay
    v = x[lay.v_d] + 1j * x[lay.v_q]
    i = x[lay.iload_d] + 1j * x[lay.iload_q]
    return (v[p.load_bus] * np.conj(i)).real


def res_powers(p: Plant, x: np.ndarray) -> np.ndarray:
    """Active power injected by each renewable, pu."""
    lay = p.lay
    v = x[lay.v_d] + 1j * x[lay.v_q]
    i = x[lay.ires_d] + 1j * x[lay.ires_q]
    return (v[p.res_bus] * np.conj(i)).real


def operating_point(p: Plant, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P_m^ref per generator, scheduled net export per area), pu, at the initial state x0."""
    return p.p_ref.copy(), area_measurements(p, x0).tie_export
