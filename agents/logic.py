"""The per-tick logic of a generator agent and of an area agent, without any I/O.

``needs(k)`` names the (key, tick) messages a lock-step shell must hold before tick k
(None: the agent does not act at k); ``step(k, msgs)`` consumes them and returns the
messages to send. The live process (agents/process.py) and ``eagc verify`` drive the same
objects; in real time the shell passes the newest messages it has instead.
"""

from __future__ import annotations

import numpy as np

from agents.area import AgcState, AreaState, agc_step, area_step
from agents.component import ComponentParams, component_step, initial_component_state
from agents.params import AgentParams, Periods
from topology.case import Case
from wire.outputs import Out
from wire.protocol import Keys, Message


class GenLogic:
    """Generator agent: eq. (10) with its washout, eq. (7), and the composite u_AGC."""

    def __init__(self, case: Case, component: ComponentParams, periods: Periods, control: str,
                 keys: Keys, gen_id: str):
        ids = [str(g) for g in case.gens.ids]
        if gen_id not in ids:
            raise ValueError(f"gen/{gen_id}: no such generator in {case.name} ({', '.join(ids)})")
        i = ids.index(gen_id)
        c = component
        self.own = ComponentParams(c.p_ref[i:i + 1], c.K_t[i:i + 1], c.r[i:i + 1], c.period,
                                   c.washout, c.gain, c.u_max)
        self.per, self.control, self.keys, self.gen_id = periods, control, keys, gen_id
        self.area_id = str(case.areas.ids[case.gens.area[i]])
        self.meas_key = keys.meas(gen_id)
        self.cmd_key = keys.cmd(self.area_id, gen_id)
        self.state = initial_component_state(1)
        self.v_up = 0.0
        self.p_e = float(self.own.p_ref[0])  # held when no measurement is usable

    def inputs(self) -> list[str]:
        return [self.meas_key, self.cmd_key]

    def needs(self, k: int) -> list[tuple[str, int]]:
        due = self.per.command_due(k, self.control)
        return [(self.meas_key, k)] + ([(self.cmd_key, due)] if due is not None else [])

    def step(self, k: int, msgs: dict[str, Message]) -> list[Out]:
        if self.cmd_key in msgs:
            self.v_up = msgs[self.cmd_key].val["v_up"]
        if self.meas_key in msgs:
            self.p_e = msgs[self.meas_key].val["p_e"]
        p_e = np.array([self.p_e])
        self.state, u = component_step(self.own, self.state, p_e, np.array([self.v_up]),
                                       local_control=self.control == "eagc")
        tick, per = self.per.tick, self.per
        out = [Out(self.keys.u(self.gen_id), "u", k, k * tick, 2 * tick, {"u": u[0]})]
        if per.is_area_tick(k):  # the area reads z_c at its own period only
            out.append(Out(self.keys.zc(self.gen_id), "zc", k, k * tick, per.area * tick * 2,
                           {"z_c": self.state.z_c[0], "v_applied": self.state.v_applied[0]}))
        return out


class AreaLogic:
    """Area agent: z_r and the area LQR (eqs. 8, 12), or conventional AGC."""

    def __init__(self, case: Case, prm: AgentParams, control: str, keys: Keys, area_id: str):
        ids = [str(a) for a in case.areas.ids]
        if area_id not in ids:
            raise ValueError(f"area/{area_id}: no such area in {case.name} ({', '.join(ids)})")
        a = ids.index(area_id)
        self.a, self.area_id, self.keys, self.control = a, area_id, keys, control
        self.gens = [str(case.gens.ids[i]) for i in prm.area_gens[a]]
        self.per = prm.periods
        self.area_prm, self.agc_prm = prm.area[a], prm.agc[a]
        self.bias = float(prm.natural_bias[a])
        self.tie_key, self.us_key = keys.tie(area_id), keys.us(area_id)
        self.zc_keys = [keys.zc(g) for g in self.gens]
        self.st, self.agc_st = AreaState(0.0, 0.0), AgcState(0.0, 0.0)
        self.v_up = np.zeros(len(self.gens))
        self.v_s = 0.0
        self.us_taken: int | None = None  # tick of the last coordinator command taken
        self.z_c = np.zeros(len(self.gens))  # last usable z_c of each generator (held)
        self.tie = (self.area_prm.tie_schedule, 1.0)  # last usable (export, freq)

    def inputs(self) -> list[str]:
        return [self.tie_key, self.us_key, *self.zc_keys]

    def needs(self, k: int) -> list[tuple[str, int]] | None:
        per = self.per
        if not per.sends_commands(k, self.control):
            return None
        need = [(self.tie_key, k)]
        if per.is_area_tick(k):
            due = per.system_command_due(k)
            if due is not None and due != self.us_taken:
                need.append((self.us_key, due))
            need += [(key, k) for key in self.zc_keys]
        return need

    def step(self, k: int, msgs: dict[str, Message]) -> list[Out]:
        per, tick = self.per, self.per.tick
        if self.tie_key in msgs:
            self.tie = (msgs[self.tie_key].val["tie_export"], msgs[self.tie_key].val["freq"])
        tie_export, freq = self.tie
        out: list[Out] = []
        if per.is_area_tick(k) and (due := per.system_command_due(k)) is not None:
            self.us_taken = due
        if self.us_key in msgs:
            self.v_s = msgs[self.us_key].val["v_s"]
        if per.is_area_tick(k):
            for j, key in enumerate(self.zc_keys):
                if key in msgs:
                    self.z_c[j] = msgs[key].val["z_c"]
            self.st, cmd = area_step(self.area_prm, self.st, self.z_c.copy(), tie_export, self.v_s)
            if self.control == "eagc":
                self.v_up = cmd
            ace = tie_export - self.area_prm.tie_schedule + self.bias * (freq - 1.0)
            out.append(Out(self.keys.zr(self.area_id), "zr", k, k * tick, per.system * tick * 2,
                           {"z_r": self.st.z_r, "ace": ace}))
        if self.control == "agc" and per.is_agc_tick(k):
            self.agc_st, self.v_up = agc_step(self.agc_prm, self.agc_st, tie_export, freq)
        for j, g in enumerate(self.gens):
            out.append(Out(self.keys.cmd(self.area_id, g), "cmd", k, k * tick,
                           per.area * tick * 2, {"v_up": self.v_up[j]}))
        return out
