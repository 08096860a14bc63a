"""The per-tick logic of a generator agent and of an area agent, without any I/O.

``needs(k)`` names the (key, tick) messages a lock-step shell must hold before tick k
(None: the agent does not act at k); ``step(k, msgs)`` consumes them and returns the
messages to send. The live process (agents/process.py) and ``eagc verify`` drive the same
objects; in real time the shell passes the newest messages it has instead.

Degraded modes (docs/protocol.md): an input older than its time to live is stale. A stale
upper-layer command decays to zero with ``stale_decay_s`` and the generator holds its z_c
(no integrator wind-up while no area acts on it); a generator whose z_c is stale is not
live, and the area LQR is re-solved over the live ones. ``resume`` re-synchronises
a restarted agent from the last message it published (held by its upper neighbour).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agents.area import (
    AgcParams,
    AgcState,
    AreaParams,
    AreaState,
    agc_step,
    area_params,
    area_step,
)
from agents.component import (
    ComponentParams,
    ComponentState,
    supervised_step,
)
from agents.lqr import OverLive
from agents.params import CONTROL_MODES, AgentParams, Periods
from topology.case import Case
from wire.outputs import Out
from wire.protocol import Keys, Message, stale


class GenLogic:
    """Generator agent: eq. (10) with its washout, eq. (7), and the composite u_AGC."""

    def __init__(self, case: Case, component: ComponentParams, periods: Periods, control: str,
                 keys: Keys, gen_id: str):
        ids = [str(g) for g in case.gens.ids]
        if gen_id not in ids:
            raise ValueError(f"gen/{gen_id}: no such generator in {case.name} ({', '.join(ids)})")
        i = ids.index(gen_id)
        # its own unit's constants and state as floats: the same law, elementwise
        self.own = component.of_unit(i)
        self.per, self.control, self.keys, self.gen_id = periods, control, keys, gen_id
        self.local = CONTROL_MODES[control].local  # runs the component law (eq. 10)
        self.area_id = str(case.areas.ids[case.gens.area[i]])
        self.meas_key = keys.meas(gen_id)
        self.cmd_key = keys.cmd(self.area_id, gen_id)
        self.u_key, self.zc_key = keys.u(gen_id), keys.zc(gen_id)
        # a restarted agent re-synchronises from its last z_c, which its area holds
        self.resync_key, self.resync_from = self.zc_key, f"area/{self.area_id}"
        self.state = ComponentState(0.0, 0.0, 0.0, 0.0)
        self.v_up = 0.0
        self.cmd: Message | None = None  # last usable area command
        self.p_e = self.own.p_ref  # held when no measurement is usable
        self._u_ttl, self._zc_ttl = periods.ttl(1), periods.ttl(periods.area)  # s
        self._decay = periods.decay(1)  # of a faded command, per tick
        self._resync_lowpass = False

    def resume(self, last_zc: Message | None) -> None:
        """Restarted: take z_c from the last z_c this agent published (None: start at 0).
        Nothing was applied while it was gone, and the washout starts at rest on the first
        measurement, so the restart adds no step of its own."""
        z = 0.0 if last_zc is None else last_zc.val["z_c"]
        self.state = ComponentState(0.0, z, 0.0, 0.0)
        self._resync_lowpass = True

    def inputs(self) -> list[str]:
        return [self.meas_key, self.cmd_key]

    def receivers(self) -> list[str]:
        """The processes it sends to: u to the plant, z_c to its area."""
        return ["plant", f"area/{self.area_id}"]

    def needs(self, k: int) -> list[tuple[str, int]]:
        due = self.per.command_due(k, self.control)
        return [(self.meas_key, k)] + ([(self.cmd_key, due)] if due is not None else [])

    def step(self, k: int, msgs: dict[str, Message]) -> list[Out]:
        tick, per = self.per.tick, self.per
        self.cmd = msgs.get(self.cmd_key, self.cmd)
        supervised = self.cmd is not None and not stale(self.cmd, k * tick)
        # a Python float: the agent's law runs on floats (agents.component)
        v_command = float(self.cmd.val["v_up"]) if supervised else 0.0
        if self.meas_key in msgs:
            self.p_e = float(msgs[self.meas_key].val["p_e"])
        if self._resync_lowpass:
            self.state = self.state._replace(p_e_lowpass=self.p_e - self.own.p_ref)
            self._resync_lowpass = False
        self.state, self.v_up, u = supervised_step(
            self.own, self.state, self.p_e, self.v_up, v_command, supervised, self._decay,
            local_control=self.local, first_tick=k == 0)
        out = [Out(self.u_key, "u", k, k * tick, self._u_ttl, {"u": float(u)})]
        if per.is_area_tick(k):  # the area reads z_c at its own period only
            out.append(Out(self.zc_key, "zc", k, k * tick, self._zc_ttl,
                           {"z_c": float(self.state.z_c),
                            "v_applied": float(self.state.v_applied),
                            "limited": float(self.state.limited)}))
        return out


class AreaLogic:
    """Area agent: z_r and the area LQR (eqs. 8, 12), or conventional AGC."""

    def __init__(self, case: Case, prm: AgentParams, control: str, keys: Keys, area_id: str):
        ids = [str(a) for a in case.areas.ids]
        if area_id not in ids:
            raise ValueError(f"area/{area_id}: no such area in {case.name} ({', '.join(ids)})")
        a = ids.index(area_id)
        self.a, self.area_id, self.keys, self.control = a, area_id, keys, control
        self.base = CONTROL_MODES[control].base  # which secondary control acts
        self.gens = [str(case.gens.ids[i]) for i in prm.area_gens[a]]
        self.per = prm.periods
        self.area_prm, self.agc_prm = prm.area[a], prm.agc[a]
        self.bias = float(prm.natural_bias[a])
        self.tie_key, self.us_key = keys.tie(area_id), keys.us(area_id)
        self.zr_key = keys.zr(area_id)
        self.cmd_keys = [keys.cmd(area_id, g) for g in self.gens]
        self.resync_key, self.resync_from = self.zr_key, "coordinator"
        self.zc_keys = [keys.zc(g) for g in self.gens]
        self.st, self.agc_st = AreaState(0.0, 0.0), AgcState(0.0, 0.0)
        self.v_up = np.zeros(len(self.gens))
        self.v_s = 0.0
        self.us_taken: int | None = None  # tick of the last coordinator command taken
        self.us: Message | None = None  # last usable coordinator command
        self.z_c = np.zeros(len(self.gens))  # last usable z_c of each generator (held)
        self.limited = np.zeros(len(self.gens))  # and its limit flag (agents.limits)
        self._zc_rows: dict[tuple[str, ...], tuple] = {}  # take_zc_columns' rows, per keys
        self.zc_at = np.full(len(self.gens), -np.inf)  # its time and time to live, s
        self.zc_ttl = np.zeros(len(self.gens))
        self.tie = (self.area_prm.tie_schedule, 1.0)  # last usable (export, freq)
        self._q = float(case.areas.Q_area[a])
        self._R = case.gens.R[prm.area_gens[a]]
        self._params_for = OverLive((self.area_prm, self.agc_prm), self._solve_over)

    def resume(self, last_zr: Message | None) -> None:
        """Restarted: the tie-line and ACE integrals from the last z_r this agent published
        (None: start at 0); the z_c come fresh from the generators."""
        if last_zr is not None:
            v = last_zr.val
            self.st = AreaState(v["tie_integral"], v["z_r"], v["z_r_lowpass"])
            self.agc_st = AgcState(v["agc_integral"], v["ace"], v["agc_filter"])

    def live(self, now: float) -> np.ndarray:
        """Which generators sent a z_c that is still within its time to live."""
        return now - self.zc_at <= self.zc_ttl + 1e-9

    def _solve_over(self, live: np.ndarray) -> tuple[AreaParams, AgcParams]:
        """Area LQR and AGC participation over the live generators (eq. 12 re-solved)."""
        gain, share, part = np.zeros(len(live)), np.zeros(len(live)), np.zeros(len(live))
        if live.any():
            sub = area_params(self.area_prm.period, self.area_prm.tie_schedule, self._q,
                              self._R[live])
            gain[live], share[live] = sub.gain, sub.share
            p = self.agc_prm.participation[live]
            part[live] = p / p.sum()
        return (dataclasses.replace(self.area_prm, gain=gain, share=share),
                dataclasses.replace(self.agc_prm, participation=part))

    def inputs(self) -> list[str]:
        return [self.tie_key, self.us_key, *self.zc_keys]

    def receivers(self) -> list[str]:
        """The processes it sends to: its generators' shares, z_r to the coordinator."""
        return [*(f"gen/{g}" for g in self.gens), "coordinator"]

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

    def take_zc_columns(self, keys: tuple[str, ...], z_c: list[float], limited: list[float],
                        t: float, ttl: float) -> set[str]:
        """What ``step`` takes from its generators' zc messages, from a batch of them (one
        time stamp; wire.outputs.OutBatch's columns; eagc.inprocess): each of its units
        among ``keys``. Returns the keys it took (step then needs none of them)."""
        at = self._zc_rows.get(keys)
        if at is None:
            mine = {key: j for j, key in enumerate(self.zc_keys)}
            rows = [(i, mine[key]) for i, key in enumerate(keys) if key in mine]
            at = self._zc_rows[keys] = (np.array([i for i, _ in rows], np.intp),
                                        np.array([j for _, j in rows], np.intp),
                                        {keys[i] for i, _ in rows})
        picked, rows, taken = at
        self.z_c[rows] = np.asarray(z_c)[picked]
        self.limited[rows] = np.asarray(limited)[picked]
        self.zc_at[rows], self.zc_ttl[rows] = t, ttl
        return taken

    def step(self, k: int, msgs: dict[str, Message]) -> list[Out]:
        per, tick = self.per, self.per.tick
        now = k * tick
        if self.tie_key in msgs:
            self.tie = (msgs[self.tie_key].val["tie_export"], msgs[self.tie_key].val["freq"])
        tie_export, freq = self.tie
        out: list[Out] = []
        for j, key in enumerate(self.zc_keys):
            if key in msgs:
                m = msgs[key]
                self.z_c[j], self.zc_at[j], self.zc_ttl[j] = m.val["z_c"], m.t, m.ttl
                self.limited[j] = m.val["limited"]
        prm, agc = self._params_for(self.live(now))
        if per.is_area_tick(k):
            if (due := per.system_command_due(k)) is not None:
                self.us_taken = due
            self.us = msgs.get(self.us_key, self.us)
            if self.us is not None and not stale(self.us, now):
                self.v_s = self.us.val["v_s"]
            else:  # no usable coordinator command: carry on with area-level control
                self.v_s *= per.decay(per.area)
            self.st, cmd = area_step(prm, self.st, self.z_c.copy(), tie_export, self.v_s,
                                     self.limited.copy())
            if self.base == "eagc":
                self.v_up = cmd
            ace = tie_export - prm.tie_schedule + self.bias * (freq - 1.0)
            out.append(Out(self.zr_key, "zr", k, now, per.ttl(per.system),
                           {"z_r": float(self.st.z_r), "ace": float(ace),
                            "tie_integral": float(self.st.tie_integral),
                            "z_r_lowpass": float(self.st.z_r_lowpass),
                            "agc_integral": float(self.agc_st.integral),
                            "agc_filter": float(self.agc_st.ace_filtered)}))
        if self.base == "agc" and per.is_agc_tick(k):
            self.agc_st, self.v_up = agc_step(agc, self.agc_st, tie_export, freq,
                                              self.limited.copy())
        ttl = per.ttl(per.area)
        for key, v_up in zip(self.cmd_keys, np.asarray(self.v_up, float).tolist(), strict=True):
            out.append(Out(key, "cmd", k, now, ttl, {"v_up": v_up}))
        return out
