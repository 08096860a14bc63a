"""Energy accounting of the network: generation + RES = loads + losses + d/dt(stored field energy).

Stored energies in pu*s on S_b: an RL branch holds (x/(2 omega_0))|i|^2, a bus capacitance
(b/(2 omega_0))|v|^2. The balance is an identity of eqs. (1)-(3), so its residual checks
the assembled model (a wrong sign or index in the network shows up here). The phasor
network (plant_sim.phasor) stores nothing: its balance is the current balance's identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.loads import controlled_load_powers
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


@dataclass(frozen=True)
class _Terms:
    """Per-state weights and state pairs of one plant's balance (computed once per plant: a
    line trip makes a new plant)."""

    loss: np.ndarray  # on |z|^2: r_a, line r (0 out of service), bus g
    store: np.ndarray  # on x * dx: x_d, line x (0 out of service), bus b, over omega_0
    load_v: np.ndarray  # the loads' RL draw is sum x[load_v] * x[load_i]: v_d, v_q of each
    load_i: np.ndarray  # load's bus with its i_d, i_q
    res_v: np.ndarray  # the RES injection likewise
    res_i: np.ndarray


def _terms(p: Plant) -> _Terms:
    cache = p.__dict__.get("_energy_terms")
    if cache is None:
        lay, ln, on = p.lay, p.case.lines, p.line_on.astype(float)
        loss, store = np.zeros(lay.n), np.zeros(lay.n)
        for rows in (lay.ig_d, lay.ig_q):
            loss[rows], store[rows] = p.r_a, p.x_d
        for rows in (lay.il_d, lay.il_q):
            loss[rows], store[rows] = ln.r * on, ln.x * on
        for rows in (lay.v_d, lay.v_q):
            loss[rows], store[rows] = p.bus_g, p.bus_b
        rows = np.arange(lay.n)

        def pairs(bus: np.ndarray, i_d: slice, i_q: slice) -> tuple[np.ndarray, np.ndarray]:
            return (np.concatenate([rows[lay.v_d][bus], rows[lay.v_q][bus]]),
                    np.concatenate([rows[i_d], rows[i_q]]))

        cache = p.__dict__["_energy_terms"] = _Terms(
            loss, store / p.omega0, *pairs(p.load_bus, lay.iload_d, lay.iload_q),
            *pairs(p.res_bus, lay.ires_d, lay.ires_q))
    return cache


def energy_balance(p: Plant, x: np.ndarray, dx: np.ndarray | None,
                   p_e: np.ndarray | None = None) -> EnergyBalance:
    """Energy balance at state x with derivative dx = rhs(x) (None for the phasor network,
    which stores nothing: its balance needs no derivative); ``p_e``: the generators'
    electrical power at x when the caller has it (plant_sim.model.electrical_power)."""
    w = _terms(p)
    losses = w.loss @ (x * x)
    stored = 0.0 if is_phasor(p.case) else w.store @ (x * dx)
    generation = electrical_power(p, x) if p_e is None else p_e
    loads = x[w.load_v] @ x[w.load_i]  # load_powers summed (its RL part)
    if p.zload is not None:  # the constant-current/power part of ZIP loads
        loads = loads + controlled_load_powers(p, x).sum()
    return EnergyBalance(float(generation.sum()), float(x[w.res_v] @ x[w.res_i]),
                         float(loads), float(losses), float(stored))
