"""The RES inverter's current limit and frequency-watt response (IEEE 1547-2018).

The grid-following inverter of plant_sim.model injects the current i_ref = conj(S)/conj(v_f)
through its current lag. Here S = P + jQ becomes:
  * frequency-watt: P = P_profile + p_fw, with state p_fw (``res_fw``)
        tau dp_fw/dt = -(S_rated/k) dead(df) - p_fw,
        dead(df) = df - db above db, df + db below -db, 0 inside (the no-step deadband),
    df the pu frequency deviation of the RES's area (centre-of-inertia speed), k the droop
    (1547: 5 %), db the deadband (36 mHz), tau = open-loop response time / ln 10 (90 % in
    5 s). At steady state P = P_0 - (f - f_0 - db)/(f_0 k) S_rated beyond the deadband. An
    under-frequency response assumes the headroom is there (the profile is the available
    power less a reserve the case does not model); the current limit still caps it.
  * current limit |i_ref| <= I_max: in the frame of v_f the active current P/|v_f| and the
    reactive Q/|v_f| are limited in priority order ('p': active first, the reactive gets
    what is left of I_max; 'q': the reverse).
Functions accept one state (n,) or stacked stages (n, k).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from plant_sim.power_current import power_current, power_current_jacobian, power_sensitivity
from topology.case import Case

if TYPE_CHECKING:
    from plant_sim.model import Plant


@dataclass(frozen=True)
class InverterModel:
    i_max: np.ndarray  # per RES, pu on S_b at 1 pu voltage (inf: none)
    q_priority: np.ndarray  # bool per RES
    fw: np.ndarray  # RES index of each frequency-watt state
    fw_area: np.ndarray
    fw_db: np.ndarray  # pu frequency
    fw_gain: np.ndarray  # pu power per pu frequency
    fw_tau: np.ndarray  # s

    @cached_property
    def active(self) -> bool:
        """Whether any RES has a finite limit or a frequency-watt response (asked by every
        rhs call: computed once)."""
        return bool(len(self.fw) or np.isfinite(self.i_max).any())

    @staticmethod
    def of(case: Case) -> InverterModel:
        rs = case.res
        fw = np.flatnonzero(rs.freq_watt)
        return InverterModel(rs.i_max, rs.q_priority, fw, case.buses.area[rs.bus[fw]],
                             rs.fw_db[fw], rs.fw_gain[fw], rs.fw_tau[fw])


def frequency_watt_nodes(case: Case) -> int:
    """Number of frequency-watt states of ``case``."""
    return int(np.count_nonzero(case.res.freq_watt))


def _col(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    return a[:, None] if x.ndim == 2 and a.ndim == 1 else a


def _limit_first(a, b, cap, vm):
    """Limit current a (as power a = i_a |v|) to cap, then b to what is left: values and
    partials (da'/da, da'/dvm, db'/da, db'/db, db'/dvm)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        lim_a = cap * vm
        sat_a = np.abs(a) > lim_a
        sa = np.sign(a)
        a_l = np.where(sat_a, sa * lim_a, a)
        da_da = np.where(sat_a, 0.0, 1.0)
        da_dvm = np.where(sat_a, sa * cap, 0.0)
        # what is left for b; none at all (for every vm) while a is at the cap
        room = np.where(sat_a, 0.0, np.sqrt(np.maximum(lim_a * lim_a - a_l * a_l, 0.0)))
        sat_b = np.abs(b) > room
        sb = np.sign(b)
        safe = np.maximum(room, 1e-300)
        b_l = np.where(sat_b, sb * room, b)
        slope = sat_b & ~sat_a & (room > 0)
        db_da = np.where(slope, -sb * a_l * da_da / safe, 0.0)
        db_db = np.where(sat_b, 0.0, 1.0)
        db_dvm = np.where(slope, sb * cap * cap * vm / safe, 0.0)
    return a_l, b_l, da_da, da_dvm, db_da, db_db, db_dvm


def limited_power(P, Q, vm, i_max, q_first):
    """(P', Q') within |i| <= i_max at |v_f| = vm, and partials
    (dP'/dP, dP'/dQ, dP'/dvm, dQ'/dP, dQ'/dQ, dQ'/dvm)."""
    p_l, q_l, pp, pv, qp, qq, qv = _limit_first(P, Q, i_max, vm)  # active first
    q2, p2, qq2, qv2, pq2, pp2, pv2 = _limit_first(Q, P, i_max, vm)  # reactive first
    z = np.zeros_like(pp)
    pick = lambda a, b: np.where(q_first, b, a)  # noqa: E731
    return (pick(p_l, p2), pick(q_l, q2), pick(pp, pp2), pick(z, pq2), pick(pv, pv2),
            pick(qp, z), pick(qq, qq2), pick(qv, qv2))


def _fw_target(p: Plant, x: np.ndarray):
    inv, lay = p.inverter, p.lay
    dw = (p.area_inertia_share @ x[lay.omega])[inv.fw_area] - 1.0
    db = _col(inv.fw_db, x)
    dead = np.where(dw > db, dw - db, np.where(dw < -db, dw + db, 0.0))
    return -_col(inv.fw_gain, x) * dead, (np.abs(dw) > db)


def _powers(p: Plant, x: np.ndarray, res_scale: np.ndarray):
    lay, inv = p.lay, p.inverter
    P = _col(p.res_p, x) * _col(np.asarray(res_scale, float), x)
    if len(inv.fw):
        P = P.copy()
        P[inv.fw] += x[lay.res_fw]
    Q = _col(p.res_q, x) * np.ones_like(P)
    vfd, vfq = x[lay.vf_d], x[lay.vf_q]
    vm = np.sqrt(vfd * vfd + vfq * vfq)
    lim = limited_power(P, Q, vm, _col(inv.i_max, x), _col(inv.q_priority, x))
    return vfd, vfq, vm, lim


def add_rhs(p: Plant, x: np.ndarray, dx: np.ndarray, res_scale: np.ndarray) -> None:
    """Add the current-reference term of the RES current rows and the frequency-watt rows."""
    lay, inv = p.lay, p.inverter
    vfd, vfq, _, lim = _powers(p, x, res_scale)
    i_d, i_q = power_current(lim[0], lim[1], vfd, vfq)
    inv_tau = _col(1.0 / p.res_tau_i, x)
    dx[lay.ires_d] += i_d * inv_tau
    dx[lay.ires_q] += i_q * inv_tau
    if len(inv.fw):
        target, _ = _fw_target(p, x)
        dx[lay.res_fw] += (target - x[lay.res_fw]) / _col(inv.fw_tau, x)


def jacobian_entries(p: Plant, x: np.ndarray, res_scale: np.ndarray
                     ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(rows, cols, values) of the RES reference terms and frequency-watt rows, one state x."""
    lay, inv = p.lay, p.inverter
    vfd, vfq, vm, (P, Q, pp, pq, pv, qp, qq, qv) = _powers(p, x, res_scale)
    (dd_vd, dd_vq), (dq_vd, dq_vq) = power_current_jacobian(
        P, Q, vfd, vfq, pv * vfd / vm, pv * vfq / vm, qv * vfd / vm, qv * vfq / vm)
    ti = p.res_tau_i
    rd, rq, fd, fq = lay.rows("ires_d"), lay.rows("ires_q"), lay.rows("vf_d"), lay.rows("vf_q")
    rows = [rd, rd, rq, rq]
    cols = [fd, fq, fd, fq]
    vals = [dd_vd / ti, dd_vq / ti, dq_vd / ti, dq_vq / ti]
    if len(inv.fw):
        (sd_p, sd_q), (sq_p, sq_q) = power_sensitivity(vfd, vfq)
        k = inv.fw
        rf = lay.rows("res_fw")
        # i_ref through P' and Q' on the commanded P, which p_fw adds to (dP/dp_fw = 1)
        rows += [rd[k], rq[k]]
        cols += [rf, rf]
        vals += [((sd_p * pp + sd_q * qp) / ti)[k], ((sq_p * pp + sq_q * qp) / ti)[k]]
        _, outside = _fw_target(p, x)
        share = p.area_inertia_share[inv.fw_area]
        jl, jg = np.nonzero(share)
        rows += [rf, rf[jl]]
        cols += [rf, lay.omega.start + jg]
        vals += [-1.0 / inv.fw_tau,
                 (-inv.fw_gain * outside / inv.fw_tau)[jl] * share[jl, jg]]
    del pq, qq
    return rows, cols, vals
