"""Energy accounting of the network: generation + RES = loads + losses + d/dt(stored field energy).

Stored energies in pu*s on S_b: an RL branch holds (x/(2 omega_0))|i|^2, a bus capacitance
(b/(2 omega_0))|v|^2. The balance is an identity of eqs. (1)-(3), so its residual checks
the assembled model (a wrong sign or index in the network shows up here). The phasor
network (plant_sim.phasor) stores nothing: its balance is the current balance's identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.measure import load_powers, res_powers
from plant_sim.model import Plant, electrical_power
from plant_sim.phasor import is_phasor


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


def _weights(p: Plant) -> tuple[np.ndarray, np.ndarray]:
    """Per-state weights (losses on |z|^2, stored energy rate on x * dx) of plant p: r_a,
    line r and bus g on the squares; x_d, line x and bus b over omega_0 on the rates (lines
    out of service weigh 0). Computed once per plant (a line trip makes a new plant)."""
    cache = p.__dict__.get("_energy_weights")
    if cache is None:
        lay, ln, on = p.lay, p.case.lines, p.line_on.astype(float)
        loss, store = np.zeros(lay.n), np.zeros(lay.n)
        for rows in (lay.ig_d, lay.ig_q):
            loss[rows], store[rows] = p.r_a, p.x_d
        for rows in (lay.il_d, lay.il_q):
            loss[rows], store[rows] = ln.r * on, ln.x * on
        for rows in (lay.v_d, lay.v_q):
            loss[rows], store[rows] = p.bus_g, p.bus_b
        cache = p.__dict__["_energy_weights"] = (loss, store / p.omega0)
    return cache


def energy_balance(p: Plant, x: np.ndarray, dx: np.ndarray | None,
                   p_e: np.ndarray | None = None) -> EnergyBalance:
    """Energy balance at state x with derivative dx = rhs(x) (None for the phasor network,
    which stores nothing: its balance needs no derivative); ``p_e``: the generators'
    electrical power at x when the caller has it (plant_sim.model.electrical_power)."""
    loss_w, store_w = _weights(p)
    losses = loss_w @ (x * x)
    stored = 0.0 if is_phasor(p.case) else store_w @ (x * dx)
    generation = electrical_power(p, x) if p_e is None else p_e
    return EnergyBalance(float(generation.sum()), float(res_powers(p, x).sum()),
                         float(load_powers(p, x).sum()), float(losses), float(stored))
