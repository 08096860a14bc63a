"""The coordinator's per-tick logic without I/O (see agents/logic.py for the contract)."""

from __future__ import annotations

import numpy as np

from agents.params import Periods
from coordinator.system import SystemParams, system_step
from topology.case import Case
from wire.outputs import Out
from wire.protocol import Keys, Message


class CoordinatorLogic:
    """z_s = sum of z_r (eq. 9) and the system LQR (eq. 13) on every system tick."""

    def __init__(self, case: Case, prm: SystemParams, periods: Periods, control: str, keys: Keys):
        self.areas = [str(a) for a in case.areas.ids]
        self.prm, self.per, self.control, self.keys = prm, periods, control, keys
        self.zr_keys = [keys.zr(a) for a in self.areas]
        self.z_r = np.zeros(len(self.areas))  # last usable z_r of each area (held)

    def inputs(self) -> list[str]:
        return list(self.zr_keys)

    def needs(self, k: int) -> list[tuple[str, int]] | None:
        if not self.per.is_system_tick(k):
            return None
        return [(key, k) for key in self.zr_keys]

    def step(self, k: int, msgs: dict[str, Message]) -> list[Out]:
        for j, key in enumerate(self.zr_keys):
            if key in msgs:
                self.z_r[j] = msgs[key].val["z_r"]
        z_s, v_s = system_step(self.prm, self.z_r.copy())
        if self.control != "eagc":
            v_s = np.zeros(len(self.areas))
        tick = self.per.tick
        return [Out(self.keys.us(a), "us", k, k * tick, self.per.system * tick * 2,
                    {"v_s": v_s[j], "z_s": z_s}) for j, a in enumerate(self.areas)]
