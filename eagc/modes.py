"""Small-signal analysis of the closed loop: eigenvalues, frequency, damping, participation.

The plant is linearised with its analytic Jacobian. The sampled controllers are replaced
by their continuous-time equivalents (the limit of small periods, no saturation):
  the component law (modes that run it): the washout memory of every generator;
  agc:  one ACE integrator per area, and the ACE filter of each area that has one;
  eagc: z_r of every area. The split of z_r among its z_c never feeds back (only sums do),
        so it is not a mode; z_r is the minimal controller state.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from eagc.controllers import CONTROL_MODES, ControllerSet, build_controllers
from plant_sim.measure import area_measurements
from plant_sim.model import Plant, build_plant, electrical_power, jacobian
from plant_sim.phasor import algebraic_states, is_phasor, reduce
from plant_sim.turbine import input_matrix
from topology.case import Case
from topology.load import with_control_mode

ZERO_TOL = 1e-6  # |lambda| below this (1/s) counts as a zero eigenvalue
# |damping ratio| below this counts as undamped (round-off of a purely imaginary pair)
UNDAMPED_DAMPING = 1e-9
DENSE_STATES = 3000  # closed loops up to this size: every mode (LAPACK, about 15 s at 3 000)
BAND_SHIFT_HZ = 1.0  # above it: shift-invert Arnoldi at a shift every this many Hz...
BAND_SHIFT_OFFSET = 0.1  # 1/s: the shifts' real part
BAND_MODES_PER_SHIFT = 40  # ...each giving the modes nearest to it, at least this many,
BAND_MODES_MAX = 80  # and more, up to this many (ACTIVSg2000: 2 s at 80, 11 s at 160)
BAND_MAX_HZ = 100.0  # the widest band searched that way (Hz)
CLUSTER_TOL = 1e-6  # eigenvalues this near (relative) are one repeated eigenvalue


class BandError(ValueError):
    """A band that ``band_modes`` will not search (the text says why)."""


@dataclass(frozen=True)
class Modes:
    eigenvalues: np.ndarray
    participation: np.ndarray  # (n_states, n_modes), columns sum to 1
    state_names: list[str]
    complete: bool = True  # every mode (False: a large system's band, ``band_modes``)
    shifts: np.ndarray | None = None  # a large system's (band_modes): its shifts (1/s)
    reaches: np.ndarray | None = None  # and how far from each (1/s) every mode is found

    def within_reach(self, x: complex) -> bool:
        """Whether the analysis holds every mode at x (always, when it has every mode)."""
        if self.shifts is None or self.reaches is None:
            return True
        return bool(np.any(np.abs(self.shifts - x) <= self.reaches)
                    or np.any(np.abs(self.shifts - np.conj(x)) <= self.reaches))

    @property
    def freq_hz(self) -> np.ndarray:
        return np.abs(self.eigenvalues.imag) / (2 * np.pi)

    @property
    def damping(self) -> np.ndarray:
        mag = np.abs(self.eigenvalues)
        return np.where(mag > 0, -self.eigenvalues.real / np.where(mag > 0, mag, 1), 1.0)

    def zero_count(self, tol: float = ZERO_TOL) -> int:
        return int(np.sum(np.abs(self.eigenvalues) < tol))

    def top_states(self, k: int, n: int = 3) -> list[tuple[str, float]]:
        col = self.participation[:, k]
        order = np.argsort(-col)[:n]
        return [(self.state_names[i], float(col[i])) for i in order]


def _controller(case: Case, plant: Plant, ctl: ControllerSet, control: str
                ) -> tuple[int, list[str], Callable[[np.ndarray, np.ndarray], tuple]]:
    """(number of controller states, their names, f(x, c) -> (u, dc/dt)): the component law's
    washout memories when the mode runs it, then the secondary layer's states."""
    g = case.gens
    na = case.n_areas
    gain_u = g.r / g.K_t
    mode = CONTROL_MODES[control]
    comp = ctl.component
    n_local = g.n if mode.local else 0

    def secondary_agc(x: np.ndarray, c: np.ndarray, v_c: np.ndarray):
        # per area the integral of the ACE acted on, and per filtered area the ACE filter's
        # output (the control zones' deadband is left out: linearised at ACE = 0 it would
        # open the loop; docs/formulation.md)
        am = area_measurements(plant, x)
        v = np.zeros(g.n)
        dc = np.zeros(na + len(filtered))
        for a, prm in enumerate(ctl.agc):
            ace = (am.tie_export[a] - prm.tie_schedule) + prm.bias * (am.freq[a] - 1.0)
            ace_f = c[slot[a]] if a in slot else ace
            v[ctl.area_gens[a]] = prm.participation * -(prm.kp * ace_f + prm.ki * c[a])
            dc[a] = ace_f
            if a in slot:
                dc[slot[a]] = (ace - ace_f) / prm.filter_s
        return v, dc

    system_coordinated = ctl.area[0].coordination == "system"

    def secondary_eagc(x: np.ndarray, c: np.ndarray, v_c: np.ndarray):
        # "tie": z_r per area. "system": z_s and each area's washed-out z_r (z_r minus its
        # washout memory): the individual z_r enter only through these, so the difference
        # of two areas' z_r is a cancelled integrator, not a mode (docs/formulation.md)
        dpe = electrical_power(plant, x) - comp.p_ref
        if system_coordinated:
            z_s, area_term = c[0], c[1:]
        else:
            z_s, area_term = c.sum(), c
        v_up = np.zeros(g.n)
        for a, prm in enumerate(ctl.area):
            gi = ctl.area_gens[a]
            v_up[gi] = -prm.gain * area_term[a] + prm.share * (-ctl.system.gain[a] * z_s)
        v_app = v_c + v_up
        rate = np.array([np.sum(v_app[gi] - dpe[gi]) for gi in ctl.area_gens])  # dz_r/dt
        if system_coordinated:
            washout = np.array([prm.washout for prm in ctl.area])
            return v_up, np.concatenate([[rate.sum()], rate - area_term / washout])
        am = area_measurements(plant, x)  # the tie-line term of z_r
        return v_up, rate + am.tie_export - np.array([prm.tie_schedule for prm in ctl.area])

    filtered = [a for a, prm in enumerate(ctl.agc) if prm.filter_s > 0]
    slot = {a: na + k for k, a in enumerate(filtered)}
    if mode.base == "agc":
        secondary, n_sec = secondary_agc, na + len(filtered)
        sec_names = ([f"ace_integral[{a}]" for a in case.areas.ids]
                     + [f"ace_filter[{case.areas.ids[a]}]" for a in filtered])
    elif mode.base == "eagc":
        secondary, n_sec = secondary_eagc, na + 1 if system_coordinated else na
        sec_names = (["z_s"] + [f"z_r_washed[{a}]" for a in case.areas.ids]
                     if system_coordinated else [f"z_r[{a}]" for a in case.areas.ids])
    else:
        secondary, n_sec, sec_names = None, 0, []

    def ctrl(x: np.ndarray, c: np.ndarray):
        v = np.zeros(g.n)
        dc_local = np.zeros(0)
        if mode.local:  # eq. (10) through its washout
            hp = (electrical_power(plant, x) - comp.p_ref) - c[:n_local]
            v = comp.gain * hp
            dc_local = hp / comp.washout
        dc_sec = np.zeros(0)
        if secondary is not None:
            v_sec, dc_sec = secondary(x, c[n_local:], v)
            v = v + v_sec
        return gain_u * v, np.concatenate([dc_local, dc_sec])

    names = [f"washout[{i}]" for i in g.ids][:n_local] + sec_names
    return n_local + n_sec, names, ctrl


class Linearised(NamedTuple):
    """The closed loop's pieces at the initial equilibrium."""

    jacobian: sp.csr_matrix  # the plant's d(rhs)/dx (n, n)
    inputs: sp.csr_matrix  # its d(rhs)/du (n, gens)
    du: np.ndarray  # the controls' sensitivities (gens, n + nc)
    dc: np.ndarray  # the controller states' derivatives' sensitivities (nc, n + nc)
    plant: Plant
    names: list[str]  # every state's, the plant's then the controllers'

    @property
    def size(self) -> int:
        """States of the dense (reduced) closed-loop matrix."""
        algebraic = len(algebraic_states(self.plant.lay)) if is_phasor(self.plant.case) else 0
        return self.plant.n - algebraic + len(self.dc)


def _linearised(case: Case, control: str) -> Linearised:
    """The closed loop's pieces (``Linearised``) at the initial equilibrium of ``case``."""
    case = without_deadbands(with_control_mode(case, control))
    plant, x0 = build_plant(case)
    ctl = build_controllers(case, plant, x0)
    nc, cnames, ctrl = _controller(case, plant, ctl, control)
    n = plant.n
    ones_l, ones_r = np.ones(case.loads.n), np.ones(case.res.n)
    Jx = jacobian(plant, x0, ones_l, ones_r)
    c0 = np.zeros(nc)
    # controller sensitivities by central differences (its outputs are O(1) and smooth)
    xi0 = np.concatenate([x0, c0])
    du = np.zeros((case.gens.n, n + nc))
    dc = np.zeros((nc, n + nc))
    for k in range(n + nc):
        h = 1e-6 * max(1.0, abs(xi0[k]))
        xp, xm = xi0.copy(), xi0.copy()
        xp[k] += h
        xm[k] -= h
        up, cp = ctrl(xp[:n], xp[n:])
        um, cm = ctrl(xm[:n], xm[n:])
        du[:, k] = (up - um) / (2 * h)
        dc[:, k] = (cp - cm) / (2 * h)
    names = plant.lay.state_names(case) + cnames
    return Linearised(Jx, input_matrix(plant.gov, plant.lay), du, dc, plant, names)


def closed_loop_matrix(case: Case, control: str) -> tuple[np.ndarray, list[str]]:
    """State matrix of the linearised closed loop at the initial equilibrium, and state names.

    Governor limits are free at the operating point; deadbands are opened (linearised by
    their slope outside the band, docs/formulation.md). The phasor network's algebraic
    states are eliminated (Schur complement)."""
    return _dense(_linearised(case, control))


def closed_loop_descriptor(case: Case, control: str
                           ) -> tuple[sp.csc_matrix, np.ndarray, list[str]]:
    """The same closed loop as a sparse descriptor system E x' = A x: A (N, N), the diagonal
    of E (0 on the phasor network's algebraic states, else 1) and every state's name; for
    closed loops too large for a dense matrix (ACTIVSg2000: 15 700 states)."""
    return _descriptor(_linearised(case, control))


def _dense(lin: Linearised) -> tuple[np.ndarray, list[str]]:
    Jx, B, du, dc, plant, names = lin
    n = plant.n
    A = np.zeros((n + len(dc), n + len(dc)))
    A[:n, :n] = Jx.toarray()
    A[:n, :] += B @ du
    A[n:, :] = dc
    if is_phasor(plant.case):  # the network's states are algebraic: eliminated
        A, keep = reduce(A, algebraic_states(plant.lay))
        names = [names[k] for k in keep]
    return A, names


def _descriptor(lin: Linearised) -> tuple[sp.csc_matrix, np.ndarray, list[str]]:
    Jx, B, du, dc, plant, names = lin
    n, nc = plant.n, len(dc)
    coupled = sp.csr_matrix(B) @ sp.csr_matrix(du)  # exact zeros of du stay out
    A = sp.vstack([sp.hstack([Jx, sp.csr_matrix((n, nc))]) + coupled,
                   sp.csr_matrix(dc)]).tocsc()
    mass = np.ones(n + nc)
    if is_phasor(plant.case):
        mass[algebraic_states(plant.lay)] = 0.0
    return A, mass, names


def _refined(A, E, keep: np.ndarray, lam: np.ndarray, V: np.ndarray, lam_l: np.ndarray,
             W: np.ndarray, taken: list[int]) -> Iterator[tuple[complex, np.ndarray]]:
    """Each taken right eigenpair (lam[j], V[:, j]) as (eigenvalue, participation factors
    over ``keep``), with the left eigenvectors W of the same eigenvalues made dual to the
    right ones (w_j^H E v_i = 1 if i = j, else 0): a repeated eigenvalue (identical units)
    has as many left as right vectors, each right one gets its own. The eigenvalue is the
    two-sided Rayleigh quotient w^H A v / w^H E v, accurate to the square of the vectors'
    error. A right vector with no left one of its eigenvalue is not a finite mode: left out."""
    for group in _clusters(lam, taken):
        x0 = lam[group[0]]
        left = np.flatnonzero(np.abs(lam_l - x0) <= CLUSTER_TOL * max(1.0, abs(x0)))
        if len(left) != len(group):
            left = np.array([int(np.argmin(np.abs(lam_l - lam[j]))) for j in group])
        Vg, Wg = V[:, group], W[:, left]
        G = Wg.conj().T @ (E @ Vg)  # (left, right)
        if np.linalg.cond(G) > 1e12:
            continue  # no left vectors of these eigenvalues
        dual = Wg @ np.linalg.inv(G).conj().T  # dual[:, j]^H E Vg[:, i] = delta_ij
        AV = A @ Vg
        for c in range(len(group)):
            v, w = Vg[:, c], dual[:, c]
            p = np.abs(w[keep].conj() * v[keep])
            yield complex(w.conj() @ AV[:, c]), p / max(p.sum(), 1e-300)


def _clusters(lam: np.ndarray, taken: list[int]) -> list[list[int]]:
    """The taken indices grouped by equal eigenvalue (within CLUSTER_TOL, relative)."""
    groups: list[list[int]] = []
    for j in taken:
        for g in groups:
            if abs(lam[g[0]] - lam[j]) <= CLUSTER_TOL * max(1.0, abs(lam[j])):
                g.append(j)
                break
        else:
            groups.append([j])
    return groups


def without_deadbands(case: Case) -> Case:
    """``case`` with every governor deadband set to zero: the small-signal model of a
    disturbance that has taken the speed out of the band (both forms have slope 1 there)."""
    units = replace(case.gens.units, deadband=np.zeros(case.gens.n))
    return replace(case, gens=replace(case.gens, units=units))


def modes(case: Case, control: str, *, max_hz: float = 10.0,
          dense_states: int | None = None,
          progress: Callable[[int, int, float, int], None] | None = None) -> Modes:
    """Eigen-analysis of the closed loop under ``control``: every mode when the closed loop
    has at most ``dense_states`` (default DENSE_STATES) states, and twice that before the
    phasor network's are eliminated (LAPACK); above, the modes from 0 to ``max_hz`` found
    by shift-invert Arnoldi on the sparse descriptor system (``band_modes``, which calls
    ``progress`` after each shift)."""
    lin = _linearised(case, control)
    limit = DENSE_STATES if dense_states is None else dense_states
    # the dense path builds the whole matrix before the phasor network is eliminated
    if lin.size > limit or len(lin.names) > 2 * limit:
        return band_modes(*_descriptor(lin), max_hz, progress)
    A, names = _dense(lin)
    w, vl, vr = la.eig(A, left=True, right=True)
    part = np.abs(vl.conj() * vr)
    part = part / np.maximum(part.sum(axis=0, keepdims=True), 1e-300)
    order = np.lexsort((np.abs(w.imag), -w.real))
    return Modes(w[order], part[:, order], names)


def band_modes(A: sp.spmatrix, mass: np.ndarray, names: list[str], max_hz: float,
               progress: Callable[[int, int, float, int], None] | None = None) -> Modes:
    """The modes of E x' = A x (E = diag(mass)) near the imaginary axis from 0 to
    ``max_hz``, by shift-invert Arnoldi at shifts s_i = -0.1 + j 2 pi f_i, f_i every
    BAND_SHIFT_HZ: at each, the eigenvalues nearest to it (ARPACK on (A - s_i E)^-1 E, one
    sparse LU), at least BAND_MODES_PER_SHIFT and more, up to BAND_MODES_MAX, until they
    reach one spacing (2 pi BAND_SHIFT_HZ 1/s) from it; every mode nearer than the farthest
    found is every mode there (``Modes.reaches``). Each eigenvalue is kept from the first
    shift that reaches it (repeated eigenvalues of identical units stay, none is counted
    twice), with its conjugate. The transposed problem at the same shift gives the left
    eigenvectors (``_refined``: participation factors, two-sided Rayleigh quotients).
    Algebraic states (mass 0) carry no participation and are left out.
    ``progress(i, n, f_hz, found)`` after each shift. A band wider than BAND_MAX_HZ, or not
    a positive number of Hz, is a BandError (every shift costs seconds on a large system)."""
    if not 0 < max_hz <= BAND_MAX_HZ:
        raise BandError(f"a band of 0 to {max_hz:g} Hz: a large closed loop is searched "
                         f"shift by shift, one every {BAND_SHIFT_HZ:g} Hz, over more than 0 "
                         f"and at most {BAND_MAX_HZ:g} Hz")
    N = A.shape[0]
    E = sp.diags(mass).tocsc()
    keep = np.flatnonzero(mass != 0)
    span = max(max_hz, BAND_SHIFT_HZ)  # at least two shifts
    # just left of the axis: a zero eigenvalue (an angle reference) would make s = 0 singular
    freqs = np.linspace(0.0, span, int(np.ceil(span / BAND_SHIFT_HZ)) + 1)
    shifts = -BAND_SHIFT_OFFSET + 2j * np.pi * freqs
    wanted = 2 * np.pi * BAND_SHIFT_HZ  # 1/s: the spacing, so that the discs cover the band
    found: list[complex] = []
    parts: list[np.ndarray] = []
    reaches = np.zeros(len(shifts))
    start = np.random.default_rng(0).standard_normal(N) + 0j
    for i, sigma in enumerate(shifts):
        lu = spla.splu((A - sigma * E).astype(complex).tocsc())
        right = spla.LinearOperator((N, N), matvec=lambda x, lu=lu: lu.solve(E @ x),
                                    dtype=complex)
        left = spla.LinearOperator((N, N), matvec=lambda x, lu=lu: lu.solve(E @ x, trans="H"),
                                   dtype=complex)
        k = min(BAND_MODES_PER_SHIFT, N - 2)
        while True:
            nu, V = spla.eigs(right, k=k, which="LM", v0=start, tol=1e-8)
            finite = np.abs(nu) > 1e-9 * np.abs(nu).max()  # nu -> 0: E's infinite ones
            # every eigenvalue nearer than the k-th found is found (ARPACK: largest |nu|)
            reaches[i] = np.abs(1.0 / nu).max() if finite.all() else np.inf
            if reaches[i] >= wanted or k >= min(BAND_MODES_MAX, N - 2):
                break
            k = min(2 * k, BAND_MODES_MAX, N - 2)
        nu_l, W = spla.eigs(left, k=k, which="LM", v0=start, tol=1e-8)
        lam_l = sigma + 1.0 / np.where(np.abs(nu_l) > 0, nu_l, 1.0).conj()
        # the k-th is the farthest found: the modes strictly nearer are every mode there is
        reaches[i] *= 1 - 1e-9
        lam = sigma + 1.0 / np.where(finite, nu, 1.0)
        taken = [j for j in np.flatnonzero(finite)
                 if not (lam[j].imag < -1e-9 * max(1.0, abs(lam[j]))
                         or abs(lam[j] - sigma) > reaches[i]
                         or np.any(np.abs(shifts[:i] - lam[j]) <= reaches[:i]))]
        # (skipped: a lower-half-plane conjugate, beyond reach, or an earlier shift's)
        for x, p in _refined(A, E, keep, lam, V, lam_l, W, taken):
            found.append(x)
            parts.append(p)
            if abs(x.imag) > 1e-9 * max(1.0, abs(x)):  # its conjugate is a mode too
                found.append(x.conjugate())
                parts.append(p)
        if progress is not None:
            progress(i + 1, len(shifts), float(freqs[i]), len(found))
    w = np.array(found)
    part = np.array(parts).T if parts else np.zeros((len(keep), 0))
    order = np.lexsort((np.abs(w.imag), -w.real))
    return Modes(w[order], part[:, order], [names[i] for i in keep], complete=False,
                 shifts=shifts, reaches=reaches)
