"""Turbine-governor rows of the plant: turbine models, deadband, valve and power limits.

Pure functions on the plant state; :mod:`plant_sim.model` puts the linear parts in A and
calls :func:`add_nonlinear` and :func:`adjust_jacobian` for the rest. Per generator
(P_m and the valve position a are deviations from the operating point, system base):

  governor (eq. 1):  T_g da/dt = -r a + e_in,   e = u_AGC - db(omega - 1)
                     e_in = e                    (non-reheat, reheat)
                     e_in = k e + (1 - k) w      (hydro: transient droop, below)
  non-reheat (eq. 1):  T_u dP_m/dt = K_t a - P_m
  reheat (TGOV1/IEEEG1 class):  T_u dx_ch/dt = K_t a - x_ch   (steam chest, aux state)
                     P_m = F_HP x_ch + (1 - F_HP) x_rh with T_RH dx_rh/dt = x_ch - x_rh,
                     written on P_m:  dP_m/dt = F_HP (K_t a - x_ch)/T_u + (x_ch - P_m)/T_RH
  hydro (HYGOV class, linearised ideal penstock):  P_m/a = K_t (1 - T_w s)/(1 + T_w s/2),
                     dP_m/dt = (2/T_w)(K_t a - P_m) - 2 K_t da/dt
                     transient droop (1 + T_R s)/(1 + T_D s) on e, T_D = (1 + R_T/r) T_R,
                     k = T_R/T_D:  T_D dw/dt = e - w   (aux state w)
  deadband db: no-step  db(y) = sign(y) max(|y| - d, 0);  step  db(y) = y if |y| > d else 0.

Limits (non-windup, as ANDES's anti-windup limiters): a state x with bounds
[x_min, x_max] and rate limits [-rate_down, rate_up] moves with
  dx/dt = clip(f, max(-rate_down, K (x_min - x)), min(rate_up, K (x_max - x))),
K = LIMIT_APPROACH_RATE. It never crosses a bound, settles exactly on it while f pushes
outward, and leaves it as soon as f reverses; in between only the rate limits act. The
valve's bounds are the positions giving P_min and P_max at steady state, its rates the
valve rate limits; P_m's bounds are P_min - P_ref and P_max - P_ref, its rates the
generation-rate constraint. With every limit inactive the rows are exactly linear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from plant_sim.layout import Layout, aux_generators
from plant_sim.operating_limits import check_dispatch, limits_at_operating_point
from topology.case import Case
from topology.units import TURBINES

LIMIT_APPROACH_RATE = 50.0  # 1/s: a limited state reaches its bound with this rate
NON_REHEAT, REHEAT, HYDRO = (TURBINES.index(k) for k in ("non_reheat", "reheat", "hydro"))


@dataclass(frozen=True)
class Governors:
    """Parameters and index sets of the turbine-governor rows (system base, per generator
    unless named otherwise)."""

    turbine: np.ndarray  # TURBINES index
    K_t: np.ndarray
    T_u: np.ndarray
    T_g: np.ndarray
    r: np.ndarray
    aux: np.ndarray  # generator -> row offset in the ``turb`` block (-1: none)
    deadband: np.ndarray  # half-width, pu speed
    deadband_step: np.ndarray
    k_in: np.ndarray  # share of e entering the valve directly (1 but for hydro)
    T_d: np.ndarray  # transient-droop lag T_D (hydro; NaN otherwise)
    hp_fraction: np.ndarray
    T_rh: np.ndarray
    T_w: np.ndarray
    a_max: np.ndarray  # valve bounds, deviation, pu valve stroke
    a_min: np.ndarray
    a_up: np.ndarray  # valve rate limits, pu/s (inf: none)
    a_down: np.ndarray
    pm_max: np.ndarray  # P_m bounds, deviation P_max - P_ref, pu on S_b
    pm_min: np.ndarray
    pm_up: np.ndarray  # generation-rate constraint, pu/s (inf: none)
    pm_down: np.ndarray

    @property
    def speed_in_linear(self) -> np.ndarray:
        """Generators whose speed enters the valve row linearly (no deadband, not hydro):
        their rows are eq. (1)'s and sit in A."""
        return (self.deadband == 0) & (self.turbine != HYDRO)

    @property
    def eq1_turbine(self) -> np.ndarray:
        return self.turbine == NON_REHEAT

    @property
    def nonlinear(self) -> np.ndarray:
        return np.flatnonzero(~self.speed_in_linear)

    def rhs_terms(self, lay: Layout, columns: bool) -> _RhsTerms:
        """The factors of ``add_nonlinear``, computed once (vectors or columns)."""
        cache = self.__dict__.setdefault("_rhs_terms", {})
        if columns not in cache:
            cache[columns] = _RhsTerms.of(self, lay, columns)
        return cache[columns]


def build_governors(case: Case, p_ref: np.ndarray) -> Governors:
    """The governor parameters of ``case`` at the operating point P_m^ref = ``p_ref``."""
    g, u = case.gens, case.gens.units
    check_dispatch(case)
    p_min, p_max = limits_at_operating_point(p_ref, g.p_min, g.p_max)
    turbine = np.asarray(u.turbine, int)
    aux = np.full(g.n, -1)
    aux[aux_generators(case)] = np.arange(len(aux_generators(case)))
    hydro = turbine == HYDRO
    T_d = np.where(hydro, (1.0 + u.droop_transient / g.r) * u.T_r, np.nan)
    k_in = np.where(hydro, u.T_r / T_d, 1.0)
    return Governors(
        turbine=turbine, K_t=g.K_t, T_u=g.T_u, T_g=g.T_g, r=g.r, aux=aux,
        deadband=np.asarray(u.deadband, float), deadband_step=np.asarray(u.deadband_step, bool),
        k_in=k_in, T_d=T_d, hp_fraction=u.hp_fraction, T_rh=u.T_rh, T_w=u.T_w,
        a_max=(p_max - p_ref) / g.K_t, a_min=(p_min - p_ref) / g.K_t,
        a_up=u.valve_open_rate, a_down=u.valve_close_rate,
        pm_max=p_max - p_ref, pm_min=p_min - p_ref, pm_up=g.ramp_up, pm_down=g.ramp_down)


def linear_rows(gv: Governors, lay: Layout) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rows, cols, values) of the linear parts of the reheat and hydro rows (A)."""
    R = lay.rows
    pm, a = R("p_m"), R("valve")
    t0 = lay.turb.start
    out = []
    rh = np.flatnonzero(gv.turbine == REHEAT)
    if len(rh):
        x = t0 + gv.aux[rh]
        F, Tu, Kt, Trh = gv.hp_fraction[rh], gv.T_u[rh], gv.K_t[rh], gv.T_rh[rh]
        out += [(x, x, -1 / Tu), (x, a[rh], Kt / Tu),
                (pm[rh], a[rh], F * Kt / Tu), (pm[rh], x, -F / Tu + 1 / Trh),
                (pm[rh], pm[rh], -1 / Trh)]
    hy = np.flatnonzero(gv.turbine == HYDRO)
    if len(hy):
        w = t0 + gv.aux[hy]
        out += [(a[hy], w, (1 - gv.k_in[hy]) / gv.T_g[hy]),
                (pm[hy], a[hy], 2 * gv.K_t[hy] / gv.T_w[hy]),
                (pm[hy], pm[hy], -2 / gv.T_w[hy]),
                (w, w, -1 / gv.T_d[hy])]
    return out


def deadband(y: np.ndarray, half: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Intentional deadband on y (pu speed): no-step or step form per element."""
    outside = np.abs(y) > half
    return np.where(outside, np.where(step, y, y - np.sign(y) * half), 0.0)


def deadband_slope(y: np.ndarray, half: np.ndarray) -> np.ndarray:
    """d db/dy away from the band's edges (1 outside, 0 inside; both forms)."""
    return (np.abs(y) > half).astype(float)


def _bounds(x, x_max, x_min, up, down):
    """(lower, upper) bound on dx/dt of the non-windup limiter, and whether each is the
    position branch (K (x_bound - x)) rather than the rate. (The same floating-point
    operations as ``_clip_in_place``, so a clipped derivative equals its bound exactly.)"""
    K = LIMIT_APPROACH_RATE
    kx = K * x
    hi_pos, lo_pos = K * x_max - kx, K * x_min - kx
    return np.maximum(-down, lo_pos), np.minimum(up, hi_pos), lo_pos > -down, hi_pos < up


@dataclass(frozen=True)
class _RhsTerms:
    """The factors ``add_nonlinear`` needs, shaped for one state (vectors) or stacked
    states (columns), computed once per plant."""

    nl: np.ndarray  # generators whose speed input is nonlinear (deadband or hydro)
    nl_valve: np.ndarray  # their valve rows
    nl_band: np.ndarray
    nl_step: np.ndarray
    nl_u_gain: np.ndarray  # (k - 1)/T_g: u/T_g is already in the valve row
    nl_s_gain: np.ndarray  # k/T_g on db(dw)
    nl_hydro: np.ndarray  # positions in nl of the hydro units
    w_rows: np.ndarray  # their transient-droop rows
    inv_T_d: np.ndarray
    hy: np.ndarray  # hydro generators
    hy_pm: np.ndarray  # their P_m rows
    two_K_t: np.ndarray  # 2 K_t of the hydro units
    # (K x_max, K x_min, up, -down; None where no rate limit) of the valve rows, the P_m
    # rows, and both at once (P_m then valve: adjacent blocks) when no hydro unit needs
    # the clipped valve rate inside the P_m row
    a_bounds: tuple
    pm_bounds: tuple
    joint_bounds: tuple | None

    @classmethod
    def of(cls, gv: Governors, lay: Layout, columns: bool) -> _RhsTerms:
        def sh(v: np.ndarray) -> np.ndarray:
            return np.asarray(v)[:, None] if columns else np.asarray(v)

        K = LIMIT_APPROACH_RATE
        nl = gv.nonlinear
        k = gv.k_in[nl]
        nl_hydro = np.flatnonzero(gv.turbine[nl] == HYDRO)
        hy = np.flatnonzero(gv.turbine == HYDRO)
        def bounds(x_max, x_min, up, down) -> tuple:
            rates = bool(np.isfinite(up).any() or np.isfinite(down).any())
            return (sh(K * x_max), sh(K * x_min), sh(up) if rates else None,
                    sh(-down) if rates else None)

        return cls(
            nl=nl, nl_valve=lay.valve.start + nl, nl_band=sh(gv.deadband[nl]),
            nl_step=sh(gv.deadband_step[nl]), nl_u_gain=sh((k - 1) / gv.T_g[nl]),
            nl_s_gain=sh(k / gv.T_g[nl]), nl_hydro=nl_hydro,
            w_rows=lay.turb.start + gv.aux[nl[nl_hydro]], inv_T_d=sh(1 / gv.T_d[nl[nl_hydro]]),
            hy=hy, hy_pm=lay.p_m.start + hy, two_K_t=sh(2 * gv.K_t[hy]),
            a_bounds=bounds(gv.a_max, gv.a_min, gv.a_up, gv.a_down),
            pm_bounds=bounds(gv.pm_max, gv.pm_min, gv.pm_up, gv.pm_down),
            joint_bounds=bounds(*(np.concatenate([p, a]) for p, a in (
                (gv.pm_max, gv.a_max), (gv.pm_min, gv.a_min), (gv.pm_up, gv.a_up),
                (gv.pm_down, gv.a_down)))) if lay.p_m.stop == lay.valve.start else None)


def _clip_in_place(dx: np.ndarray, x: np.ndarray, bounds: tuple) -> None:
    """dx = clip(dx, max(-down, K (x_min - x)), min(up, K (x_max - x))), in place."""
    k_max, k_min, up, neg_down = bounds
    kx = LIMIT_APPROACH_RATE * x
    lo, hi = k_min - kx, k_max - kx
    if up is not None:
        np.maximum(lo, neg_down, out=lo)
        np.minimum(hi, up, out=hi)
    np.minimum(np.maximum(dx, lo, out=dx), hi, out=dx)  # np.clip's definition, without its wrapper


def add_nonlinear(gv: Governors, lay: Layout, x: np.ndarray, u: np.ndarray,
                  dx: np.ndarray) -> None:
    """Add the nonlinear governor terms to dx (linear part, u/T_g already in) and apply
    the limits, in place; x and dx are (n,) or (n, k)."""
    t = gv.rhs_terms(lay, x.ndim == 2)
    if len(t.nl):
        s = deadband(x[lay.omega][t.nl] - 1.0, t.nl_band, t.nl_step)
        un = u[t.nl][:, None] if x.ndim == 2 else u[t.nl]
        # e = u - db(dw) enters the valve row with gain k (u/T_g is already in)
        dx[t.nl_valve] += t.nl_u_gain * un - t.nl_s_gain * s
        if len(t.nl_hydro):
            dx[t.w_rows] += (un[t.nl_hydro] - s[t.nl_hydro]) * t.inv_T_d
    if not len(t.hy) and t.joint_bounds is not None:
        rows = slice(lay.p_m.start, lay.valve.stop)
        _clip_in_place(dx[rows], x[rows], t.joint_bounds)
        return
    da = dx[lay.valve]
    _clip_in_place(da, x[lay.valve], t.a_bounds)
    if len(t.hy):
        dx[t.hy_pm] -= t.two_K_t * da[t.hy]
    _clip_in_place(dx[lay.p_m], x[lay.p_m], t.pm_bounds)


def input_matrix(gv: Governors, lay: Layout) -> sp.csr_matrix:
    """d(rhs)/du (n, n_gen) with the limits free: u enters the valve row with k/T_g, and
    for hydro units the transient-droop memory (1/T_D) and P_m (-2 K_t k/T_g)."""
    n_gen = len(gv.r)
    gi = np.arange(n_gen)
    hy = np.flatnonzero(gv.turbine == HYDRO)
    rows = [lay.valve.start + gi, lay.turb.start + gv.aux[hy], lay.p_m.start + hy]
    cols = [gi, hy, hy]
    vals = [gv.k_in / gv.T_g, 1 / gv.T_d[hy], -2 * gv.K_t[hy] * gv.k_in[hy] / gv.T_g[hy]]
    return sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(lay.n, n_gen)).tocsr()


def _unclipped(gv: Governors, lay: Layout, x: np.ndarray, u: np.ndarray):
    """Valve and P_m derivatives before the limits at one state x (n,), and the pieces of
    the valve row's derivative (dw slope per generator)."""
    om, a, pm = x[lay.omega], x[lay.valve], x[lay.p_m]
    y = om - 1.0
    lin = gv.speed_in_linear
    s = np.where(lin, y, deadband(y, gv.deadband, gv.deadband_step))
    slope = np.where(lin, 1.0, deadband_slope(y, gv.deadband))
    w = np.zeros(len(a))
    has = gv.aux >= 0
    w[has] = x[lay.turb.start + gv.aux[has]]
    hydro = gv.turbine == HYDRO
    e_in = gv.k_in * (u - s) + np.where(hydro, (1 - gv.k_in) * w, 0.0)
    f_a = (-gv.r * a + e_in) / gv.T_g
    lo, hi, _, _ = _bounds(a, gv.a_max, gv.a_min, gv.a_up, gv.a_down)
    da = np.clip(f_a, lo, hi)
    f_p = np.where(gv.turbine == NON_REHEAT, (gv.K_t * a - pm) / gv.T_u, 0.0)
    f_p = np.where(gv.turbine == REHEAT,
                   gv.hp_fraction * (gv.K_t * a - w) / gv.T_u + (w - pm) / gv.T_rh, f_p)
    f_p = np.where(hydro, 2 / gv.T_w * (gv.K_t * a - pm) - 2 * gv.K_t * da, f_p)
    return f_a, f_p, slope


def _clip_branch(f, x, x_max, x_min, up, down):
    """Per element: 0 free, +1/-1 held by the upper/lower bound; and whether that bound is
    the position (True) or the rate."""
    lo, hi, lo_pos, hi_pos = _bounds(x, x_max, x_min, up, down)
    side = np.where(f > hi, 1, np.where(f < lo, -1, 0))
    pos = np.where(side > 0, hi_pos, np.where(side < 0, lo_pos, False))
    return side, pos


def limit_status(gv: Governors, lay: Layout, x: np.ndarray, dx: np.ndarray
                 ) -> dict[str, np.ndarray]:
    """Which limit holds each generator at state x (n,) with derivative dx (the plant's
    rhs there): ``p_m_limit`` +1/-1 P_m held at P_max/P_min (by its own bound or by the
    valve's), ``ramp_limit`` +1/-1 P_m's rate held by the GRC, ``valve_limit`` +1/-1 the
    valve held by a position or rate limit (0: free). A held row's derivative is its
    bound, which the clip copies exactly."""
    va, vpos = _held(dx[lay.valve], x[lay.valve], gv.a_max, gv.a_min, gv.a_up, gv.a_down)
    side, pos = _held(dx[lay.p_m], x[lay.p_m], gv.pm_max, gv.pm_min, gv.pm_up, gv.pm_down)
    # at P_max (P_min): P_m held at its bound, or the valve held at the position that
    # gives it (then P_m rests on the bound with nothing left to clip)
    at_bound = np.where(pos, side, np.where(vpos, va, 0))
    return {"p_m_limit": at_bound, "ramp_limit": np.where(pos, 0, side), "valve_limit": va}


def _held(d, x, x_max, x_min, up, down):
    """From a clipped derivative d: +1/-1 where it equals the upper/lower bound, and
    whether that bound is the position (True) or the rate."""
    lo, hi, lo_pos, hi_pos = _bounds(x, x_max, x_min, up, down)
    side = np.where(d >= hi, 1, np.where(d <= lo, -1, 0))
    return side, np.where(side > 0, hi_pos, np.where(side < 0, lo_pos, False))


def adjust_jacobian(gv: Governors, lay: Layout, x: np.ndarray, u: np.ndarray,
                    J: sp.csr_matrix | np.ndarray) -> sp.csr_matrix | np.ndarray:
    """J (A and the network terms) with the governor rows made exact at x (n,); a dense J
    (``model.dense_jacobian``) is changed in place, to the same numbers."""
    fix = _governor_rows(gv, lay, x, u)
    if fix is None:
        return J
    rows, cols, vals, held_rows, pos_rows = fix
    K = LIMIT_APPROACH_RATE
    if isinstance(J, np.ndarray):
        np.add.at(J, (rows, cols), vals)
        if len(held_rows):  # held rows: replaced by the bound's derivative
            J[held_rows] = 0.0
            np.add.at(J, (pos_rows, pos_rows), -K)
        return J
    J = J + sp.coo_matrix((vals, (rows, cols)), shape=J.shape).tocsr()
    if len(held_rows):
        keep = np.ones(J.shape[0])
        keep[held_rows] = 0.0
        J = (sp.diags(keep) @ J + sp.coo_matrix(
            (np.full(len(pos_rows), -K), (pos_rows, pos_rows)), shape=J.shape)).tocsr()
    return J


def _governor_rows(gv: Governors, lay: Layout, x: np.ndarray, u: np.ndarray):
    """What the governor rows of the Jacobian need at x (n,) beyond A: None (nothing), or
    the entries to add (rows, cols, values, repeats summed), the rows a limit holds (their
    entries replaced) and of those the ones held at a position (-K on the diagonal)."""
    K = LIMIT_APPROACH_RATE
    n_gen = len(gv.r)
    gi = np.arange(n_gen)
    om, a_r, pm_r = lay.omega.start + gi, lay.valve.start + gi, lay.p_m.start + gi
    a, pm = x[lay.valve], x[lay.p_m]
    f_a, f_p, slope = _unclipped(gv, lay, x, u)
    va, vpos = _clip_branch(f_a, a, gv.a_max, gv.a_min, gv.a_up, gv.a_down)
    ps, ppos = _clip_branch(f_p, pm, gv.pm_max, gv.pm_min, gv.pm_up, gv.pm_down)
    if not (len(gv.nonlinear) or va.any() or ps.any() or np.any(gv.turbine == HYDRO)):
        return None
    rows, cols, vals = [], [], []
    # speed entries of the rows whose speed input is not in A
    nl = gv.nonlinear
    rows.append(a_r[nl])
    cols.append(om[nl])
    vals.append(-gv.k_in[nl] * slope[nl] / gv.T_g[nl])
    hy = np.flatnonzero(gv.turbine == HYDRO)
    w_r = lay.turb.start + gv.aux[hy]
    rows.append(w_r)
    cols.append(om[hy])
    vals.append(-slope[hy] / gv.T_d[hy])
    # hydro P_m rows: -2 K_t times the valve row as it acts (free or held)
    free = va[hy] == 0
    c2 = -2 * gv.K_t[hy]
    h = hy[free]
    rows += [pm_r[h], pm_r[h], pm_r[h]]
    cols += [a_r[h], om[h], w_r[free]]
    vals += [c2[free] * -gv.r[h] / gv.T_g[h], c2[free] * -gv.k_in[h] * slope[h] / gv.T_g[h],
             c2[free] * (1 - gv.k_in[h]) / gv.T_g[h]]
    held = (va[hy] != 0) & vpos[hy]
    rows.append(pm_r[hy[held]])
    cols.append(a_r[hy[held]])
    vals.append(c2[held] * -K)
    held_rows = np.concatenate([a_r[va != 0], pm_r[ps != 0]])
    pos_rows = np.concatenate([a_r[(va != 0) & vpos], pm_r[(ps != 0) & ppos]])
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), held_rows, pos_rows
