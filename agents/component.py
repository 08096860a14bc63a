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

import numpy as np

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


@dataclass(frozen=True)
class ComponentState:
    p_e_lowpass: PerGen  # low-pass of P_e - P_m^ref (the washout's memory), pu
    z_c: PerGen  # component interaction variable, pu*s (eq. 7)
    v_applied: PerGen  # power command applied over the last period, pu


def initial_component_state(n: int) -> ComponentState:
    z = np.zeros(n)
    return ComponentState(z.copy(), z.copy(), z.copy())


def saturate(x: PerGen, limit: float) -> PerGen:
    """x clipped to [-limit, limit]; a float stays a float (an agent's hot path runs on
    floats, where numpy's scalar calls cost more than the law itself)."""
    if type(x) is float:
        return min(max(x, -limit), limit)
    return np.minimum(np.maximum(x, -limit), limit)


def governor_input(prm: ComponentParams, v_total: PerGen) -> tuple[PerGen, PerGen]:
    """u_AGC = (r/K_t) v saturated at +-u_max; also returns the power actually commanded."""
    u = saturate(prm.r / prm.K_t * v_total, prm.u_max)
    return u, prm.K_t / prm.r * u


def component_step(prm: ComponentParams, st: ComponentState, p_e: PerGen,
                   v_up: PerGen, local_control: bool = True
                   ) -> tuple[ComponentState, PerGen]:
    """One period of a generator agent at t_k.

    Eq. (10) through a washout:  v_c = kappa * HP(P_e - P_m^ref), HP = T_w s/(1 + T_w s),
    so the local law damps the electrical-power swings but has no d.c. gain (the literal
    law leaves the load split neutral, docs/formulation.md).
    Eq. (7) with the setpoint moved by the upper layers:
        dz_c/dt = P_m^ref + v_applied - P_e   (commanded minus delivered power),
    integrated over the last period with the command that was applied over it.
    Returns the new state and u_AGC (pu speed) to hold over [t_k, t_k+1).
    """
    dp = p_e - prm.p_ref
    alpha = 1.0 - math.exp(-prm.period / prm.washout)  # exact ZOH discretisation of the low-pass
    highpass = dp - st.p_e_lowpass
    v_c = prm.gain * highpass if local_control else 0.0 * dp
    z_c = st.z_c + prm.period * (st.v_applied - dp)
    u, v_applied = governor_input(prm, v_c + v_up)
    lowpass = st.p_e_lowpass + alpha * highpass
    return ComponentState(lowpass, z_c, v_applied), u
