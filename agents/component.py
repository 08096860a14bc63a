"""Component (generator) level of E-AGC: the paper's eqs. (7) and (10), in discrete time.

All functions are pure and elementwise over generators: ``eagc simulate`` calls them with
arrays over all generators at once, a generator agent with its own unit's floats, and
both give the same numbers.

Units: powers in pu on S_b; the upper-layer command ``v_up`` is a power (pu); the
governor input is u_AGC = (r/K_t) v in pu speed, as eq. (1) expects it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agents.limits import DOWN, UP, clip, limit_flag

PerGen = np.ndarray | float  # one value per generator, or one generator's value


@dataclass(frozen=True)
class ComponentParams:
    """Per-generator constants the agent knows about its own unit (system base)."""

    p_ref: PerGen  # P_m^ref, pu
    K_t: PerGen
    r: PerGen
    period: float  # T_c, s
    washout: float  # T_w, s
    gain: float  # kappa on the paper's u_AGC,c
    u_max: float  # saturation of the composite u_AGC, pu speed
    # what the unit can deliver (agents.limits.command_range): its power command
    # v = P_m,set - P_m^ref stays in [v_min, v_max] and moves at most ramp * period per period
    v_min: PerGen = -math.inf  # P_min - P_m^ref, pu
    v_max: PerGen = math.inf  # P_max - P_m^ref, pu
    ramp_up: PerGen = math.inf  # generation-rate constraint, pu/s
    ramp_down: PerGen = math.inf  # (a positive rate), pu/s
    anti_windup: bool = True  # z_c holds while its unit's command is cut (see component_step)

    def of_units(self, rows) -> ComponentParams:
        """The constants of the units ``rows`` (indices), as arrays (a bank of some units)."""
        def some(x: PerGen) -> PerGen:
            return np.broadcast_to(x, np.shape(self.p_ref))[rows].copy() if np.ndim(x) else x

        return ComponentParams(some(self.p_ref), some(self.K_t), some(self.r), self.period,
                               self.washout, self.gain, self.u_max, some(self.v_min),
                               some(self.v_max), some(self.ramp_up), some(self.ramp_down),
                               self.anti_windup)

    def of_unit(self, i: int) -> ComponentParams:
        """Unit i's constants as floats (a generator agent runs the law on its own unit)."""
        def own(x: PerGen) -> float:
            return float(np.broadcast_to(x, np.shape(self.p_ref))[i]) if np.ndim(x) else float(x)

        return ComponentParams(own(self.p_ref), own(self.K_t), own(self.r), self.period,
                               self.washout, self.gain, self.u_max, own(self.v_min),
                               own(self.v_max), own(self.ramp_up), own(self.ramp_down),
                               self.anti_windup)


class ComponentState(NamedTuple):
    """A unit's law state (a tuple: a generator agent makes one a tick)."""

    p_e_lowpass: PerGen  # low-pass of P_e - P_m^ref (the washout's memory), pu
    z_c: PerGen  # component interaction variable, pu*s (eq. 7)
    v_applied: PerGen  # power command applied over the last period, pu
    limited: PerGen = 0.0  # agents.limits flag: the last command was cut (UP, DOWN) or not


def initial_component_state(n: int) -> ComponentState:
    z = np.zeros(n)
    return ComponentState(z.copy(), z.copy(), z.copy(), z.copy())


def governor_input(prm: ComponentParams, v_total: PerGen, v_prev: PerGen
                   ) -> tuple[PerGen, PerGen, PerGen]:
    """The power command the unit can follow and its governor input u_AGC = (r/K_t) v.

    v_total is cut to the unit's range [v_min, v_max], to its generation-rate constraint
    around the last applied command v_prev, and to the governor's +-u_max (pu speed).
    Returns (u, v applied, limit flag): what z_c integrates is the applied command, so no
    layer above accumulates what the unit cannot deliver (anti-windup, Lemma 1's bound).
    """
    span = prm.u_max * prm.K_t / prm.r
    step = prm.period
    down, up = v_prev - prm.ramp_down * step, v_prev + prm.ramp_up * step
    if type(v_prev) is float:  # one unit's floats (an agent), no numpy scalar calls
        lo, hi = max(prm.v_min, down, -span), min(prm.v_max, up, span)
    else:
        lo = np.maximum(np.maximum(prm.v_min, down), -span)
        hi = np.minimum(np.minimum(prm.v_max, up), span)
    u = prm.r / prm.K_t * clip(v_total, lo, hi)
    # the command applied is what u gives the unit (recordings rebuild it from u the same way)
    return u, prm.K_t / prm.r * u, limit_flag(v_total, lo, hi)


def component_step(prm: ComponentParams, st: ComponentState, p_e: PerGen,
                   v_up: PerGen, local_control: bool = True
                   ) -> tuple[ComponentState, PerGen]:
    """One period of a generator agent at t_k.

    Eq. (10) through a washout:  v_c = kappa * HP(P_e - P_m^ref), HP = T_w s/(1 + T_w s),
    so the local law damps the electrical-power swings but has no d.c. gain (the literal
    law leaves the load split neutral, docs/formulation.md).
    Eq. (7) with the setpoint moved by the upper layers:
        dz_c/dt = P_m^ref + v_applied - P_e   (commanded minus delivered power),
    integrated over the last period with the command that was applied over it. With
    ``anti_windup`` z_c holds while that command was cut upward and the unit delivered more
    than it (the imbalance z_c would add asks for more than the unit can give), and alike
    downward: no layer above winds up on a unit at its limit (Lemma 1's bounded input).
    Returns the new state and u_AGC (pu speed) to hold over [t_k, t_k+1).
    """
    dp = p_e - prm.p_ref
    alpha = 1.0 - math.exp(-prm.period / prm.washout)  # exact ZOH discretisation of the low-pass
    highpass = dp - st.p_e_lowpass
    v_c = prm.gain * highpass if local_control else 0.0 * dp
    imbalance = st.v_applied - dp  # commanded minus delivered, pu
    if prm.anti_windup:  # conditional integration (see above)
        if type(imbalance) is float:
            if (st.limited == UP and imbalance < 0) or (st.limited == DOWN and imbalance > 0):
                imbalance = 0.0
        else:
            cut = ((st.limited == UP) & (imbalance < 0)) | ((st.limited == DOWN) & (imbalance > 0))
            imbalance = np.where(cut, 0.0, imbalance)
    z_c = st.z_c + prm.period * imbalance
    u, v_applied, limited = governor_input(prm, v_c + v_up, st.v_applied)
    lowpass = st.p_e_lowpass + alpha * highpass
    return ComponentState(lowpass, z_c, v_applied, limited), u


def supervised_step(prm: ComponentParams, st: ComponentState, p_e: PerGen, v_up: PerGen,
                    v_command: PerGen, supervised: PerGen, decay: float,
                    local_control: bool = True, first_tick: bool = False
                    ) -> tuple[ComponentState, PerGen, PerGen]:
    """One period of a generator agent with its area's command, or without a usable one.

    Where ``supervised`` (the area's last command is within its time to live) the upper-layer
    command is ``v_command``; elsewhere the last ``v_up`` fades by ``decay`` and z_c holds
    (nobody acts on it while the area is gone: no wind-up to release on its return; its last
    value is what the area knows), except at the first tick. Returns (state, v_up, u_AGC).
    Elementwise: one unit's floats (a generator agent) or arrays over units (a bank of
    them, agents.bank), the same numbers.
    """
    if type(p_e) is float:
        v_up = v_command if supervised else v_up * decay
        new, u = component_step(prm, st, p_e, v_up, local_control=local_control)
        if not supervised and not first_tick:
            new = new._replace(z_c=st.z_c)
        return new, v_up, u
    v_up = np.where(supervised, v_command, v_up * decay)
    new, u = component_step(prm, st, p_e, v_up, local_control=local_control)
    if not first_tick:
        new = new._replace(z_c=np.where(supervised, new.z_c, st.z_c))
    return new, v_up, u
