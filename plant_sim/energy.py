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

    def sq(z: np.ndarray) -> np.ndarray:  # |z|^2
        return z.real * z.real + z.imag * z.imag

    def rate(z: np.ndarray, dz: np.ndarray) -> np.ndarray:  # Re(conj(z) dz) = d/dt |z|^2 / 2
        return z.real * dz.real + z.imag * dz.imag

    losses = p.r_a @ sq(ig) + ln.r @ sq(il) + p.bus_g @ sq(v)
    stored = (p.x_d @ rate(ig, dig) + ln.x @ rate(il, dil) + p.bus_b @ rate(v, dv)) / w0
    return EnergyBalance(float(electrical_power(p, x).sum()), float(res_powers(p, x).sum()),
                         float(load_powers(p, x).sum()), float(losses), float(stored))
