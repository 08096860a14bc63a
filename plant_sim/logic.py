"""The plant's per-tick logic without I/O: what it publishes at tick k and how it advances."""

from __future__ import annotations

import numpy as np

from plant_sim.energy import energy_balance
from plant_sim.measure import (
    AreaMeasurement,
    GeneratorMeasurement,
    area_measurements,
    generator_measurements,
)
from plant_sim.phasor import is_phasor
from plant_sim.simulator import PlantSimulator
from topology.case import Case
from topology.periods import periods_of
from wire.outputs import Out, OutBatch
from wire.protocol import KINDS, Keys, Message, grid_area_names, stale

MEAS_FIELDS = tuple(KINDS["meas"].fields)  # a meas message's values, in the schema's order


class PlantLogic:
    """Publishes meas/tie/grid of tick k, then integrates [t_k, t_k+1] with every u(k) held.

    ``tie`` goes out only at the ticks the area agents act under ``control`` (nobody reads
    it in between); ``grid`` carries every area's tie-line values at every tick, for the
    record. A generator whose last u is older than its time to live (its agent is gone)
    falls back to primary control: its u decays to zero with ``stale_decay_s``.
    """

    def __init__(self, case: Case, keys: Keys, control: str):
        self.sim = PlantSimulator(case)
        per = periods_of(case)
        self.per, self.control = per, control
        self.tick = per.tick
        self.ttl = per.ttl(1)  # of what is used every tick
        self.tie_ttl = per.ttl(per.area)  # used by the area agents
        self.decay = per.decay(1)
        self.gens = [str(g) for g in case.gens.ids]
        self.areas = [str(a) for a in case.areas.ids]
        self.keys = keys
        self.u_keys = [keys.u(g) for g in self.gens]
        self.meas_keys = tuple(keys.meas(g) for g in self.gens)
        self._plant_senders = ("plant",) * len(self.gens)
        self.tie_keys = [keys.tie(a) for a in self.areas]
        self.grid_key = keys.grid()
        self.grid_area_names = grid_area_names(self.areas)
        self.u = np.zeros(len(self.gens))
        self.u_msg: list[Message | None] = [None] * len(self.gens)
        self._areas_at: tuple[int, AreaMeasurement] | None = None  # (tick, its measurement)
        self._gens_at: tuple[int, GeneratorMeasurement] | None = None

    def inputs(self) -> list[str]:
        return list(self.u_keys)

    def measure(self, k: int) -> list[Out]:
        """Everything published at tick k: ``local`` then ``monitor``."""
        return self.local(k) + self.monitor(k)

    def local(self, k: int) -> list[Out]:
        """What the agents act on: each generator's meas, each area's tie measurement."""
        return self.generator_local(k) + self.area_local(k)

    def generator_local(self, k: int) -> list[Out]:
        """Each generator's meas of tick k (only its own unit's values)."""
        return self.generator_batch(k).outs()

    def generator_batch(self, k: int) -> OutBatch:
        """Every generator's meas of tick k as one batch (a column per value)."""
        gm = self.generator_measurement(k)
        # as Python floats (the values a receiver decodes): no per-unit array indexing
        return OutBatch("meas", self._plant_senders, self.meas_keys, k, k * self.tick,
                        self.ttl, MEAS_FIELDS,
                        tuple(getattr(gm, name).tolist() for name in MEAS_FIELDS))

    def area_local(self, k: int) -> list[Out]:
        """Each area's tie of tick k, at the ticks the area agents act (else none)."""
        if not self.per.sends_commands(k, self.control):
            return []
        am = self._area_measurements(k)
        t = k * self.tick
        return [Out(key, "tie", k, t, self.tie_ttl, {"tie_export": tie, "freq": f})
                for key, tie, f in zip(self.tie_keys, am.tie_export.tolist(), am.freq.tolist(),
                                       strict=True)]

    def monitor(self, k: int) -> list[Out]:
        """Whole-plant monitoring values of tick k (computed while the agents work: the
        network energy balance does not depend on u)."""
        sim, x = self.sim, self.sim.x
        # the network's rows of dx/dt (the phasor network stores nothing: none needed)
        dx = None if is_phasor(sim.case) else sim.network_derivative(self.u)
        eb = energy_balance(sim.plant, x, dx, self.generator_measurement(k).p_e)
        am = self._area_measurements(k)
        val = {"load_p": eb.loads, "res_p": eb.res, "energy_residual": eb.residual}
        val.update(zip(self.grid_area_names, am.tie_export.tolist() + am.freq.tolist(),
                       strict=True))
        return [Out(self.grid_key, "grid", k, k * self.tick, self.ttl, val)]

    def generator_measurement(self, k: int) -> GeneratorMeasurement:
        """The generators' measurement at tick k (x(t_k)), computed once for meas, grid and
        a bank of generator agents in the same process (agents.bank)."""
        if self._gens_at is None or self._gens_at[0] != k:
            self._gens_at = (k, generator_measurements(self.sim.plant, self.sim.x))
        return self._gens_at[1]

    def _area_measurements(self, k: int) -> AreaMeasurement:
        """The areas' measurement at tick k (x(t_k)), computed once for tie and grid."""
        if self._areas_at is None or self._areas_at[0] != k:
            self._areas_at = (k, area_measurements(self.sim.plant, self.sim.x))
        return self._areas_at[1]

    def needs(self, k: int) -> list[tuple[str, int]]:
        return [(key, k) for key in self.u_keys]

    def apply(self, msgs: dict[str, Message], k: int) -> None:
        """Hold the newest u of every generator for [t_k, t_k+1); a stale one decays."""
        now = k * self.tick
        for i, key in enumerate(self.u_keys):
            m = self.u_msg[i] = msgs.get(key, self.u_msg[i])
            if m is not None and not stale(m, now):
                self.u[i] = m.val["u"]
            else:
                self.u[i] *= self.decay

    def apply_fresh(self, u: np.ndarray) -> None:
        """Hold every generator's u of this tick, all of them received (a bank of generator
        agents in the same process, agents.bank: none is stale)."""
        self.u[:] = u

    def advance(self) -> None:
        self.sim.advance(self.u, self.tick)
