"""Area level: E-AGC's area interaction variable and LQR (eqs. 8, 12), and conventional AGC.

Pure functions, one area at a time. Sums use math.fsum so the result does not depend on
the order in which generator messages arrive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.limits import DOWN, UP, blocked, water_fill
from agents.lqr import integrator_lqr_gain


@dataclass(frozen=True)
class AreaParams:
    """Constants an area agent holds about itself and its generators (system base)."""

    period: float  # T_r (E-AGC) or the AGC cycle, s
    tie_schedule: float  # scheduled net export, pu (the operating point)
    gain: np.ndarray  # area LQR gains K_r per generator of the area, 1/s
    share: np.ndarray  # how u_s is split among the area's generators (sums to 1)
    # each generator's command range (agents.limits.command_range), pu; None: unbounded
    v_min: np.ndarray | None = None
    v_max: np.ndarray | None = None
    anti_windup: bool = True  # re-share to units with headroom, stop integrating beyond
    # "tie": z_r carries the tie-line deviation (scheduled interchange); "system": the
    # paper's, z_r = sum z_c and the area term washed out with ``washout`` s
    coordination: str = "tie"
    washout: float = math.inf


def area_params(period: float, tie_schedule: float, q_area: float, r_weights: np.ndarray,
                v_min: np.ndarray | None = None, v_max: np.ndarray | None = None,
                anti_windup: bool = True, coordination: str = "tie",
                washout: float = math.inf) -> AreaParams:
    """Area LQR (eq. 12) gains from Q_r and R_r; u_s is shared by the same 1/R_i weights."""
    gain = integrator_lqr_gain(q_area, r_weights)
    inv = 1.0 / np.asarray(r_weights, float)
    return AreaParams(period, tie_schedule, gain, inv / inv.sum(), v_min, v_max, anti_windup,
                      coordination, washout)


@dataclass(frozen=True)
class AreaState:
    tie_integral: float  # integral of the tie-line export deviation, pu*s
    z_r: float  # last area interaction variable, pu*s
    z_r_lowpass: float = 0.0  # "system" coordination: the washout's memory of z_r, pu*s


def area_interaction(z_c: np.ndarray, tie_integral: float) -> float:
    """z_r = sum of the area's z_c plus the integral of its tie-line export deviation (eq. 8).

    dz_r/dt = (commanded - delivered generation) + (export - scheduled export): the
    area's own net power imbalance, a dynamic ACE whose steady state is ACE with the
    natural frequency bias. The tie term pins how a disturbance is split between areas.
    """
    return math.fsum(np.asarray(z_c, float).tolist()) + tie_integral


def lqr_commands(prm: AreaParams, z_r: float, v_s: float) -> np.ndarray:
    """Each generator's command: its area LQR term -K_r,i z_r (eq. 12) plus its share of the
    system command v_s, pu."""
    return -prm.gain * z_r + prm.share * v_s


def area_step(prm: AreaParams, st: AreaState, z_c: np.ndarray, tie_export: float,
              v_s: float, limited: np.ndarray | None = None) -> tuple[AreaState, np.ndarray]:
    """One area period: integrate the tie deviation, form z_r, run the area LQR.

    Returns the new state and the power command v_up (pu) for each generator of the
    area: its LQR term -K_r,i z_r plus its share of the system command v_s. With command
    ranges and ``anti_windup``: a unit's share beyond its range goes to the units with
    headroom (``water_fill``, in the LQR's proportions); beyond what all of them can
    deliver the tie-line integral is set back so the command sits at that bound
    (back-calculation), and it stops while every unit is ``limited`` in the direction it
    pushes (their generation-rate constraints: the flags of their last z_c).
    """
    if prm.coordination == "system":
        return _system_coordinated_step(prm, st, z_c, v_s)
    tie_dev = tie_export - prm.tie_schedule
    tie_integral = st.tie_integral + prm.period * tie_dev
    z_r = area_interaction(z_c, tie_integral)
    v_up = lqr_commands(prm, z_r, v_s)
    if prm.v_min is None or not prm.anti_windup:
        return AreaState(tie_integral, z_r, st.z_r_lowpass), v_up
    live = prm.gain > 0
    total = float(v_up.sum())  # (array methods: np.sum's wrapper costs more than the sum)
    lo, hi = float(prm.v_min[live].sum()), float(prm.v_max[live].sum())
    push = UP if tie_dev < 0 else DOWN  # a short area (importing) drives z_r down, v up
    if (total > hi or total < lo) and live.any():
        # back-calculation: the tie integral that puts the area's command exactly at what
        # its units can deliver together, so it leaves the limit as soon as the need turns
        z_r = (float((prm.share * v_s).sum()) - (hi if total > hi else lo)) / float(
            prm.gain.sum())
        tie_integral = z_r - area_interaction(z_c, 0.0)
        v_up = lqr_commands(prm, z_r, v_s)
    elif tie_dev != 0 and blocked(push, limited, prm.gain):
        tie_integral = st.tie_integral  # conditional integration: no unit can follow now
        z_r = area_interaction(z_c, tie_integral)
        v_up = lqr_commands(prm, z_r, v_s)
    return AreaState(tie_integral, z_r, st.z_r_lowpass), _within_range(prm, v_up)


def _system_coordinated_step(prm: AreaParams, st: AreaState, z_c: np.ndarray, v_s: float
                             ) -> tuple[AreaState, np.ndarray]:
    """The paper's coordination: no scheduled interchange. z_r = sum z_c (eq. 8 as written);
    the area LQR acts on z_r through a washout, so it speeds the response but has no d.c.
    gain: at steady state each area delivers its share of the system command v_s alone,
    and the system LQR's R_s (not an interchange schedule) decides the split."""
    z_r = area_interaction(z_c, 0.0)
    alpha = 1.0 - math.exp(-prm.period / prm.washout)
    highpass = z_r - st.z_r_lowpass
    v_up = lqr_commands(prm, highpass, v_s)
    if prm.v_min is not None and prm.anti_windup:
        v_up = _within_range(prm, v_up)
    return AreaState(0.0, z_r, st.z_r_lowpass + alpha * highpass), v_up


def _within_range(prm: AreaParams, v_up: np.ndarray) -> np.ndarray:
    """The commands as they are while every unit can follow; else the same total re-shared
    to the units with headroom."""
    if (v_up <= prm.v_max).all() and (v_up >= prm.v_min).all():
        return v_up
    return water_fill(float(v_up.sum()), prm.gain, prm.v_min, prm.v_max)


# --- conventional AGC -----------------------------------------------------------------


@dataclass(frozen=True)
class AgcParams:
    """A utility's AGC for one area: tie-line bias ACE with a bias setting, a first-order
    ACE filter, control zones (deadband / regulating / assist) and a PI on the filtered
    ACE, every AGC cycle (docs/formulation.md, Conventional AGC, gives the sources)."""

    period: float  # AGC cycle, s
    tie_schedule: float  # pu
    bias: float  # B_a, pu power per pu frequency (> 0 in this sign convention)
    kp: float
    ki: float  # 1/s
    limit: float  # |output| limit, pu
    participation: np.ndarray  # per generator of the area, sums to 1
    v_min: np.ndarray | None = None  # each generator's command range, pu; None: unbounded
    v_max: np.ndarray | None = None
    anti_windup: bool = True  # respect the units' ranges and limit flags (else only `limit`)
    filter_s: float = 0.0  # ACE filter time constant, s (0: none)
    deadband: float = 0.0  # |filtered ACE| up to this: no correction, pu
    assist: float = math.inf  # |filtered ACE| beyond this: the assist zone, pu
    assist_gain: float = 1.0  # gain factor in the assist zone


@dataclass(frozen=True)
class AgcState:
    integral: float  # integral of the ACE acted on, pu*s
    ace: float  # last raw ACE, pu
    ace_filtered: float = 0.0  # the filter's output, pu


def ace_acted_on(prm: AgcParams, ace_filtered: float) -> float:
    """The control zones: 0 in the deadband, the filtered ACE in the regulating zone, times
    ``assist_gain`` in the assist zone."""
    size = abs(ace_filtered)
    if size <= prm.deadband:
        return 0.0
    return ace_filtered * (prm.assist_gain if size > prm.assist else 1.0)


def area_control_error(tie_export: float, tie_schedule: float, freq: float, bias: float) -> float:
    """ACE_a = dP_tie,a + B_a df_a (pu; f in pu). NERC's form is the same with B in MW/0.1 Hz < 0."""
    return (tie_export - tie_schedule) + bias * (freq - 1.0)


def agc_step(prm: AgcParams, st: AgcState, tie_export: float, freq: float,
             limited: np.ndarray | None = None) -> tuple[AgcState, np.ndarray]:
    """One AGC cycle: ACE, its filter and zones, PI with output limit and back-calculation
    anti-windup.

    When the output would pass the limit the integral is set to the value that puts the
    output exactly at the limit, so it never winds up and leaves the limit at once. With
    the units' command ranges the limit is also what they can deliver together, the
    output is re-shared to the units with headroom, and the integral holds while every
    unit is ``limited`` (its z_c flag) in the direction ACE pushes.
    Returns the power command (pu) for each generator of the area by participation factor.
    """
    ace = area_control_error(tie_export, prm.tie_schedule, freq, prm.bias)
    # first-order filter sampled at the AGC cycle (exact for ACE held over the cycle)
    alpha = 1.0 - math.exp(-prm.period / prm.filter_s) if prm.filter_s > 0 else 1.0
    ace_f = st.ace_filtered + alpha * (ace - st.ace_filtered)
    acted = ace_acted_on(prm, ace_f)
    bounded = prm.v_min is not None and prm.anti_windup
    part = prm.participation
    push = UP if acted < 0 else DOWN  # short (ACE < 0): the integral drives the output up
    if bounded and acted != 0 and limited is not None and blocked(push, limited, part):
        integral = st.integral  # every unit is held by its rate or range: do not integrate
    else:
        integral = st.integral + prm.period * acted
    out = -(prm.kp * acted + prm.ki * integral)
    lo, hi = -prm.limit, prm.limit
    if bounded:
        live = part > 0
        lo, hi = max(lo, float(np.sum(prm.v_min[live]))), min(hi, float(np.sum(prm.v_max[live])))
    if out > hi or out < lo:
        out = float(np.clip(out, lo, hi))
        if prm.ki > 0:
            integral = (-out - prm.kp * acted) / prm.ki
    v = part * out
    if bounded and (np.any(v > prm.v_max) or np.any(v < prm.v_min)):
        v = water_fill(out, part, prm.v_min, prm.v_max)
    return AgcState(integral, ace, ace_f), v
