"""The nonlinear dq-frame plant: eqs. (1)-(3) of the paper, assembled as one vectorized system.

Per-unit system: powers, voltages and currents in pu on the case's S_b and bus nominal
voltages; time in seconds; speeds in pu of omega_0 = 2*pi*f_0; angles in rad. The network
reference frame rotates at omega_0, so an RL branch  L di/dt = -R i - j*omega_0*L*i + v
(eqs. 2-3, with the frame speed as the paper's omega) becomes, with x = omega_0*L in pu,
    di/dt = (omega_0/x) (v - r i) - j*omega_0*i.
Bus voltages are states: (b/omega_0) dv/dt = sum(i_in) - g v - j*b*v, with b the bus
capacitance (pi line charging + shunt). Generators are an EMF E*exp(j*delta) behind the
branch r_a + j*x_d (docs/formulation.md says why).

The right-hand side is ``A @ x + c + nonlinear(x) + input terms`` with A sparse and
constant between topology events; the Jacobian is A plus a few analytic entries.
Functions accept one state (n,) or several stacked as columns (n, k).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from plant_sim import exciter, inverter, loads
from plant_sim.exciter import ExciterModel, emf_magnitude
from plant_sim.inverter import InverterModel
from plant_sim.layout import Layout
from plant_sim.loads import ZipLoads, impedance_power
from plant_sim.powerflow import solve_power_flow
from plant_sim.turbine import (
    Governors,
    add_nonlinear,
    adjust_jacobian,
    build_governors,
    linear_rows,
)
from topology.case import Case

# smallest X/R of an RL load (x_L >= LOAD_MIN_Q_RATIO * r_L); loads with less reactive
# power get a shunt capacitor that supplies the difference at the operating point.
LOAD_MIN_Q_RATIO = 0.1
DENSE_MAX_STATES = 128  # up to this many states dense matrices beat scipy.sparse's per-call cost


@dataclass(frozen=True)
class Plant:
    """Numeric parameters of the dynamic plant (system base) and its sparse linear part."""

    case: Case
    lay: Layout
    omega0: float
    # generators (eq. 1)
    M: np.ndarray
    D: np.ndarray
    K_t: np.ndarray
    T_u: np.ndarray
    T_g: np.ndarray
    r: np.ndarray
    E: np.ndarray  # EMF magnitude, pu
    p_ref: np.ndarray  # P_m^ref, pu
    x_d: np.ndarray
    r_a: np.ndarray
    gen_bus: np.ndarray
    gov: Governors  # turbine-governor parameters and limits (plant_sim.turbine)
    # loads (eq. 2)
    load_r: np.ndarray
    load_x: np.ndarray
    load_bus: np.ndarray
    # lines (eq. 3)
    line_on: np.ndarray
    # buses
    bus_g: np.ndarray
    bus_b: np.ndarray  # total capacitance (line charging + shunts + cap_added), pu
    # renewables
    res_p: np.ndarray
    res_q: np.ndarray
    res_tau_i: np.ndarray
    res_tau_v: np.ndarray
    res_bus: np.ndarray
    # assembled linear part
    A: sp.csr_matrix
    A_load_v: sp.csr_matrix  # load-row coupling to bus voltage, times the load factor
    c: np.ndarray
    # exciters, controlled parts of ZIP loads, RES limits (None: the case has none)
    exc: ExciterModel | None = None
    zload: ZipLoads | None = None
    inverter: InverterModel | None = None

    @property
    def n(self) -> int:
        return self.lay.n

    @property
    def dense(self) -> bool:
        """Small enough for dense products and factors (scipy.sparse's per-call cost would
        dominate)."""
        return self.n <= DENSE_MAX_STATES

    @cached_property
    def linear(self) -> np.ndarray | sp.csr_matrix:
        """A for products: dense for small plants."""
        return self.A.toarray() if self.dense else self.A

    @cached_property
    def _rhs_constants(self) -> tuple[RhsConstants, RhsConstants]:
        return RhsConstants.of(self, False), RhsConstants.of(self, True)

    def rhs_constants(self, columns: bool) -> RhsConstants:
        """The factors ``rhs`` needs, computed once per plant (vectors or columns)."""
        return self._rhs_constants[columns]

    @cached_property
    def tie_lines(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tie-line indices, their from buses, their to buses)."""
        ln = self.case.lines
        tie = np.flatnonzero(ln.tie)
        return tie, ln.f[tie], ln.t[tie]

    def _area_incidence(self, areas: np.ndarray) -> np.ndarray:
        """(area, element) 0/1 matrix of the area each element (bus, generator...) is in."""
        return np.eye(self.case.n_areas)[:, areas]

    @cached_property
    def tie_from_area(self) -> np.ndarray:
        """(area, tie line) incidence of each tie line's from end."""
        return self._area_incidence(self.case.buses.area[self.tie_lines[1]])

    @cached_property
    def tie_to_area(self) -> np.ndarray:
        """(area, tie line) incidence of each tie line's to end."""
        return self._area_incidence(self.case.buses.area[self.tie_lines[2]])

    @cached_property
    def area_inertia_share(self) -> np.ndarray:
        """(area, generator) M_i / M_area: a row times omega is the area's COI speed."""
        member = self._area_incidence(self.case.gens.area)
        return member * self.M / (member @ self.M)[:, None]

    @cached_property
    def controlled_load_draw(self) -> np.ndarray | sp.csr_matrix:
        """(bus, controlled load) incidence times omega_0/b of the bus: the ZIP loads'
        controlled currents on the bus-voltage rows (plant_sim.loads)."""
        zl = self.zload
        out = sp.csr_matrix((self.omega0 / self.bus_b[zl.bus], (zl.bus, np.arange(zl.n))),
                            shape=(self.lay.n_bus, zl.n))
        return out.toarray() if self.dense else out

    @cached_property
    def load_coupling_dense(self) -> np.ndarray:
        """A_load_v as a dense array (the Jacobian of a small plant, ``dense_jacobian``)."""
        return self.A_load_v.toarray()

    @cached_property
    def load_rows_coupling(self) -> np.ndarray | sp.csr_matrix:
        """The load-current rows (d then q) of A_load_v, dense like ``linear`` for small
        plants (the other rows are zero)."""
        lay = self.lay
        rows = self.A_load_v[lay.iload_d.start:lay.iload_q.stop]
        return rows.toarray() if self.dense else rows.tocsr()


def build_plant(case: Case) -> tuple[Plant, np.ndarray]:
    """Solve the power flow, derive the dynamic parameters and the equilibrium state x0."""
    _check_dynamic_lines(case)
    op = solve_power_flow(case)
    lay = Layout.of(case)
    g, ln, ld, rs = case.gens, case.lines, case.loads, case.res
    omega0 = case.omega0
    v = op.v

    # split each bus's generation among its generators: P by dispatch, Q by rating
    s_gen = np.zeros(g.n, complex)
    p_gen = g.p.copy()
    for bus in np.unique(g.bus):
        at = np.flatnonzero(g.bus == bus)
        ref = np.intersect1d(at, g.angle_ref)  # a slack generator balances its bus
        if len(ref):
            others = at[at != ref[0]]
            p_gen[ref[0]] = op.s_gen_bus[bus].real - p_gen[others].sum()
        q_share = g.mva[at] / g.mva[at].sum()
        s_gen[at] = p_gen[at] + 1j * op.s_gen_bus[bus].imag * q_share
    vg = v[g.bus]
    ig = np.conj(s_gen / vg)
    emf = vg + (g.r_a + 1j * g.x_d) * ig
    p_ref = (emf * np.conj(ig)).real

    # RL loads matching the operating-point power of the loads' constant-impedance part at
    # the solved voltage (none, z = inf, where that part is zero; plant_sim.loads)
    vl = v[ld.bus]
    s_z = impedance_power(case)
    q_rl = np.maximum(s_z.imag, LOAD_MIN_Q_RATIO * s_z.real)
    rl_on = (s_z.real > 0) | (q_rl > 0)
    s_rl = np.where(rl_on, s_z.real + 1j * q_rl, 1.0)
    z_load = np.where(rl_on, np.abs(vl) ** 2 / np.conj(s_rl), complex(0.0, np.inf))
    extra_b = np.zeros(len(case.buses.ids))
    np.add.at(extra_b, ld.bus, (q_rl - s_z.imag) / np.abs(vl) ** 2)

    bus_b = case.buses.shunt.imag + extra_b + case.buses.cap_added
    np.add.at(bus_b, ln.f, 0.5 * ln.b / ln.tap**2)
    np.add.at(bus_b, ln.t, 0.5 * ln.b)

    plant = Plant(
        case=case, lay=lay, omega0=omega0,
        M=g.M, D=g.D, K_t=g.K_t, T_u=g.T_u, T_g=g.T_g, r=g.r,
        E=np.abs(emf), p_ref=p_ref, x_d=g.x_d, r_a=g.r_a, gen_bus=g.bus,
        gov=build_governors(case, p_ref),
        load_r=z_load.real, load_x=z_load.imag, load_bus=ld.bus,
        line_on=np.ones(ln.n, bool),
        bus_g=case.buses.shunt.real, bus_b=bus_b,
        res_p=rs.p, res_q=rs.q, res_tau_i=rs.tau_i, res_tau_v=rs.tau_v, res_bus=rs.bus,
        A=sp.csr_matrix((lay.n, lay.n)), A_load_v=sp.csr_matrix((lay.n, lay.n)),
        c=np.zeros(lay.n),
        exc=(ExciterModel.of(case.exciters, g, v, np.abs(emf), f"{case.name}: ") if lay.n_exc
             else None),
        zload=ZipLoads.of(case, v) if lay.n_ldc else None,
        inverter=InverterModel.of(case) if rs.n else None,
    )
    plant = assemble(plant)

    x0 = np.zeros(lay.n)
    x0[lay.delta] = np.angle(emf)
    x0[lay.omega] = 1.0
    x0[lay.ig_d], x0[lay.ig_q] = ig.real, ig.imag
    il = (v[ln.f] / (ln.tap * np.exp(1j * ln.shift)) - v[ln.t]) / (ln.r + 1j * ln.x)
    x0[lay.il_d], x0[lay.il_q] = il.real, il.imag
    iload = np.where(rl_on, vl / np.where(rl_on, z_load, 1.0), 0.0)
    x0[lay.iload_d], x0[lay.iload_q] = iload.real, iload.imag
    ires = np.conj((rs.p + 1j * rs.q) / v[rs.bus])
    x0[lay.ires_d], x0[lay.ires_q] = ires.real, ires.imag
    x0[lay.vf_d], x0[lay.vf_q] = v[rs.bus].real, v[rs.bus].imag
    x0[lay.v_d], x0[lay.v_q] = v.real, v.imag
    if plant.exc is not None:
        x0[lay.exc_vm], x0[lay.exc_ll], x0[lay.exc_E] = exciter.initial_state(plant.exc, v,
                                                                              np.abs(emf))
    if plant.zload is not None:
        ic = loads.initial_currents(plant.zload, v)
        x0[lay.ldc_d], x0[lay.ldc_q] = ic.real, ic.imag
    return plant, x0


def _check_dynamic_lines(case: Case) -> None:
    """The dynamic network's lines are RL branches (eq. 3): a series capacitor (x <= 0) is read
    by the power flow but has no branch model here. The phasor network (plant_sim.phasor)
    takes x < 0 (v = (r + jx) i holds for either sign); x = 0 has no row in either."""
    ln = case.lines
    phasor = case.control.get("network") == "phasor"
    bad = np.flatnonzero(ln.x == 0 if phasor else ln.x <= 0)
    if len(bad):
        k = bad[0]
        from topology.errors import TopologyError

        if phasor:
            raise TopologyError(f"{case.name}: line '{ln.ids[k]}' has x = 0 pu ({len(bad)} such "
                                "line(s)): the phasor network needs a branch reactance")
        raise TopologyError(f"{case.name}: line '{ln.ids[k]}' has x = {ln.x[k]:g} pu (series "
                            f"compensation; {len(bad)} such line(s)): the dynamic network models "
                            "lines as RL branches (eq. 3), so only the power flow reads it "
                            "(the phasor network, [control] network = 'phasor', takes it)")


def with_line_status(plant: Plant, line_on: np.ndarray) -> Plant:
    """The plant with some lines out of service (A re-assembled)."""
    return assemble(replace(plant, line_on=np.asarray(line_on, bool).copy()))


def assemble(p: Plant) -> Plant:
    """Build the sparse linear part A, the load-voltage coupling and the constant vector c."""
    lay, w0, case = p.lay, p.omega0, p.case
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []

    def put(r: np.ndarray, c: np.ndarray, v: np.ndarray | float) -> None:
        r = np.asarray(r)
        rows.append(r)
        cols.append(np.asarray(c))
        vals.append(np.broadcast_to(np.asarray(v, float), r.shape))

    R = lay.rows
    d, om, pm, a = R("delta"), R("omega"), R("p_m"), R("valve")
    igd, igq = R("ig_d"), R("ig_q")
    vd, vq = R("v_d"), R("v_q")
    c = np.zeros(lay.n)

    # eq. (1): generator and primary governor
    put(d, om, w0)
    c[d] = -w0
    put(om, pm, 1 / p.M)
    put(om, om, -p.D / p.M)
    c[om] = (p.p_ref + p.D) / p.M
    # (the P_m rows of reheat and hydro units, and the speed input of units with a
    # deadband or a hydro governor, are in plant_sim.turbine)
    nr, sa = p.gov.eq1_turbine, p.gov.speed_in_linear
    put(pm[nr], pm[nr], -1 / p.T_u[nr])
    put(pm[nr], a[nr], p.K_t[nr] / p.T_u[nr])
    put(a, a, -p.r / p.T_g)
    put(a[sa], om[sa], -1 / p.T_g[sa])
    c[a[sa]] = 1 / p.T_g[sa]
    for rows_, cols_, vals_ in linear_rows(p.gov, lay):
        put(rows_, cols_, vals_)

    def branch(rd, rq, r_, x_, vd_from, vq_from, scale_from):
        """RL branch rows: di/dt = (w0/x)(v_from*scale - r i) - j w0 i (v_to added by caller)."""
        put(rd, rd, -w0 * r_ / x_)
        put(rd, rq, w0)
        put(rq, rq, -w0 * r_ / x_)
        put(rq, rd, -w0)
        if vd_from is not None:
            put(rd, vd_from, w0 / x_ * scale_from)
            put(rq, vq_from, w0 / x_ * scale_from)

    # generator internal branch EMF -> bus (EMF term is nonlinear, see rhs)
    branch(igd, igq, p.r_a, p.x_d, None, None, 1.0)
    put(igd, vd[p.gen_bus], -w0 / p.x_d)
    put(igq, vq[p.gen_bus], -w0 / p.x_d)

    # lines (eq. 3), from side behind an ideal transformer of ratio tap
    ln = case.lines
    on = p.line_on
    ild, ilq = R("il_d"), R("il_q")
    branch(ild, ilq, ln.r, ln.x, None, None, 1.0)
    # a phase shifter (ratio tap e^{j shift}) turns v_f by -shift and i_l by +shift
    cs, sn = np.cos(ln.shift), np.sin(ln.shift)
    put(ild[on], vd[ln.f[on]], (w0 / ln.x / ln.tap * cs)[on])
    put(ilq[on], vq[ln.f[on]], (w0 / ln.x / ln.tap * cs)[on])
    ps = on & (ln.shift != 0)
    put(ild[ps], vq[ln.f[ps]], (w0 / ln.x / ln.tap * sn)[ps])
    put(ilq[ps], vd[ln.f[ps]], -(w0 / ln.x / ln.tap * sn)[ps])
    put(ild[on], vd[ln.t[on]], -(w0 / ln.x)[on])
    put(ilq[on], vq[ln.t[on]], -(w0 / ln.x)[on])

    # loads (eq. 2): bus -> ground; voltage coupling kept apart so a load factor can scale it
    lrd, lrq = R("iload_d"), R("iload_q")
    branch(lrd, lrq, p.load_r, p.load_x, None, None, 1.0)
    A_lv = sp.coo_matrix(
        (np.concatenate([w0 / p.load_x, w0 / p.load_x]),
         (np.concatenate([lrd, lrq]), np.concatenate([vd[p.load_bus], vq[p.load_bus]]))),
        shape=(lay.n, lay.n)).tocsr()

    # renewable: current-loop lag (reference is nonlinear) and voltage filter
    rd, rq, fd, fq = R("ires_d"), R("ires_q"), R("vf_d"), R("vf_q")
    put(rd, rd, -1 / p.res_tau_i)
    put(rq, rq, -1 / p.res_tau_i)
    put(fd, fd, -1 / p.res_tau_v)
    put(fq, fq, -1 / p.res_tau_v)
    put(fd, vd[p.res_bus], 1 / p.res_tau_v)
    put(fq, vq[p.res_bus], 1 / p.res_tau_v)

    # bus voltages: (b/w0) dv/dt = sum(i_in) - g v - j b v
    kb = w0 / p.bus_b
    put(vd, vd, -kb * p.bus_g)
    put(vq, vq, -kb * p.bus_g)
    put(vd, vq, w0)
    put(vq, vd, -w0)
    # capacitance added for the voltage state (min_bus_shunt_b) with an ideal inductor of the
    # same susceptance in parallel: the bus draws j*b_added*v less, so the steady state at
    # omega_0 is the power flow's (docs/formulation.md)
    comp = np.flatnonzero(case.buses.cap_added)
    put(vd[comp], vq[comp], -(kb * case.buses.cap_added)[comp])
    put(vq[comp], vd[comp], (kb * case.buses.cap_added)[comp])
    put(vd[p.gen_bus], igd, kb[p.gen_bus])
    put(vq[p.gen_bus], igq, kb[p.gen_bus])
    put(vd[ln.f[on]], ild[on], -(kb[ln.f] / ln.tap * cs)[on])
    put(vq[ln.f[on]], ilq[on], -(kb[ln.f] / ln.tap * cs)[on])
    put(vd[ln.f[ps]], ilq[ps], (kb[ln.f] / ln.tap * sn)[ps])
    put(vq[ln.f[ps]], ild[ps], -(kb[ln.f] / ln.tap * sn)[ps])
    put(vd[ln.t[on]], ild[on], kb[ln.t][on])
    put(vq[ln.t[on]], ilq[on], kb[ln.t][on])
    put(vd[p.load_bus], lrd, -kb[p.load_bus])
    put(vq[p.load_bus], lrq, -kb[p.load_bus])
    put(vd[p.res_bus], rd, kb[p.res_bus])
    put(vq[p.res_bus], rq, kb[p.res_bus])

    A = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(lay.n, lay.n)).tocsr()
    A.sum_duplicates()
    return replace(p, A=A, A_load_v=A_lv, c=c)


def electrical_power(p: Plant, x: np.ndarray) -> np.ndarray:
    """P_e of each generator: Re(E e^{j delta} conj(i_g)), pu (shape (n_gen,) or (n_gen, k))."""
    lay = p.lay
    if p.exc is not None:
        E = emf_magnitude(p, x)
    else:
        E = p.E if x.ndim == 1 else p.E[:, None]
    dl = x[lay.delta]
    return E * (np.cos(dl) * x[lay.ig_d] + np.sin(dl) * x[lay.ig_q])


def rhs(p: Plant, x: np.ndarray, u: np.ndarray, load_scale: np.ndarray,
        res_scale: np.ndarray) -> np.ndarray:
    """dx/dt of the plant for state(s) x with inputs held.

    u: governor input u_AGC per generator (pu speed, eq. 1), shape (n_gen,).
    load_scale: factor on every load's admittance (1 = operating point), (n_load,) or (n_load, k).
    res_scale: factor on every renewable's active power, (n_res,) or (n_res, k).
    """
    lay = p.lay
    k = p.rhs_constants(x.ndim == 2)
    dx = p.linear @ x
    dx += k.c
    du = u / p.T_g
    dx[lay.valve] += du[:, None] if x.ndim == 2 else du
    add_nonlinear(p.gov, lay, x, u, dx)  # deadband, hydro terms, valve and P_m limits
    # loads: voltage coupling times the load factor (eq. 2 with L, R scaled by 1/factor),
    # on the d and q rows at once (adjacent blocks)
    ls = _like_states(load_scale, x)
    dx[k.iload] += np.concatenate([ls, ls]) * (p.load_rows_coupling @ x)
    # generator EMF and electrical power (the nonlinearity P_e = f_1 of eq. 1)
    dl = x[lay.delta]
    cs, sn = np.cos(dl), np.sin(dl)
    if p.exc is None:
        pe = k.E * (cs * x[lay.ig_d] + sn * x[lay.ig_q])
        dx[lay.omega] -= pe * k.inv_M
        dx[k.ig] += k.kx_E2 * np.concatenate([cs, sn])
    else:  # |E| from the exciters' states
        E = emf_magnitude(p, x)
        pe = E * (cs * x[lay.ig_d] + sn * x[lay.ig_q])
        dx[lay.omega] -= pe * k.inv_M
        kx_E = (p.omega0 / p.x_d)[:, None] * E if x.ndim == 2 else p.omega0 / p.x_d * E
        dx[k.ig] += np.concatenate([kx_E * cs, kx_E * sn])
        exciter.add_rhs(p, x, dx)
    if p.zload is not None:
        loads.add_rhs(p, x, dx, load_scale)
    # renewable current reference conj(S)/conj(v_f)
    if lay.n_res and p.inverter.active:  # with current limits or frequency-watt
        inverter.add_rhs(p, x, dx, res_scale)
    elif lay.n_res:
        P = k.res_p * _like_states(res_scale, x)
        vfd, vfq = x[lay.vf_d], x[lay.vf_q]
        gain = k.inv_tau_i / (vfd * vfd + vfq * vfq)
        dx[lay.ires_d] += (P * vfd + k.res_q * vfq) * gain
        dx[lay.ires_q] += (P * vfq - k.res_q * vfd) * gain
    return dx


def _like_states(factor: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A per-element factor shaped to multiply the state(s) x: one column per stage when x
    stacks states and the factor is the same for all of them."""
    f = np.asarray(factor, float)
    return f[:, None] if x.ndim == 2 and f.ndim == 1 else f


@dataclass(frozen=True)
class RhsConstants:
    """Per-plant factors of ``rhs``, as vectors (one state) or columns (stage matrices)."""

    c: np.ndarray
    E: np.ndarray
    inv_M: np.ndarray  # 1 / M
    kx_E2: np.ndarray  # (omega_0 / x_d) * E, for the d then the q rows of i_G
    res_p: np.ndarray
    res_q: np.ndarray
    inv_tau_i: np.ndarray  # 1 / tau_i of each renewable
    ig: slice  # the i_G rows, d then q
    iload: slice  # the load-current rows, d then q

    @classmethod
    def of(cls, p: Plant, columns: bool) -> RhsConstants:
        def shape(a: np.ndarray) -> np.ndarray:
            return a[:, None] if columns else a

        lay = p.lay
        kx_E = p.omega0 / p.x_d * p.E
        return cls(shape(p.c), shape(p.E), shape(1 / p.M), shape(np.concatenate([kx_E, kx_E])),
                   shape(p.res_p), shape(p.res_q), shape(1 / p.res_tau_i),
                   slice(lay.ig_d.start, lay.ig_q.stop),
                   slice(lay.iload_d.start, lay.iload_q.stop))


def _element_jacobians(p: Plant, x: np.ndarray, load_scale: np.ndarray,
                       res_scale: np.ndarray) -> list[tuple[list, list, list]]:
    """(rows, cols, values) of the exciters, ZIP loads and limited/frequency-watt RES."""
    out = []
    if p.exc is not None:
        out += [exciter.jacobian_entries(p, x), exciter.emf_jacobian_entries(p, x)]
    if p.zload is not None:
        out.append(loads.jacobian_entries(p, x, load_scale))
    if p.lay.n_res and p.inverter.active:
        out.append(inverter.jacobian_entries(p, x, res_scale))
    return out


def jacobian(p: Plant, x: np.ndarray, load_scale: np.ndarray,
             res_scale: np.ndarray, u: np.ndarray | None = None) -> sp.csr_matrix:
    """Analytic sparse Jacobian d(rhs)/dx at a single state x (n,), governor inputs u
    (zero if not given; they decide which governor limits hold)."""
    rows, cols, vals = _nonlinear_entries(p, x, load_scale, res_scale)
    J_nl = sp.coo_matrix((vals, (rows, cols)), shape=(p.n, p.n))
    J = (p.A + sp.diags(_load_row_scale(p, load_scale)) @ p.A_load_v + J_nl).tocsr()
    return adjust_jacobian(p.gov, p.lay, x, np.zeros(p.lay.n_gen) if u is None else u, J)


def dense_jacobian(p: Plant, x: np.ndarray, load_scale: np.ndarray,
                   res_scale: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
    """``jacobian`` of a small plant (``p.dense``) as a dense array, entry for entry the
    same numbers as ``jacobian(...).toarray()`` (tests/test_plant.py), without scipy.sparse's
    per-call cost: a stepper's refresh of its dense factors at a limiter's kink."""
    rows, cols, vals = _nonlinear_entries(p, x, load_scale, res_scale)
    J = p.linear + _load_row_scale(p, load_scale)[:, None] * p.load_coupling_dense
    J += _summed_entries(rows, cols, vals, p.n)
    return adjust_jacobian(p.gov, p.lay, x, np.zeros(p.lay.n_gen) if u is None else u, J)


def _summed_entries(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, n: int
                   ) -> np.ndarray:
    """The (n, n) array of (row, col, value) entries, repeated entries summed (as a COO
    matrix's conversion sums them)."""
    out = np.zeros((n, n))
    np.add.at(out, (rows, cols), vals)
    return out


def _load_row_scale(p: Plant, load_scale: np.ndarray) -> np.ndarray:
    """Each state row's factor on A_load_v: the load factor on the load-current rows."""
    ls = np.asarray(load_scale, float)
    row_scale = np.zeros(p.n)
    row_scale[p.lay.iload_d] = ls
    row_scale[p.lay.iload_q] = ls
    return row_scale


def _nonlinear_entries(p: Plant, x: np.ndarray, load_scale: np.ndarray, res_scale: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of the Jacobian's state-dependent entries at x (n,): the
    generators' EMF and P_e, the exciters, ZIP loads and renewables (repeats to be summed)."""
    lay = p.lay
    R = lay.rows
    rows, cols, vals = [], [], []
    dl = x[lay.delta]
    cs, sn = np.cos(dl), np.sin(dl)
    igd, igq = x[lay.ig_d], x[lay.ig_q]
    d, om = R("delta"), R("omega")
    rows += [om, om, om, R("ig_d"), R("ig_q")]
    cols += [d, R("ig_d"), R("ig_q"), d, d]
    kx = p.omega0 / p.x_d
    E = p.E if p.exc is None else emf_magnitude(p, x)
    vals += [-E * (-sn * igd + cs * igq) / p.M, -E * cs / p.M, -E * sn / p.M,
             -kx * E * sn, kx * E * cs]
    for r_, c_, v_ in _element_jacobians(p, x, load_scale, res_scale):
        rows += r_
        cols += c_
        vals += v_
    if lay.n_res and not p.inverter.active:
        P = p.res_p * np.asarray(res_scale, float)
        Q = p.res_q
        vfd, vfq = x[lay.vf_d], x[lay.vf_q]
        m2 = vfd**2 + vfq**2
        ird = (P * vfd + Q * vfq) / m2
        irq = (P * vfq - Q * vfd) / m2
        ti = p.res_tau_i
        rd, rq, fd, fq = R("ires_d"), R("ires_q"), R("vf_d"), R("vf_q")
        rows += [rd, rd, rq, rq]
        cols += [fd, fq, fd, fq]
        vals += [(P / m2 - 2 * vfd * ird / m2) / ti, (Q / m2 - 2 * vfq * ird / m2) / ti,
                 (-Q / m2 - 2 * vfd * irq / m2) / ti, (P / m2 - 2 * vfq * irq / m2) / ti]
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
