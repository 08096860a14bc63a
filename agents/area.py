"""Area level: E-AGC's area interaction variable and LQR (eqs. 8, 12), and conventional AGC.

Pure functions, one area at a time. Sums use math.fsum so the result does not depend on
the order in which generator messages arrive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.lqr import integrator_lqr_gain


@dataclass(frozen=True)
class AreaParams:
    """Constants an area agent holds about itself and its generators (system base)."""

    period: float  # T_r (E-AGC) or the AGC cycle, s
    tie_schedule: float  # scheduled net export, pu (the operating point)
    gain: np.ndarray  # area LQR gains K_r per generator of the area, 1/s
    share: np.ndarray  # how u_s is split among the area's generators (sums to 1)


def area_params(period: float, tie_schedule: float, q_area: float,
                r_weights: np.ndarray) -> AreaParams:
    """Area LQR (eq. 12) gains from Q_r and R_r; u_s is shared by the same 1/R_i weights."""
    gain = integrator_lqr_gain(q_area, r_weights)
    inv = 1.0 / np.asarray(r_weights, float)
    return AreaParams(period, tie_schedule, gain, inv / inv.sum())


@dataclass(frozen=True)
class AreaState:
    tie_integral: float  # integral of the tie-line export deviation, pu*s
    z_r: float  # last area interaction variable, pu*s


def area_interaction(z_c: np.ndarray, tie_integral: float) -> float:
    """z_r = sum of the area's z_c plus the integral of its tie-line export deviation (eq. 8).

    dz_r/dt = (commanded - delivered generation) + (export - scheduled export): the
    area's own net power imbalance, a dynamic ACE whose steady state is ACE with the
    natural frequency bias. The tie term pins how a disturbance is split between areas.
    """
    return math.fsum(np.asarray(z_c, float).tolist()) + tie_integral


def area_step(prm: AreaParams, st: AreaState, z_c: np.ndarray, tie_export: float,
              v_s: float) -> tuple[AreaState, np.ndarray]:
    """One area period: integrate the tie deviation, form z_r, run the area LQR.

    Returns the new state and the power command v_up (pu) for each generator of the
    area: its LQR term -K_r,i z_r plus its share of the system command v_s.
    """
    tie_integral = st.tie_integral + prm.period * (tie_export - prm.tie_schedule)
    z_r = area_interaction(z_c, tie_integral)
    v_up = -prm.gain * z_r + prm.share * v_s
    return AreaState(tie_integral, z_r), v_up


# --- conventional AGC -----------------------------------------------------------------


@dataclass(frozen=True)
class AgcParams:
    period: float  # AGC cycle, s
    tie_schedule: float  # pu
    bias: float  # B_a, pu power per pu frequency (> 0 in this sign convention)
    kp: float
    ki: float  # 1/s
    limit: float  # |output| limit, pu
    participation: np.ndarray  # per generator of the area, sums to 1


@dataclass(frozen=True)
class AgcState:
    integral: float  # integral of ACE, pu*s
    ace: float  # last ACE, pu


def area_control_error(tie_export: float, tie_schedule: float, freq: float, bias: float) -> float:
    """ACE_a = dP_tie,a + B_a df_a (pu; f in pu). NERC's form is the same with B in MW/0.1 Hz < 0."""
    return (tie_export - tie_schedule) + bias * (freq - 1.0)


def agc_step(prm: AgcParams, st: AgcState, tie_export: float, freq: float
             ) -> tuple[AgcState, np.ndarray]:
    """One AGC cycle: ACE, PI with output limit and back-calculation anti-windup.

    When the output would pass the limit the integral is set to the value that puts the
    output exactly at the limit, so it never winds up and leaves the limit at once.
    Returns the power command (pu) for each generator of the area by participation factor.
    """
    ace = area_control_error(tie_export, prm.tie_schedule, freq, prm.bias)
    integral = st.integral + prm.period * ace
    out = -(prm.kp * ace + prm.ki * integral)
    if abs(out) > prm.limit:
        out = float(np.clip(out, -prm.limit, prm.limit))
        if prm.ki > 0:
            integral = (-out - prm.kp * ace) / prm.ki
    return AgcState(integral, ace), prm.participation * out
