"""Named slices of the one plant state vector (no bare ``x[3]`` anywhere else).

Complex network quantities are stored as separate d and q blocks in the network
reference frame, which rotates at the rated speed omega_0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.inverter import frequency_watt_nodes
from plant_sim.loads import controlled_loads
from topology.case import Case


def aux_count(case: Case) -> int:
    """Number of auxiliary turbine states: one per reheat or hydro unit (plant_sim.turbine)."""
    return len(aux_generators(case))


def aux_generators(case: Case) -> np.ndarray:
    """The generator of each auxiliary turbine state, in block order."""
    return np.flatnonzero(np.asarray(case.gens.units.turbine) != 0)


@dataclass(frozen=True)
class Layout:
    """Where each state block lives in x. Block names follow the paper's symbols; each d
    block is followed by its q block (``rhs`` updates the two at once)."""

    n_gen: int
    n_line: int
    n_load: int
    n_res: int
    n_bus: int
    delta: slice  # rotor angle delta_G, rad (eq. 1)
    omega: slice  # rotor speed omega_G, pu
    p_m: slice  # mechanical power deviation P_m, pu on S_b
    valve: slice  # valve position a, pu
    turb: slice  # auxiliary turbine state of reheat/hydro units (plant_sim.turbine)
    ig_d: slice  # generator internal-branch current, d axis, pu
    ig_q: slice
    il_d: slice  # line currents i_TL (eq. 3)
    il_q: slice
    iload_d: slice  # load currents i_L (eq. 2)
    iload_q: slice
    ires_d: slice  # inverter output current
    ires_q: slice
    vf_d: slice  # inverter's filtered voltage measurement
    vf_q: slice
    v_d: slice  # bus voltages
    v_q: slice
    exc_vm: slice  # exciter: measured terminal voltage (plant_sim.exciter)
    exc_ll: slice  # exciter: transient-gain-reduction state
    exc_E: slice  # exciter output, the EMF magnitude |E|
    ldc_d: slice  # controlled part (I, P, frequency) of ZIP loads: current drawn (plant_sim.loads)
    ldc_q: slice
    res_fw: slice  # frequency-watt power change of the RES (plant_sim.inverter)
    n: int

    @staticmethod
    def of(case: Case) -> Layout:
        sizes = [
            ("delta", case.gens.n), ("omega", case.gens.n), ("p_m", case.gens.n),
            ("valve", case.gens.n), ("turb", aux_count(case)),
            ("ig_d", case.gens.n), ("ig_q", case.gens.n),
            ("il_d", case.lines.n), ("il_q", case.lines.n),
            ("iload_d", case.loads.n), ("iload_q", case.loads.n),
            ("ires_d", case.res.n), ("ires_q", case.res.n),
            ("vf_d", case.res.n), ("vf_q", case.res.n),
            ("v_d", len(case.buses.ids)), ("v_q", len(case.buses.ids)),
            ("exc_vm", case.exciters.n), ("exc_ll", case.exciters.n), ("exc_E", case.exciters.n),
            ("ldc_d", len(controlled_loads(case))), ("ldc_q", len(controlled_loads(case))),
            ("res_fw", frequency_watt_nodes(case)),
        ]
        out, k = {}, 0
        for name, m in sizes:
            out[name] = slice(k, k + m)
            k += m
        return Layout(case.gens.n, case.lines.n, case.loads.n, case.res.n,
                      len(case.buses.ids), n=k, **out)

    @property
    def n_exc(self) -> int:
        return self.exc_E.stop - self.exc_E.start

    @property
    def n_ldc(self) -> int:
        return self.ldc_d.stop - self.ldc_d.start

    @property
    def n_fw(self) -> int:
        return self.res_fw.stop - self.res_fw.start

    def rows(self, name: str) -> np.ndarray:
        """Integer indices of block ``name``."""
        s = getattr(self, name)
        return np.arange(s.start, s.stop)

    def corotating_rows(self) -> tuple[np.ndarray, list[tuple[int, int]]]:
        """(rotor angle rows, (first row, m) of each block of dq pairs: m d rows, then their
        m q rows): what turns when the whole plant rotates against the network frame
        (plant_sim.integrate.Corotation)."""
        pairs = [("ig_d", "ig_q"), ("il_d", "il_q"), ("iload_d", "iload_q"),
                 ("ires_d", "ires_q"), ("vf_d", "vf_q"), ("v_d", "v_q"), ("ldc_d", "ldc_q")]
        blocks = []
        for d, q in pairs:
            sd, sq = getattr(self, d), getattr(self, q)
            assert sq.start == sd.stop and sq.stop - sq.start == sd.stop - sd.start
            blocks.append((sd.start, sd.stop - sd.start))
        return self.rows("delta"), blocks

    def state_names(self, case: Case) -> list[str]:
        """Human-readable name of every state, for participation factors and plots."""
        names = [""] * self.n
        blocks = [
            ("delta", case.gens.ids, "delta"), ("omega", case.gens.ids, "omega"),
            ("p_m", case.gens.ids, "P_m"), ("valve", case.gens.ids, "a"),
            ("turb", [case.gens.ids[i] for i in aux_generators(case)], "x_t"),
            ("ig_d", case.gens.ids, "i_gd"), ("ig_q", case.gens.ids, "i_gq"),
            ("il_d", case.lines.ids, "i_d"), ("il_q", case.lines.ids, "i_q"),
            ("iload_d", case.loads.ids, "i_d"), ("iload_q", case.loads.ids, "i_q"),
            ("ires_d", case.res.ids, "i_d"), ("ires_q", case.res.ids, "i_q"),
            ("vf_d", case.res.ids, "vf_d"), ("vf_q", case.res.ids, "vf_q"),
            ("v_d", case.buses.ids, "v_d"), ("v_q", case.buses.ids, "v_q"),
            ("exc_vm", [case.gens.ids[g] for g in case.exciters.gen], "v_m"),
            ("exc_ll", [case.gens.ids[g] for g in case.exciters.gen], "x_exc"),
            ("exc_E", [case.gens.ids[g] for g in case.exciters.gen], "E"),
            ("ldc_d", [case.loads.ids[k] for k in controlled_loads(case)], "ic_d"),
            ("ldc_q", [case.loads.ids[k] for k in controlled_loads(case)], "ic_q"),
            ("res_fw", [case.res.ids[k] for k in np.flatnonzero(case.res.freq_watt)], "p_fw"),
        ]
        for block, ids, sym in blocks:
            for k, i in zip(self.rows(block), ids, strict=False):
                names[k] = f"{sym}[{i}]"
        return names
