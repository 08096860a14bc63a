"""Delay margins of the closed loop as the sampled-data system it is.

The linearised plant is discretised over the base tick T with the commands held (zero-order
hold): in the modal coordinates of its Jacobian, zeta' = exp(lambda T) zeta + gamma u. Modes
faster than ``FAST_MODE_RAD_S`` (the network's) keep only their steady-state gain, seen one
tick later (their transient is over within a tick or two and the governor input hardly
excites them); modes the controllers' measurements do not see, or that neither their
commands nor the loads move (the absolute rotor angle), are left out.

The controllers are their exact discrete laws, linear about the operating point (limits and
the AGC's deadband are inactive for small signals): the component law's washout, z_c summed
per area (only the sums feed back), the area's tie integral, z_r and its LQR, the system's
z_s and its LQR, the AGC's ACE filter and integrator, each at its own period, in the order of
eagc/simulate.py (measurements, generators, areas, coordinator, plant). Commands of the areas
and the coordinator reach their receivers one tick after they are computed.

A link with a delay of D base ticks is what the lock-step runtime makes of it: a receiver
reading at tick j uses what the sender last transferred at or before tick j - max(D, latency)
(wire.impair: a message sent at tick s is usable from tick s + D). Each link is a shift
register of the transfers that some read will use. The loop is periodic over the least
common multiple L of the periods; its monodromy matrix (the map over L ticks) is stable iff
every eigenvalue lies inside the unit circle; an eigenvalue mu stands for the continuous
rate log(mu) / (L T).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as la
import scipy.sparse.linalg as sla

from agents.lqr import integrator_lqr_gain
from eagc.controllers import CONTROL_MODES, build_controllers
from eagc.modefit import frequency_hz, growth_rate
from plant_sim.measure import area_measurements, generator_measurements
from plant_sim.model import build_plant, jacobian, rhs
from plant_sim.phasor import algebraic_states, is_phasor
from plant_sim.timescales import TimescaleError, slow_subsystem
from topology.case import Case
from topology.load import with_control_mode
from topology.periods import periods_of

FAST_MODE_RAD_S = 300.0  # plant modes with |lambda| above this keep only their d.c. gain
HIDDEN_MODE_REL = 1e-7  # a mode whose (input * output) coupling is below this share is left out
STABLE_RADIUS = 1.0 + 1e-9  # spectral radius of the monodromy above this: unstable
# E-AGC's area uses z_c (summed) plus its tie integral only as their sum z_r: moving one up
# and the other down changes nothing, an eigenvalue exactly 1 per area that is no mode
SPLIT_TOL = 1e-8
DENSE_PLANT_MAX = 3000  # plants with more states (the network's counted): never dense
# monodromy states up to this: every eigenvalue (LAPACK, in real coordinates; ACTIVSg2000
# under E-AGC, 3 103 states: 31 s, 0.6 GB), else ARPACK's largest few. ARPACK is no help
# below it: identical units put hundreds of eigenvalues within 1e-5 of each other (ACTIVSg500:
# 104 at |mu| = 0.9163, the radius among them), and its wanted set cuts through them
# (ACTIVSg2000: 85 s for 4, over 10 min once E-AGC's deflated split no longer takes two)
DENSE_MAX = 8000
ARPACK_TOL = 1e-9  # relative accuracy of those (the stability test is at STABLE_RADIUS)

# the messages that cross between layers (wire.impair.COMMUNICATION_KEYS) and what they carry
LINKS = ("zc", "cmd", "tie", "zr", "us")
LINK_CLASSES: dict[str, tuple[str, ...]] = {
    "all": LINKS,  # what --delay of eagc simulate / sweep delays
    "gen_area": ("zc", "cmd"),  # generator <-> area agent
    "area_coordinator": ("zr", "us"),  # area agent <-> coordinator
    "measurement": ("tie",),  # an area's tie-line export and frequency measurement
    "setpoint": ("cmd",),  # the commands (AGC set points) an area sends its units
}
LINK_KEYS = {"zc": "*/zc", "cmd": "*/cmd/*", "tie": "*/tie", "zr": "*/zr", "us": "*/us/*"}


def area_loop_rates(case: Case) -> np.ndarray:
    """Each area's sum(K_r), 1/s: the rate its LQR (eq. 12) closes dz_r/dt = -sum(K_r) z_r at,
    sqrt(Q_r sum(1/R_i)). The delay an E-AGC loop holds falls as the fastest of them rises
    (docs/results.md)."""
    return np.array([integrator_lqr_gain(case.areas.Q_area[a], case.gens.R[case.area_gens(a)]
                                         ).sum() for a in range(case.n_areas)], float)


def class_keys(link_class: str) -> list[str]:
    """The key patterns of a link class (for an impairment rule that delays just those)."""
    return [LINK_KEYS[k] for k in LINK_CLASSES[link_class]]


@dataclass(frozen=True)
class DiscretePlant:
    """The linearised plant over one base tick, in modal coordinates (kept modes)."""

    lam: np.ndarray  # continuous eigenvalues of the kept modes, 1/s
    mu: np.ndarray  # exp(lam T)
    gamma: np.ndarray  # (m, n_gen) input over one tick with u held
    gamma_d: np.ndarray  # (m, n_load) load-scale input over one tick
    C: np.ndarray  # (n_y, m): y = [p_e - P_ref (gens), tie export dev., freq dev. (areas)]
    # (n_y, n_gen) d.c. gain of the fast modes (and, phasor network, the direct feedthrough of
    # the eliminated network), applied to u of the last tick
    D_fast: np.ndarray
    D_fast_d: np.ndarray  # (n_y, n_load)
    n_fast: int
    n_hidden: int
    mode_names: tuple[str, ...] = ()  # each kept mode by the plant state most in it


def discrete_plant(case: Case, tick: float, sparse: bool | None = None,
                   progress: Callable[[str], None] | None = None) -> DiscretePlant:
    """Linearise the plant at its initial equilibrium and discretise it over ``tick`` (ZOH).

    The network's states are separated exactly (``plant_sim.timescales``): eliminated
    under the phasor network; under the dynamic one, for plants of more than
    ``DENSE_PLANT_MAX`` states, network included (or ``sparse``), decoupled into their own
    fast subsystem, kept by its d.c. gain. Only the machines' slow subsystem is analysed
    densely; a smaller dynamic plant's whole Jacobian is."""
    plant, x0 = build_plant(case)
    ng, nl = case.gens.n, case.loads.n
    ones_l, ones_r = np.ones(nl), np.ones(case.res.n)
    Js = jacobian(plant, x0, ones_l, ones_r)
    n = plant.n
    # inputs and outputs by central differences (the model's own functions, whatever states
    # it has)
    h = 1e-6
    u0 = np.zeros(ng)
    B = np.column_stack([(rhs(plant, x0, u0 + h * e, ones_l, ones_r)
                          - rhs(plant, x0, u0 - h * e, ones_l, ones_r)) / (2 * h)
                         for e in np.eye(ng)])
    Bd = np.column_stack([(rhs(plant, x0, u0, ones_l + h * e, ones_r)
                           - rhs(plant, x0, u0, ones_l - h * e, ones_r)) / (2 * h)
                          for e in np.eye(nl)]) if nl else np.zeros((n, 0))

    def outputs(x: np.ndarray) -> np.ndarray:
        am = area_measurements(plant, x)
        return np.concatenate([generator_measurements(plant, x).p_e, am.tie_export, am.freq])

    C = np.zeros((ng + 2 * case.n_areas, n))
    for k in range(n):
        hk = 1e-6 * max(1.0, abs(x0[k]))
        xp, xm = x0.copy(), x0.copy()
        xp[k] += hk
        xm[k] -= hk
        C[:, k] = (outputs(xp) - outputs(xm)) / (2 * hk)
    states = plant.lay.state_names(case)
    network = algebraic_states(plant.lay)
    if sparse is None:
        sparse = n > DENSE_PLANT_MAX
    feed = np.zeros((C.shape[0], ng + nl))  # direct feedthrough of the inputs
    # the phasor network's states are algebraic: eliminated (Schur complement), any size
    if sparse or is_phasor(case):
        sub = slow_subsystem(Js, np.hstack([B, Bd]), C, network, is_phasor(case), progress)
        if sub.fast_floor < FAST_MODE_RAD_S:
            raise TimescaleError(f"the network's slowest mode ({sub.fast_floor:.0f} rad/s) is "
                                 f"slower than {FAST_MODE_RAD_S:g} rad/s: it cannot be kept by "
                                 "its d.c. gain")
        J, C, feed = sub.A, sub.C, sub.D
        B, Bd = sub.B[:, :ng], sub.B[:, ng:]
        states = [states[k] for k in sub.slow]
    else:
        J = Js.toarray()
    lam, V = la.eig(J)
    W = la.inv(V)  # rows: left eigenvectors with W V = I
    b, bd, c = W @ B, W @ Bd, C @ V
    # a mode counts when the measurements see it and the commands or the loads move it
    seen = np.linalg.norm(c, axis=0)
    moved_u, moved_d = seen * np.linalg.norm(b, axis=1), seen * np.linalg.norm(bd, axis=1)
    hidden = ((moved_u < HIDDEN_MODE_REL * moved_u.max())
              & (moved_d < HIDDEN_MODE_REL * max(moved_d.max(initial=0.0), 1e-300)))
    fast = (np.abs(lam) > FAST_MODE_RAD_S) & ~hidden
    keep = ~fast & ~hidden
    lam_k = lam[keep]
    mu = np.exp(lam_k * tick)
    phi1 = np.where(np.abs(lam_k) > 1e-12, (mu - 1) / np.where(lam_k == 0, 1, lam_k), tick)
    dc = -c[:, fast] / lam[fast]  # d.c. gain of each fast mode
    part = np.abs(V * W.T)  # participation of state i in mode j
    names = tuple(f"{states[int(np.argmax(part[:, j]))]} mode "
                  f"{abs(lam[j].imag) / (2 * np.pi):.2f} Hz {lam[j].real:+.2f}/s"
                  for j in np.flatnonzero(keep))
    return DiscretePlant(lam_k, mu, phi1[:, None] * b[keep], phi1[:, None] * bd[keep],
                         c[:, keep], (dc @ b[fast]).real + feed[:, :ng],
                         (dc @ bd[fast]).real + feed[:, ng:],
                         int(fast.sum()), int(hidden.sum()), names)


@dataclass
class _Link:
    """A delayed link: pushes (transfers a read will use) and the register slot each read takes."""

    dim: int
    push: set[int]  # ticks mod L
    slot: dict[int, int]  # read tick mod L -> register slot (0: newest)
    size: int


def _link(L: int, delay: int, latency: int, pub, read, dim: int) -> _Link:
    """Register of a link whose sender transfers at ticks ``pub`` and receiver reads at ``read``.

    A read at j uses the transfer at p(j) = the last pub tick <= j - max(delay, latency);
    only those transfers are pushed; the slot is the number of pushes after p(j) that happened
    before the read (a push at j itself comes first only for latency 0)."""
    d_eff = max(delay, latency)
    base = L * (2 + d_eff // L)  # far from 0: the pattern is periodic
    need: dict[int, int] = {}
    for j in range(base, base + L):
        if read(j):
            p = j - d_eff
            while not pub(p):
                p -= 1
            need[j] = p
    push = {p % L for p in need.values()}
    slot = {}
    for j, p in need.items():
        last = j if latency == 0 else j - 1
        slot[j % L] = sum(1 for t in range(p + 1, last + 1) if t % L in push)
    return _Link(dim, push, slot, 1 + max(slot.values(), default=0))


@dataclass
class SampledLoop:
    """The closed loop's per-tick linear map (periodic over ``L`` ticks) and its state layout."""

    case: Case
    control: str
    tick: float
    L: int
    plant: DiscretePlant
    delays: dict[str, int]
    links: dict[str, _Link]
    index: dict[str, slice] = field(default_factory=dict)
    n: int = 0

    def names(self) -> list[str]:
        out = [""] * self.n
        for name, sl in self.index.items():
            for k in range(sl.start, sl.stop):
                j = k - sl.start
                out[k] = self.plant.mode_names[j] if name == "plant" else f"{name}[{j}]"
        return out


def sampled_loop(case: Case, control: str, delays: dict[str, int] | None = None,
                 plant: DiscretePlant | None = None) -> SampledLoop:
    """The closed loop of ``case`` under ``control`` with ``delays`` (base ticks) per link."""
    mode = CONTROL_MODES[control]
    case = with_control_mode(case, control)
    per = periods_of(case)
    # the lifted period: the periods the control runs (areas transfer at their period)
    L = {"eagc": math.lcm(per.area, per.system), "agc": math.lcm(per.area, per.agc)}.get(
        mode.base, per.area)
    plant = plant or discrete_plant(case, per.tick)
    delays = {k: int(delays.get(k, 0)) if delays else 0 for k in LINKS}
    na = case.n_areas
    area_t = per.is_area_tick
    links: dict[str, _Link] = {}
    if mode.base == "eagc":
        links["zc"] = _link(L, delays["zc"], 0, area_t, area_t, na)
        links["tie"] = _link(L, delays["tie"], 0, area_t, area_t, na)
        # an area's command to its units is -K_i z_r + share_i v_s: the pair per area
        links["cmd"] = _link(L, delays["cmd"], 1, area_t, lambda j: True, 2 * na)
        links["zr"] = _link(L, delays["zr"], 0, per.is_system_tick, per.is_system_tick, na)
        links["us"] = _link(L, delays["us"], 1, per.is_system_tick, area_t, na)
    elif mode.base == "agc":
        links["tie"] = _link(L, delays["tie"], 0, area_t, per.is_agc_tick, 2 * na)
        links["cmd"] = _link(L, delays["cmd"], 1, per.is_agc_tick, lambda j: True, na)
    loop = SampledLoop(case, control, per.tick, L, plant, delays, links)
    ng = case.gens.n
    sizes = [("plant", len(plant.mu)), ("u_last", ng)]
    if mode.local:
        sizes.append(("washout", ng))
    if mode.base == "eagc":
        sizes += [("v_applied", ng), ("z_c_sum", na), ("tie_integral", na), ("z_r", na),
                  ("v_s", na)]
    if mode.base == "agc":
        sizes += [("ace_filter", na), ("ace_integral", na), ("agc_out", na)]
    sizes += [(f"link_{k}", lk.size * lk.dim) for k, lk in links.items()]
    pos = 0
    for name, size in sizes:
        loop.index[name] = slice(pos, pos + size)
        pos += size
    loop.n = pos
    return loop


@dataclass(frozen=True)
class _PlantMap:
    """The discrete plant as _Tick applies it: in its complex modal coordinates, or in real
    ones (``partner`` set: a conjugate pair's two coordinates become the real and imaginary
    parts of the first, the same loop matrix in a real basis at a quarter of the cost)."""

    C: np.ndarray
    D_fast: np.ndarray
    D_fast_d: np.ndarray
    gamma: np.ndarray
    gamma_d: np.ndarray
    mu: np.ndarray
    turn: np.ndarray | None = None  # a pair's rotation: zeta' += turn * zeta[partner]
    partner: np.ndarray | None = None
    pairs: tuple[np.ndarray, np.ndarray] | None = None  # (first, second) of each pair

    def advance(self, zeta: np.ndarray, u: np.ndarray, d: np.ndarray | None) -> np.ndarray:
        nz = self.mu[:, None] * zeta + self.gamma @ u
        if self.partner is not None:
            nz += self.turn[:, None] * zeta[self.partner]
        if d is not None:
            nz += (self.gamma_d @ d)[:, None]
        return nz

    def to_modal(self, V: np.ndarray, rows: slice) -> np.ndarray:
        """Vectors (columns) of the loop in this map's basis, in the complex modal one."""
        if self.pairs is None:
            return V
        V = np.array(V, complex)
        a, b = rows.start + self.pairs[0], rows.start + self.pairs[1]
        re, im = V[a].copy(), V[b].copy()
        V[a], V[b] = re + 1j * im, re - 1j * im
        return V


def _complex_map(lp: DiscretePlant) -> _PlantMap:
    return _PlantMap(lp.C, lp.D_fast, lp.D_fast_d, lp.gamma, lp.gamma_d, lp.mu)


def _real_map(lp: DiscretePlant) -> _PlantMap:
    """The plant in real coordinates: zeta_j = a + i b for a pair (j, k = its conjugate),
    a at j and b at k; real modes as they are."""
    lam = lp.lam
    first = np.flatnonzero(lam.imag > 0)
    second = np.array([int(np.argmin(np.abs(lam - np.conj(lam[j])) + (lam.imag >= 0) * 1e300))
                       for j in first], int)
    if len(set(second.tolist())) != len(second) or (np.sum(lam.imag != 0) != 2 * len(first)):
        raise ValueError("the kept plant modes are not in conjugate pairs")
    m = len(lam)
    mu = lp.mu.real.copy()
    turn = np.zeros(m)
    partner = np.arange(m)
    partner[first], partner[second] = second, first
    turn[first], turn[second] = -lp.mu[first].imag, lp.mu[first].imag
    C = lp.C.real.copy()
    C[:, first], C[:, second] = 2 * lp.C[:, first].real, -2 * lp.C[:, first].imag
    g, gd = lp.gamma.real.copy(), lp.gamma_d.real.copy()
    g[second], gd[second] = lp.gamma[first].imag, lp.gamma_d[first].imag
    return _PlantMap(np.ascontiguousarray(C), lp.D_fast, lp.D_fast_d, g, gd, mu, turn, partner,
                     (first, second))


class _Tick:
    """Applies the loop's per-tick map to columns of states (the identity gives its matrix)."""

    def __init__(self, loop: SampledLoop, real: bool = False):
        self.loop = loop
        self.plant = _real_map(loop.plant) if real else _complex_map(loop.plant)
        case = loop.case
        ctl = build_controllers(case, *build_plant(case))
        self.ctl = ctl
        self.mode = CONTROL_MODES[loop.control]
        g = case.gens
        self.ng, self.na = g.n, case.n_areas
        self.gain_u = (g.r / g.K_t)[:, None]
        self.G = np.eye(self.na)[g.area]  # (gen, area) incidence
        comp = ctl.component
        self.kappa = float(comp.gain)
        self.alpha_w = 1.0 - math.exp(-comp.period / comp.washout)
        self.k_area = np.zeros(self.ng)
        self.share = np.zeros(self.ng)
        for a, prm in enumerate(ctl.area):
            self.k_area[ctl.area_gens[a]] = prm.gain
            self.share[ctl.area_gens[a]] = prm.share
        self.k_sys = np.asarray(ctl.system.gain, float)
        self.T_r = ctl.area[0].period if ctl.area else 0.0
        agc = ctl.agc
        self.bias = np.array([p.bias for p in agc])
        self.kp = np.array([p.kp for p in agc])
        self.ki = np.array([p.ki for p in agc])
        self.T_agc = agc[0].period if agc else 0.0
        self.alpha_f = np.array([1 - math.exp(-p.period / p.filter_s) if p.filter_s > 0 else 1.0
                                 for p in agc])
        self.part = np.zeros(self.ng)
        for a, p in enumerate(agc):
            self.part[ctl.area_gens[a]] = p.participation
        self.per = ctl.periods

    def _push(self, X: np.ndarray, out: np.ndarray, name: str, t: int, value: np.ndarray) -> None:
        lk = self.loop.links[name]
        if t % self.loop.L not in lk.push:
            return
        sl = self.loop.index[f"link_{name}"]
        reg = X[sl].reshape(lk.size, lk.dim, -1)
        new = np.empty_like(reg)
        new[1:] = reg[:-1]
        new[0] = value
        out[sl] = new.reshape(lk.size * lk.dim, -1)
        X[sl] = out[sl]  # later reads of this tick see the push

    def _read(self, X: np.ndarray, name: str, t: int) -> np.ndarray:
        lk = self.loop.links[name]
        sl = self.loop.index[f"link_{name}"]
        s = lk.slot[t % self.loop.L]
        return X[sl][s * lk.dim:(s + 1) * lk.dim]

    def __call__(self, X: np.ndarray, t: int, d: np.ndarray | None = None,
                 d_last: np.ndarray | None = None) -> np.ndarray:
        """States at tick t+1 from those at t (columns); ``d`` an optional load-scale deviation
        over [t, t+1], ``d_last`` the one over the tick before (what the fast modes show)."""
        lp, ix, per = self.plant, self.loop.index, self.per
        X = X.copy()
        out = X.copy()
        ng, na = self.ng, self.na
        y = lp.C @ X[ix["plant"]] + lp.D_fast @ X[ix["u_last"]]
        if d_last is not None:
            y = y + (lp.D_fast_d @ d_last)[:, None]
        dp, tie, fr = y[:ng], y[ng:ng + na], y[ng + na:]
        eagc, agc = self.mode.base == "eagc", self.mode.base == "agc"
        if eagc:
            self._push(X, out, "tie", t, tie)
        elif agc:
            self._push(X, out, "tie", t, np.vstack([tie, fr]))
        # generators (eq. 10 through the washout; eq. 7)
        v_up = np.zeros_like(dp)
        if eagc:
            pair = self._read(X, "cmd", t)
            v_up = (-self.k_area[:, None] * (self.G @ pair[:na])
                    + self.share[:, None] * (self.G @ pair[na:]))
        elif agc:
            v_up = self.part[:, None] * (self.G @ self._read(X, "cmd", t))
        v = v_up
        if self.mode.local:
            hp = dp - X[ix["washout"]]
            v = v + self.kappa * hp
            out[ix["washout"]] = X[ix["washout"]] + self.alpha_w * hp
        u = self.gain_u * v
        if eagc:
            zcs = X[ix["z_c_sum"]] + per.tick * (self.G.T @ (X[ix["v_applied"]] - dp))
            out[ix["v_applied"]] = v
            out[ix["z_c_sum"]] = zcs
            self._push(X, out, "zc", t, zcs)
            if per.is_area_tick(t):  # areas (eqs. 8, 12)
                ti = X[ix["tie_integral"]] + self.T_r * self._read(X, "tie", t)
                zr = self._read(X, "zc", t) + ti
                out[ix["tie_integral"]], out[ix["z_r"]] = ti, zr
                self._push(X, out, "cmd", t, np.vstack([zr, self._read(X, "us", t)]))
                self._push(X, out, "zr", t, zr)
            if per.is_system_tick(t):  # coordinator (eqs. 9, 13)
                z_s = self._read(X, "zr", t).sum(axis=0, keepdims=True)
                vs = -self.k_sys[:, None] * z_s
                out[ix["v_s"]] = vs
                self._push(X, out, "us", t, vs)
        elif agc and per.is_agc_tick(t):
            seen = self._read(X, "tie", t)
            ace = seen[:na] + self.bias[:, None] * seen[na:]
            f = X[ix["ace_filter"]] + self.alpha_f[:, None] * (ace - X[ix["ace_filter"]])
            integ = X[ix["ace_integral"]] + self.T_agc * f
            o = -(self.kp[:, None] * f + self.ki[:, None] * integ)
            out[ix["ace_filter"]], out[ix["ace_integral"]], out[ix["agc_out"]] = f, integ, o
            self._push(X, out, "cmd", t, o)
        out[ix["plant"]] = lp.advance(X[ix["plant"]], u, d)
        out[ix["u_last"]] = u
        return out


def _period(step: _Tick, X: np.ndarray) -> np.ndarray:
    """Columns of states after one period of L ticks (from a tick 0)."""
    for t in range(step.loop.L):
        X = step(X, t)
    return X


def monodromy(loop: SampledLoop, real: bool = False) -> np.ndarray:
    """The map of the loop's states over one period of L ticks (starting at a tick 0), in
    the plant's complex modal coordinates (``real``: in ``_real_map``'s)."""
    return _period(_Tick(loop, real), np.eye(loop.n, dtype=float if real else complex))


def split_directions(loop: SampledLoop) -> tuple[np.ndarray, np.ndarray]:
    """E-AGC's z_c / tie-integral split, one exact eigenvector of the monodromy per area
    (eigenvalue 1): z_c of the area and every copy of it in the zc link up by one, its tie
    integral down by one; z_r, and so everything else, unchanged. Returns the vectors
    (n, areas) and the tie integrals' indices (where each is -1)."""
    na = loop.case.n_areas
    V = np.zeros((loop.n, na))
    zc, ti = loop.index["z_c_sum"], loop.index["tie_integral"]
    lk, reg = loop.links["zc"], loop.index["link_zc"]
    for a in range(na):
        V[zc.start + a, a] = 1.0
        V[ti.start + a, a] = -1.0
        V[reg.start + a:reg.stop:lk.dim, a] = 1.0
    return V, np.arange(ti.start, ti.start + na)


@dataclass(frozen=True)
class LoopModes:
    """Eigenvalues of the monodromy and their continuous equivalents."""

    mu: np.ndarray  # sorted by |mu|, largest first
    period_s: float  # L T
    names: list[str]
    vectors: np.ndarray | None = None
    n_split: int = 0  # eigenvalues 1 of the z_c / tie-integral split left out (SPLIT_TOL)
    weights: np.ndarray | None = None  # per state: what one unit of it shows in the outputs

    @property
    def radius(self) -> float:
        return float(np.abs(self.mu[0])) if len(self.mu) else 0.0

    @property
    def rate(self) -> np.ndarray:
        """Equivalent continuous real part log|mu| / (L T), 1/s (envelope growth rate)."""
        return growth_rate(self.mu, self.period_s)

    @property
    def freq_hz(self) -> np.ndarray:
        """Equivalent frequency |arg mu| / (2 pi L T), Hz: aliased to below 1/(2 L T)."""
        return frequency_hz(self.mu, self.period_s)

    @property
    def damping(self) -> np.ndarray:
        s = self.rate + 1j * 2 * np.pi * self.freq_hz
        return np.where(np.abs(s) > 0, -s.real / np.maximum(np.abs(s), 1e-300), 1.0)

    def top_states(self, k: int, n: int = 3) -> list[tuple[str, float]]:
        if self.vectors is None:
            return []
        v = np.abs(self.vectors[:, k])
        if self.weights is not None:  # a plant mode by how much of it the outputs show
            v = v * self.weights
        v = v / max(v.sum(), 1e-300)
        order = np.argsort(-v)[:n]
        return [(self.names[i], float(v[i])) for i in order]


def loop_modes(loop: SampledLoop, vectors: bool = True, k: int = 8) -> LoopModes:
    """Eigenvalues of the loop's monodromy (all when small, else the ``k`` largest).

    The monodromy is taken in real coordinates (``_real_map``), its eigenvectors given back
    in the plant's modal ones. A large loop's k largest come from ARPACK with E-AGC's
    split deflated exactly (``split_directions``: P M with P the projector along them),
    so that no wanted eigenvalue is one of its n_areas eigenvalues 1."""
    period = loop.L * loop.tick
    step = _Tick(loop, real=True)
    eagc = CONTROL_MODES[loop.control].base == "eagc"
    if loop.n <= DENSE_MAX:
        M = _period(step, np.eye(loop.n))
        if vectors:
            w, V = la.eig(M)
        else:
            w, V = la.eigvals(M), None
        split = np.zeros(len(w), bool)
        if eagc:
            near = np.flatnonzero(np.abs(w - 1) < SPLIT_TOL)
            split[near[:loop.case.n_areas]] = True
        n_split = int(split.sum())
        w = w[~split]
        V = None if V is None else V[:, ~split]
    else:
        S, ties = split_directions(loop) if eagc else (np.zeros((loop.n, 0)), np.zeros(0, int))

        def apply(x: np.ndarray) -> np.ndarray:
            X = _period(step, np.asarray(x, float).reshape(loop.n, -1))
            X = X + S @ X[ties]  # P M x: the split's eigenvalues 1 become 0
            return X.reshape(x.shape)

        op = sla.LinearOperator((loop.n, loop.n), matvec=apply, dtype=float)
        w, V = sla.eigs(op, k=min(k, loop.n - 2), which="LM", tol=ARPACK_TOL)
        if vectors and S.shape[1]:
            # P M x = mu x: M x = mu x + S beta, and x + S beta / (mu - 1) is M's eigenvector
            beta = w * V[ties] - _period(step, V)[ties]
            V = V + S @ (beta / (w - 1.0))
        V = V if vectors else None
        n_split = S.shape[1]
    if V is not None:
        V = step.plant.to_modal(V, loop.index["plant"])
    order = np.argsort(-np.abs(w))
    weights = np.ones(loop.n)
    weights[loop.index["plant"]] = np.linalg.norm(loop.plant.C, axis=0)
    return LoopModes(w[order], period, loop.names(), None if V is None else V[:, order],
                     n_split, weights)


def spectral_radius(case: Case, control: str, delays: dict[str, int],
                    plant: DiscretePlant | None = None) -> float:
    return loop_modes(sampled_loop(case, control, delays, plant), vectors=False).radius


@dataclass(frozen=True)
class Margin:
    """Delay margin of one link class: the largest stable and first unstable delay (ticks)."""

    link_class: str
    stable_ticks: int  # largest delay (ticks) found stable
    onset_ticks: int | None  # smallest delay found unstable (None: stable up to the search cap)
    tick: float
    onset_modes: LoopModes | None = None
    radii: dict[int, float] = field(default_factory=dict)  # delay tried (ticks) -> spectral radius

    @property
    def margin_s(self) -> float:
        return self.stable_ticks * self.tick

    @property
    def onset_s(self) -> float | None:
        return None if self.onset_ticks is None else self.onset_ticks * self.tick


def delay_margin(case: Case, control: str, link_class: str, max_s: float = 10.0,
                 base: dict[str, int] | None = None,
                 plant: DiscretePlant | None = None,
                 progress: Callable[[str], None] | None = None) -> Margin:
    """Smallest delay on ``link_class`` (whole ticks, the others at ``base``) that makes the
    loop unstable: doubling from one tick, then bisection. Stability need not be monotone
    in the delay; this finds the first crossing the doubling brackets. ``progress`` is
    told each delay tried and its verdict."""
    case = with_control_mode(case, control)
    per = periods_of(case)
    plant = plant or discrete_plant(case, per.tick)
    cap = max(1, round(max_s / per.tick))
    links = LINK_CLASSES[link_class]

    def delays(d: int) -> dict[str, int]:
        out = dict(base or {})
        out.update(dict.fromkeys(links, d))
        return out

    radii: dict[int, float] = {}

    def unstable(d: int) -> bool:
        radius = radii[d] = spectral_radius(case, control, delays(d), plant)
        if progress:
            progress(f"{link_class}: {d * per.tick * 1e3:g} ms, spectral radius {radius:.6f}")
        return radius > STABLE_RADIUS

    if unstable(0):
        return Margin(link_class, -1, 0, per.tick, radii=radii)
    lo, hi = 0, 1
    while not unstable(hi):
        lo = hi
        if hi >= cap:
            return Margin(link_class, cap, None, per.tick, radii=radii)
        hi = min(2 * hi, cap)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if unstable(mid):
            hi = mid
        else:
            lo = mid
    modes = loop_modes(sampled_loop(case, control, delays(hi), plant), k=6)
    return Margin(link_class, lo, hi, per.tick, modes, radii)


def linear_response(loop: SampledLoop, d: np.ndarray, step_tick: int, n_ticks: int
                    ) -> np.ndarray:
    """Outputs y (ticks x n_y: p_e dev., tie export dev., area freq. dev.) of the linear loop
    from rest, with the load-scale deviation ``d`` from tick ``step_tick`` on."""
    step = _Tick(loop)
    lp, ix = loop.plant, loop.index
    X = np.zeros((loop.n, 1), complex)
    ys = []
    zero = np.zeros_like(d)
    for t in range(n_ticks + 1):
        last = d if t > step_tick else zero  # the fast modes answer one tick later
        y = lp.C @ X[ix["plant"]] + lp.D_fast @ X[ix["u_last"]] + (lp.D_fast_d @ last)[:, None]
        ys.append(y[:, 0].real)
        # the input over [t, t+1] is the disturbance that holds from t on
        X = step(X, t, d if t >= step_tick else zero, last)
    return np.array(ys)


def mode_frequency(loop: SampledLoop, vector: np.ndarray) -> float:
    """The frequency (Hz) of a monodromy eigenvector, not aliased: the phase its area
    frequencies turn through over the L ticks, followed tick by tick (below 1/(2T))."""
    step = _Tick(loop)
    lp, ix = loop.plant, loop.index
    na, ng = loop.case.n_areas, loop.case.gens.n
    X = np.asarray(vector, complex).reshape(loop.n, 1)
    sig = []
    for t in range(loop.L + 1):
        y = lp.C @ X[ix["plant"]] + lp.D_fast @ X[ix["u_last"]]
        sig.append(y[ng + na:, 0])
        if t < loop.L:
            X = step(X, t)
    sig = np.array(sig)
    a = int(np.argmax(np.abs(sig).sum(axis=0)))
    phase = np.unwrap(np.angle(sig[:, a]))
    return float(abs(phase[-1] - phase[0]) / (2 * np.pi * loop.L * loop.tick))


def envelope_growth(t: np.ndarray, x: np.ndarray, t_from: float) -> float:
    """Growth rate (1/s) of a signal's oscillation envelope after ``t_from``: the slope of
    log |x - mean| at its local maxima, fitted by least squares (x: one signal per tick)."""
    sel = t >= t_from
    t, x = t[sel], x[sel] - np.mean(x[sel])
    a = np.abs(x)
    peak = np.flatnonzero((a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:])) + 1
    peak = peak[a[peak] > 0]
    if len(peak) < 3:
        return float("nan")
    return float(np.polyfit(t[peak], np.log(a[peak]), 1)[0])


def classes_for(control: str) -> list[str]:
    """The link classes a control uses (E-AGC: every layer; AGC: measurement and set points)."""
    base = CONTROL_MODES[control].base
    if base == "eagc":
        return ["all", "gen_area", "area_coordinator", "measurement"]
    if base == "agc":
        return ["all", "measurement", "setpoint"]
    return []
