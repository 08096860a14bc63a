"""The quasi-static (phasor) network: the dq network of plant_sim.model made algebraic.

With ``[control] network = "phasor"`` the generator internal-branch currents i_G, the line
currents i_TL (eq. 3), the RL-load currents i_L (eq. 2) and the bus voltages v lose their
derivatives. Their rows of the model, unchanged, become constraints: in the frame rotating
at omega_0 an RL branch's row  di/dt = (omega_0/x)(v - r i) - j omega_0 i  is zero exactly when
    v = (r + j x) i,
the branch's phasor relation at nominal frequency, and a bus row
(b/omega_0) dv/dt = sum(i_in) - g v - j b v  is zero exactly when the currents balance:
    0 = sum(i_in) - (g + j b) v,
which together are the network's Y-bus current balance in the synchronous (RI) frame, with the
generators' EMFs behind r_a + j x_d and the RES and controlled-load currents as injections.
The plant becomes the index-1 DAE  M dx/dt = f(x)  with M diagonal, 1 on the differential
states (machines, turbines, exciters, the ZIP loads' and inverters' lags, controllers' inputs)
and 0 on the network's; f and its Jacobian are the dynamic model's own, so the machines,
turbines, exciters, loads and inverters are the same code. The power-flow equilibrium of the
dynamic model zeroes every row, so it is the phasor model's equilibrium too.

Radau IIA is stiffly accurate and solves such a DAE with the Newton matrices gamma/h M - J
(plant_sim.integrate); its step ends on the constraints, so an inconsistent network after a
line trip is corrected within the step. The network stores no field energy (plant_sim.energy).
For eigen-analysis the algebraic states are eliminated (Schur complement, ``reduce``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from topology.case import Case

if TYPE_CHECKING:
    from plant_sim.layout import Layout
    from plant_sim.model import Plant

NETWORK_MODELS = ("dynamic", "phasor")
NETWORK_BLOCKS = ("ig_d", "ig_q", "il_d", "il_q", "iload_d", "iload_q", "v_d", "v_q")


def is_phasor(case: Case) -> bool:
    """Whether the case runs the quasi-static network."""
    return case.control.get("network", "dynamic") == "phasor"


def with_network(case: Case, network: str) -> Case:
    """``case`` with ``[control] network`` set (also in its raw tables, so a recording of it
    says which network ran)."""
    from topology.errors import TopologyError

    if network not in NETWORK_MODELS:
        raise TopologyError(f"network must be 'dynamic' or 'phasor' (got {network!r})")
    raw = dict(case.raw)
    raw["control"] = {**raw.get("control", {}), "network": network}
    return replace(case, control={**case.control, "network": network}, raw=raw)


def algebraic_states(lay: Layout) -> np.ndarray:
    """Indices of the states the phasor network turns into algebraic variables, ascending."""
    return np.concatenate([lay.rows(b) for b in NETWORK_BLOCKS]).astype(int)


def mass_diagonal(p: Plant) -> np.ndarray | None:
    """Diagonal of M in M dx/dt = f(x): 0 on the network's states under the phasor network;
    None for the dynamic network (M = I)."""
    if not is_phasor(p.case):
        return None
    m = np.ones(p.n)
    m[algebraic_states(p.lay)] = 0.0
    return m


def differential_states(n: int, algebraic: np.ndarray) -> np.ndarray:
    """The complement of ``algebraic`` in range(n)."""
    keep = np.ones(n, bool)
    keep[algebraic] = False
    return np.flatnonzero(keep)


def reduce(A: np.ndarray, algebraic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eliminate algebraic states from the linear DAE  [x_d'; 0] = A [x_d; x_a]  (Schur
    complement):  x_d' = (A_dd - A_da A_aa^-1 A_ad) x_d.  Returns (A_red, kept state
    indices). With inputs and outputs, and sparse factors: plant_sim.timescales."""
    n = A.shape[0]
    keep = differential_states(n, algebraic)
    X = _solve(_lu(A[np.ix_(algebraic, algebraic)]), A[np.ix_(algebraic, keep)])
    return A[np.ix_(keep, keep)] - A[np.ix_(keep, algebraic)] @ X, keep


def _lu(M: np.ndarray):
    import scipy.linalg as la

    return la.lu_factor(M)


def _solve(lu, rhs_: np.ndarray) -> np.ndarray:
    import scipy.linalg as la

    return la.lu_solve(lu, rhs_)


def consistent_network(p: Plant, x: np.ndarray, u: np.ndarray, load_scale: np.ndarray,
                       res_scale: np.ndarray, tol: float = 1e-12, max_iter: int = 20) -> np.ndarray:
    """x with its network states solved from the constraints for its differential states
    (Newton with the analytic Jacobian): the phasor network's state that goes with them."""
    import scipy.sparse.linalg as spla

    from plant_sim.model import jacobian, rhs

    alg = algebraic_states(p.lay)
    x = np.array(x, float)
    for _ in range(max_iter):
        g = rhs(p, x, u, load_scale, res_scale)[alg]
        J = jacobian(p, x, load_scale, res_scale, u).tocsc()[alg][:, alg]
        dy = spla.spsolve(J.tocsc(), g)
        x[alg] -= dy
        if np.max(np.abs(dy)) <= tol * (1.0 + np.max(np.abs(x[alg]))):
            return x
    from plant_sim.errors import ConvergenceError

    raise ConvergenceError("phasor network: the current balance did not converge")


def branch_current_pairs(lay: Layout) -> tuple[np.ndarray, np.ndarray]:
    """(d rows, q rows) of the branch currents i_G, i_TL, i_L: their rows of the Newton matrix
    touch only their own d-q pair and the bus voltages (or machine states), so they can be
    eliminated element by element."""
    d = np.concatenate([lay.rows("ig_d"), lay.rows("il_d"), lay.rows("iload_d")])
    q = np.concatenate([lay.rows("ig_q"), lay.rows("il_q"), lay.rows("iload_q")])
    return d, q


class BranchEliminatedSolver:
    """Factory of solves of K y = r for the phasor Newton matrices K = s M - J (M zero on the
    network's rows, s = gamma/h or mu/h): the branch currents are eliminated first (their
    2 x 2 blocks inverted in closed form), which leaves the bus voltages coupled through the
    network's Y-bus pattern and the differential states; that smaller system is LU-factorised
    (sparse, the dynamic network's symmetric-mode ordering, plant_sim.integrate.sparse_lu:
    on ACTIVSg2000 94 k entries in L + U against COLAMD's 170 k, each solve about 1.3 x
    faster). The same solution as a factorisation of K, with a third of the unknowns."""

    def __init__(self, lay: Layout):
        d, q = branch_current_pairs(lay)
        self.d, self.q = d, q
        self.b = np.concatenate([d, q])
        self.r = differential_states(lay.n, self.b)
        self.n = lay.n
        from plant_sim.integrate import Ordering

        self.ordering = Ordering()  # of the reduced system's pattern (sparse_lu)

    def __call__(self, K, dtype=float):
        """The solve of K y = r for one matrix K."""
        import scipy.sparse as sp

        return self._solver(*self._eliminate(sp.csr_matrix(K, dtype=dtype)), None)

    def pair(self, J, mass: np.ndarray, real_shift: float, complex_shift: complex):
        """The solves of (real_shift M - J) y = r and (complex_shift M - J) y = r (the Radau
        stage matrices) with the branches eliminated once: M is zero on the branch rows, so
        the shift enters only the reduced system's diagonal and B^-1, K_rb and B^-1 K_br
        are the same real matrices for both."""
        (Binv, Krb, BK, red), m_r = self._eliminated(J, mass)
        # the complex solve's matrices complex too: a real matrix times a complex vector is
        # up-cast on every product
        return (self._solver(Binv, Krb, BK, red, real_shift * m_r),
                self._solver(*(M.astype(complex) for M in (Binv, Krb, BK, red)),
                             complex_shift * m_r))

    def single(self, J, mass: np.ndarray, shift: float):
        """The solve of (shift M - J) y = r (BDF2's Newton matrix, plant_sim.integrate)."""
        (Binv, Krb, BK, red), m_r = self._eliminated(J, mass)
        return self._solver(Binv, Krb, BK, red, shift * m_r)

    def _eliminated(self, J, mass: np.ndarray):
        """The elimination of -J's branches, and the reduced system's mass (sparse)."""
        import scipy.sparse as sp

        if np.any(mass[self.b] != 0.0):
            raise ValueError("branch rows must be algebraic (zero mass) to be eliminated")
        return (self._eliminate(-sp.csr_matrix(J, dtype=float)),
                sp.diags(mass[self.r], format="csr"))

    def _eliminate(self, K):
        """(B^-1, K_rb, B^-1 K_br, K_rr - K_rb B^-1 K_br) of K (CSR)."""
        import scipy.sparse as sp

        d, q, b, r = self.d, self.q, self.b, self.r
        m = len(d)
        # the 2 x 2 block [[a, c], [e, f]] of each branch, inverted in closed form
        a = np.asarray(K[d, d]).ravel()
        c = np.asarray(K[d, q]).ravel()
        e = np.asarray(K[q, d]).ravel()
        f = np.asarray(K[q, q]).ravel()
        det = a * f - c * e
        k = np.arange(m)
        Binv = sp.csr_matrix((np.concatenate([f, -c, -e, a]) / np.tile(det, 4),
                              (np.concatenate([k, k, k + m, k + m]),
                               np.concatenate([k, k + m, k, k + m]))), shape=(2 * m, 2 * m))
        Kb, Kr = K[b], K[r]
        Krb = Kr[:, b].tocsr()
        BK = (Binv @ Kb[:, r]).tocsr()
        return Binv, Krb, BK, Kr[:, r] - Krb @ BK

    def _solver(self, Binv, Krb, BK, red, shift):
        """The solve of K y = r from K's elimination (plus ``shift`` on the reduced system)."""
        from plant_sim.integrate import sparse_lu

        lu = sparse_lu((red if shift is None else red + shift).tocsc(), self.ordering)
        b, r, d, q = self.b, self.r, self.d, self.q
        m = len(d)
        # B^-1 of each branch's 2 x 2 block as four diagonals: y = B^-1 r_b elementwise (the
        # products and sums of Binv @ r_b, without a sparse product's set-up)
        dd, dq = Binv.diagonal(), Binv.diagonal(m)
        qd = Binv.diagonal(-m)
        b_dd, b_qq, b_dq, b_qd = dd[:m], dd[m:], dq, qd

        def solve(rhs_: np.ndarray) -> np.ndarray:
            rd, rq = rhs_[d], rhs_[q]
            y = np.concatenate([b_dd * rd + b_dq * rq, b_qd * rd + b_qq * rq])
            xr = lu.solve(rhs_[r] - Krb @ y)
            out = np.empty(self.n, np.result_type(rhs_, xr))
            out[r] = xr
            out[b] = y - BK @ xr
            return out

        return solve
