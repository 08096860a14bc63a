"""Energy accounting of the network: generation + RES = loads + losses + d/dt(stored field energy).

Stored energies in pu*s on S_b: an RL branch holds (x/(2 omega_0))|i|^2, a bus capacitance
(b/(2 omega_0))|v|^2. The balance is an identity of eqs. (1)-(3), so its residual checks
the assembled model (a wrong sign or index in the network shows up here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.measure import load_powers, res_powers
from plant_sim.model import Plant, electrical_power


@dataclass(frozen=True)
class EnergyBalance:
    generation: float  # sum of P_e at the EMFs, pu
    res: float  # RES injection, pu
    loads: float  # power drawn at the load terminals, pu
    losses: float  # r_a, line and shunt-conductance losses, pu
    stored_rate: float  # d/dt of the field energy in branches and bus capacitances, pu

    @property
    def residual(self) -> float:
        return self.generation + self.res - self.loads - self.losses - self.stored_rate


def energy_balance(p: Plant, x: np.ndarray, dx: np.ndarray) -> EnergyBalance:
    """Energy balance at state x with derivative dx = rhs(x)."""
    lay, w0, ln = p.lay, p.omega0, p.case.lines
    ig = x[lay.ig_d] + 1j * x[lay.ig_q]
    dig = dx[lay.ig_d] + 1j * dx[lay.ig_q]
    il = (x[lay.il_d] + 1j * x[lay.il_q]) * p.line_on
    dil = (dx[lay.il_d] + 1j * dx[lay.il_q]) * p.line_on
    v = x[lay.v_d] + 1j * x[lay.v_q]
    dv = dx[lay.v_d] + 1j * dx[lay.v_q]
    losses = (np.sum(p.r_a * np.abs(ig) ** 2) + np.sum(ln.r * np.abs(il) ** 2)
              + np.sum(p.bus_g * np.abs(v) ** 2))
    stored = (np.sum(p.x_d / w0 * (np.conj(ig) * dig).real)
              + np.sum(ln.x / w0 * (np.conj(il) * dil).real)
              + np.sum(p.bus_b / w0 * (np.conj(v) * dv).real))
    return EnergyBalance(float(np.sum(electrical_power(p, x))), float(np.sum(res_powers(p, x))),
                         float(np.sum(load_powers(p, x))), float(losses), float(stored))
