"""The plant's per-tick logic without I/O: what it publishes at tick k and how it advances."""

from __future__ import annotations

import numpy as np

from plant_sim.energy import energy_balance
from plant_sim.measure import area_measurements, generator_measurements, load_powers, res_powers
from plant_sim.simulator import PlantSimulator
from topology.case import Case
from wire.outputs import Out
from wire.protocol import Keys, Message


class PlantLogic:
    """Publishes meas/tie/grid of tick k, then integrates [t_k, t_k+1] with every u(k) held."""

    def __init__(self, case: Case, keys: Keys):
        self.sim = PlantSimulator(case)
        self.tick = float(case.control["component_period_s"])
        self.gens = [str(g) for g in case.gens.ids]
        self.areas = [str(a) for a in case.areas.ids]
        self.keys = keys
        self.u_keys = [keys.u(g) for g in self.gens]
        self.u = np.zeros(len(self.gens))

    def inputs(self) -> list[str]:
        return list(self.u_keys)

    def measure(self, k: int) -> list[Out]:
        sim, keys, t, ttl = self.sim, self.keys, k * self.tick, 2 * self.tick
        x = sim.x
        gm = generator_measurements(sim.plant, x)
        am = area_measurements(sim.plant, x)
        out = [Out(keys.meas(g), "meas", k, t, ttl, {"omega": gm.omega[i], "p_e": gm.p_e[i],
                                                     "p_m": gm.p_m[i], "valve": gm.valve[i]})
               for i, g in enumerate(self.gens)]
        out += [Out(keys.tie(a), "tie", k, t, ttl, {"tie_export": am.tie_export[j],
                                                    "freq": am.freq[j]})
                for j, a in enumerate(self.areas)]
        # the network energy balance does not depend on u: sent before waiting for it
        eb = energy_balance(sim.plant, x, sim.derivative(self.u))
        out.append(Out(keys.grid(), "grid", k, t, ttl, {
            "load_p": float(np.sum(load_powers(sim.plant, x))),
            "res_p": float(np.sum(res_powers(sim.plant, x))),
            "energy_residual": eb.residual}))
        return out

    def needs(self, k: int) -> list[tuple[str, int]]:
        return [(key, k) for key in self.u_keys]

    def apply(self, msgs: dict[str, Message]) -> None:
        """Hold the u of every generator given (the others keep their last value)."""
        for i, key in enumerate(self.u_keys):
            if key in msgs:
                self.u[i] = msgs[key].val["u"]

    def advance(self) -> None:
        self.sim.advance(self.u, self.tick)
