"""Every generator agent of a run as one object: ``GenLogic``'s tick over arrays of units.

``eagc simulate``'s in-process loop (eagc.inprocess) runs one bank instead of a GenLogic per
unit when no unit's agent differs in its life or inbox from the others: no fault of a
generator agent or of the plant, no impairment rule. It is the same law
(agents.component.supervised_step, elementwise) on the same inputs, and it sends the same
messages: every unit's u every tick and its z_c at the area's ticks, each numbered by its
own agent, so the recording is the one of a GenLogic per unit (tests/test_bank.py).
"""

from __future__ import annotations

import numpy as np

from agents.component import ComponentParams, initial_component_state, supervised_step
from agents.params import CONTROL_MODES, Periods
from topology.case import Case
from wire.outputs import OutBatch
from wire.protocol import KINDS, Keys, Message, past_lifetime

U_FIELDS = tuple(KINDS["u"].fields)
ZC_FIELDS = tuple(KINDS["zc"].fields)


class GeneratorBank:
    """The generator agents of every unit of ``case`` (one row per unit, in case order), or
    of the units ``gens`` (their ids, in that order: the agents an agent host carries)."""

    def __init__(self, case: Case, component: ComponentParams, periods: Periods, control: str,
                 keys: Keys, gens: list[str] | None = None):
        ids = [str(g) for g in case.gens.ids]
        if np.shape(component.p_ref) != (len(ids),):
            raise ValueError(f"a bank needs every unit's constants ({len(ids)}), "
                             f"not {np.shape(component.p_ref)}")
        rows = [ids.index(g) for g in gens] if gens is not None else list(range(len(ids)))
        gens = [ids[i] for i in rows]
        n = len(gens)
        if gens != ids:
            component = component.of_units(rows)
        self.prm, self.per, self.control = component, periods, control
        self.local = CONTROL_MODES[control].local  # runs the component law (eq. 10)
        self.names = tuple(f"gen/{g}" for g in gens)  # each unit's agent (its sender name)
        areas = [str(case.areas.ids[case.gens.area[i]]) for i in rows]
        self.gens, self.areas = gens, areas
        self.meas_keys = tuple(keys.meas(g) for g in gens)
        self.cmd_keys = tuple(keys.cmd(a, g) for a, g in zip(areas, gens, strict=True))
        self.u_keys = tuple(keys.u(g) for g in gens)
        self.zc_keys = tuple(keys.zc(g) for g in gens)
        self.state = initial_component_state(n)
        self.v_up = np.zeros(n)  # upper-layer command in force, pu
        self.u = np.zeros(n)  # the last u of every unit, pu speed
        # each unit's last command from its area: v_up, time stamp and time to live, s
        # (none yet: a time to live of -inf is never within)
        self.cmd_v_up, self.cmd_t = np.zeros(n), np.zeros(n)
        self.cmd_ttl = np.full(n, -np.inf)
        self._u_ttl, self._zc_ttl = periods.ttl(1), periods.ttl(periods.area)  # s
        self._decay = periods.decay(1)
        self._cmd_rows: dict[tuple[str, ...], np.ndarray] = {}  # take_command_columns' rows

    def take_commands(self, cmds: list[Message | None]) -> None:
        """The area commands that arrived for this tick (None: none for that unit)."""
        for i, msg in enumerate(cmds):
            if msg is not None:
                self.cmd_v_up[i] = msg.val["v_up"]
                self.cmd_t[i], self.cmd_ttl[i] = msg.t, msg.ttl

    def take_command_columns(self, batch: OutBatch) -> None:
        """``take_commands`` of a batch of area commands (wire.outputs.OutBatch, one time
        stamp), column by column."""
        rows = self._cmd_rows.get(batch.keys)
        if rows is None:
            where = {key: i for i, key in enumerate(self.cmd_keys)}
            rows = self._cmd_rows[batch.keys] = np.array([where[key] for key in batch.keys],
                                                         np.intp)
        self.cmd_v_up[rows] = batch.columns[batch.fields.index("v_up")]
        self.cmd_t[rows], self.cmd_ttl[rows] = batch.t, batch.ttl

    def step(self, k: int, p_e: np.ndarray) -> list[OutBatch]:
        """Tick k with every unit's measured P_e (pu): u of every unit, and z_c at the
        area's ticks (GenLogic.step for each unit)."""
        now = k * self.per.tick
        supervised = ~past_lifetime(self.cmd_t, self.cmd_ttl, now)  # stale(), unit by unit
        self.state, self.v_up, u = supervised_step(
            self.prm, self.state, p_e, self.v_up, self.cmd_v_up, supervised, self._decay,
            local_control=self.local, first_tick=k == 0)
        self.u = u
        out = [OutBatch("u", self.names, self.u_keys, k, now, self._u_ttl, U_FIELDS,
                        (u.tolist(),))]
        if self.per.is_area_tick(k):  # the area reads z_c at its own period only
            st = self.state
            out.append(OutBatch("zc", self.names, self.zc_keys, k, now, self._zc_ttl, ZC_FIELDS,
                                tuple(getattr(st, name).tolist() for name in ZC_FIELDS)))
        return out
