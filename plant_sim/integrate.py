"""Fixed-step implicit integration: 3-stage Radau IIA (order 5, L-stable, stiffly accurate).

Fit for co-simulation: the plant is advanced over one control period with its inputs
held, in a fixed number of equal steps, so every run takes the same steps. The stage
equations are solved by simplified Newton with the analytic Jacobian J, in the
eigenbasis of A_rk^-1 (Hairer & Wanner, Solving ODEs II, IV.8): the 3n x 3n system
I - h (A_rk kron J) splits into one real n x n system (gamma/h - J) and one complex
(mu/h - J), with the same iterates. Their factors (dense inverses for small plants, sparse
LU otherwise) are kept across steps and refreshed when Newton fails, once the iterations
that the steps since the factorisation took beyond the fewest any of them needed add up to
the cost of a factorisation (REFRESH_COST_ITERATIONS: stale factors cost an iteration or two
on every step, a refresh costs a fixed amount, so this spends at most twice the better of
the two), after a topology event, or when the step changes.

With a diagonal mass matrix M (``mass``: M x' = f(x), zeros on algebraic rows, the phasor
network of plant_sim.phasor) the same scheme solves the index-1 DAE: the stage residual
carries M Z and the Newton matrices become gamma/h M - J and mu/h M - J.

Factors kept across steps can be turned by the plant's common rotation (``Corotation``): a
plant in a synchronously rotating frame is equivariant under it, so old factors, turned by
the angle the rotor angles have drifted since, stay close to the current Newton matrix.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from plant_sim.errors import ConvergenceError

_S6 = np.sqrt(6.0)
RADAU_C = np.array([(4 - _S6) / 10, (4 + _S6) / 10, 1.0])
RADAU_A = np.array([
    [(88 - 7 * _S6) / 360, (296 - 169 * _S6) / 1800, (-2 + 3 * _S6) / 225],
    [(296 + 169 * _S6) / 1800, (88 + 7 * _S6) / 360, (-2 - 3 * _S6) / 225],
    [(16 - _S6) / 36, (16 + _S6) / 36, 1 / 9],
])


def _extrapolation() -> np.ndarray:
    """E with Z_next = Z_last @ E.T - Z_last[:, 2]: the last step's collocation polynomial
    (through 0 at s = 0 and Z_i at s = c_i) evaluated at the next step's stages s = 1 + c_i
    (Hairer & Wanner, Solving ODEs II, IV.8: the starting values of RADAU5)."""
    nodes = np.concatenate([[0.0], RADAU_C])
    E = np.empty((3, 3))
    for i, s in enumerate(1.0 + RADAU_C):
        for j in range(3):
            others = np.delete(nodes, j + 1)
            E[i, j] = np.prod((s - others) / (nodes[j + 1] - others))
    return E


RADAU_EXTRAPOLATE = _extrapolation()


RADAU_A_INV = np.linalg.inv(RADAU_A)
RADAU_C_INSIDE = np.minimum(RADAU_C, 1.0 - 1e-9)  # the last node kept inside (t, t + h)


def _eigenbasis() -> tuple[np.ndarray, np.ndarray, float, complex]:
    """(T, T^-1, gamma, mu) with T^-1 A_rk^-1 T = [[gamma, 0, 0], [0, a, b], [0, -b, a]] and
    mu = a - i b: the real and the complex eigenvalue that decouple the stage equations."""
    lam, vec = np.linalg.eig(RADAU_A_INV)
    real = int(np.argmin(np.abs(lam.imag)))
    cplx = int(np.argmax(lam.imag))
    T = np.stack([vec[:, real].real, vec[:, cplx].real, vec[:, cplx].imag], axis=1)
    T_inv = np.linalg.inv(T)
    blocks = T_inv @ RADAU_A_INV @ T
    return T, T_inv, float(blocks[0, 0]), complex(blocks[1, 1], -blocks[1, 2])


RADAU_T, RADAU_T_INV, RADAU_GAMMA, RADAU_MU = _eigenbasis()
RADAU_STAGE_RESIDUAL = RADAU_A_INV.T @ RADAU_T_INV.T  # Z -> its part of the residual, times h
# the transposes that multiply the (n, 3) stage arrays from the right, stored C-contiguous:
# numpy multiplies a transposed (Fortran-ordered) 3 x 3 view by an (n, 3) array about 4 x
# slower (95 against 22 us at n = 15254)
_T_INV_T = np.ascontiguousarray(RADAU_T_INV.T)
_T_T = np.ascontiguousarray(RADAU_T.T)
_EXTRAPOLATE_T = np.ascontiguousarray(RADAU_EXTRAPOLATE.T)

def sparse_lu(M: sp.spmatrix, ordering: Ordering | None = None):
    """SuperLU factors of a stage matrix gamma/h - J (real or complex), as an object with
    ``solve``.

    The plant's stage matrices are structurally symmetric (every coupling of the network goes
    both ways), so a minimum-degree ordering of M + M^T with the diagonal kept as pivot
    (SuperLU's symmetric mode) fills in far less than the default column ordering with
    partial pivoting (ACTIVSg2000: 0.17 M against 0.44 M entries in L + U, solves 3-6 times
    faster). Where a diagonal pivot is zero the default (pivoting) factorisation is used.
    With ``ordering``, a matrix of the pattern it last saw is factored in that pattern's
    ordering, permuted once, instead of ordering it anew (a third of a factorisation of
    ACTIVSg2000's phasor network; the same factors up to rounding).
    """
    import scipy.sparse.linalg as spla  # here: small plants (dense factors) never need it

    M = sp.csc_matrix(M)
    try:
        if ordering is not None and (permuted := ordering.permuted(M)) is not None:
            return _Permuted(spla.splu(permuted, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                                       options={"SymmetricMode": True}), ordering.order,
                             permuted.dtype)
        lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:  # a zero pivot on the diagonal: factor with row pivoting
        return spla.splu(M)
    if ordering is not None:
        ordering.keep(M, lu.perm_c)
    return lu


class Ordering:
    """The fill-reducing ordering SuperLU found for a sparsity pattern (``sparse_lu``), kept
    with the map that permutes a matrix of that pattern symmetrically in one gather."""

    def __init__(self) -> None:
        self.indptr = self.indices = None  # the pattern (CSC)
        self.order: np.ndarray | None = None  # row and column i of the permuted: order[i]
        self._gather: np.ndarray | None = None  # the permuted matrix's entries in M.data
        self._permuted_pattern: tuple[np.ndarray, np.ndarray] | None = None

    def keep(self, M: sp.csc_matrix, perm_c: np.ndarray) -> None:
        if not M.has_canonical_format:
            return
        self.indptr, self.indices = M.indptr.copy(), M.indices.copy()
        self.order = np.argsort(perm_c)
        ids = sp.csc_matrix((np.arange(1, M.nnz + 1, dtype=float), M.indices, M.indptr),
                            shape=M.shape)[self.order][:, self.order].tocsc()
        ids.sort_indices()
        self._gather = ids.data.astype(np.int64) - 1
        self._permuted_pattern = (ids.indices, ids.indptr)

    def permuted(self, M: sp.csc_matrix) -> sp.csc_matrix | None:
        """P M P^T in the kept ordering, or None if M's pattern is not the one kept."""
        if (self.indptr is None or not M.has_canonical_format
                or not np.array_equal(M.indptr, self.indptr)
                or not np.array_equal(M.indices, self.indices)):
            return None
        indices, indptr = self._permuted_pattern
        return sp.csc_matrix((M.data[self._gather], indices, indptr), shape=M.shape)


class _Permuted:
    """The solve of M y = r from the factors of P M P^T (``Ordering``)."""

    def __init__(self, lu, order: np.ndarray, dtype: np.dtype):
        self.lu, self.order, self.dtype = lu, order, dtype

    def solve(self, r: np.ndarray) -> np.ndarray:
        y = np.empty(len(r), np.result_type(r, self.dtype))
        y[self.order] = self.lu.solve(r[self.order])
        return y


# what a refresh of the factors (Jacobian and both LUs) costs, in simplified-Newton
# iterations of the same plant: measured 13-16 on ACTIVSg2000 (dynamic and phasor), about 10
# on ieee39. A stale J costs 1-2 extra iterations on every step after, for as long as the run
# goes on; the factors are refreshed once the extra iterations since they were made (beyond
# the fewest a step took with them) reach this cost: a rent-or-buy rule that never spends
# more than twice the better choice. An iteration count, not a timer: runs stay repeatable.
REFRESH_COST_ITERATIONS = 12
# simplified-Newton iterations a step may take before it is retried or halved; a step that
# contracts too slowly to get there stops early, so a high cap costs only the steps that need
# it: a failed step costs 2-3 factorisations and about 20 iterations more
MAX_NEWTON_ITERATIONS = 10

Rhs = Callable[[float, np.ndarray, np.ndarray], np.ndarray]  # f(t, X (n,3), t_stages) -> (n,3)
Jac = Callable[[float, np.ndarray], sp.spmatrix]


class PairSolver(Protocol):
    """Factors both Radau stage matrices of a DAE M x' = f(x) at once (``pair``), or the one
    matrix shift M - J of a one-stage method (``single``, BDF2)."""

    def pair(self, J: sp.spmatrix, mass: np.ndarray, real_shift: float, complex_shift: complex
             ) -> tuple[Callable, Callable]: ...

    def single(self, J: sp.spmatrix, mass: np.ndarray, shift: float) -> Callable: ...


class Corotation:
    """The common rotation a plant in a synchronously rotating dq frame is equivariant under:
    every (d, q) pair turned by theta and every rotor angle advanced by theta, g(x), gives
    f(g(x)) = P f(x) and so J(g(x)) = P J(x) P^T, P the rotation of the pairs (identity
    elsewhere; the mass matrix is the same on a pair's two rows, so P M P^T = M).

    When the rotor angles drift together (a frequency off nominal turns the whole plant
    against the frame, 0.6 rad/s at 0.1 Hz), factors made at x_f are those of
    g(x_f) turned by P: solve(r) ~ P solve_f(P^T r), with theta the mean rotor angle's drift
    since x_f. Simplified Newton with these keeps its contraction where the factors as made
    lose it within a few steps; it converges to the same tolerance either way."""

    def __init__(self, angles: np.ndarray, pairs: list[tuple[int, int]]):
        self.angles = np.asarray(angles)  # indices of the rotor angles delta, rad
        # each block of pairs: (first row, m), its m d rows followed by its m q rows
        self.pairs = [(slice(k, k + 2 * m), m) for k, m in pairs if m > 0]

    def angle(self, x: np.ndarray) -> float:
        """The plant's common angle, rad: the mean of the rotor angles."""
        return float(np.mean(x[self.angles])) if len(self.angles) else 0.0

    def turned(self, solve: Callable, theta: float) -> Callable:
        """r -> P(theta) solve(P(theta)^T r)."""
        if theta == 0.0:
            return solve
        c, s = np.cos(theta), np.sin(theta)
        forward = np.array([[c, -s], [s, c]])  # P on one pair (d, q)
        back = forward.T
        pairs = self.pairs

        def turn(v: np.ndarray, by: np.ndarray) -> None:
            """v's pairs turned by the 2 x 2 rotation ``by``, in place (a complex v as its
            interleaved real and imaginary parts: a real by a complex product costs more)."""
            w, k = (v.view(np.float64), 2) if np.iscomplexobj(v) else (v, 1)
            for rows, m in pairs:
                rows = slice(k * rows.start, k * rows.stop)
                w[rows] = (by @ w[rows].reshape(2, k * m)).ravel()

        def turned_solve(r: np.ndarray) -> np.ndarray:
            r = r.copy()
            turn(r, back)  # P^T r
            y = solve(r)
            turn(y, forward)
            return y

        return turned_solve


class RadauStepper:
    """Advance x by fixed steps of Radau IIA; keeps the factorisation between calls."""

    def __init__(self, rhs: Rhs, jac: Jac, n: int, tol: float = 1e-10,
                 max_iter: int = MAX_NEWTON_ITERATIONS,
                 dense: bool = False, refresh_cost: int | None = REFRESH_COST_ITERATIONS,
                 mass: np.ndarray | None = None, sparse_solver: PairSolver | None = None,
                 corotation: Corotation | None = None):
        self.rhs, self.jac, self.n = rhs, jac, n
        # the common rotation the model is equivariant under (None: the factors as made)
        self.corotation = corotation
        self._angle_at_factors = 0.0  # corotation's angle of the state the factors were made at
        self._step_solvers = None  # _solvers turned to the current step's angle
        # sparse_solver.pair(J, mass, gamma/h, mu/h) -> the solves of (gamma/h M - J) y = r
        # and (mu/h M - J) y = r (None: LUs of both; plant_sim.phasor eliminates the
        # network's branch currents first)
        self.sparse_solver = sparse_solver
        self.ordering = Ordering()  # of the stage matrices' pattern (sparse_lu)
        # diagonal of M (None: M = I, an ODE); as a column to scale the stages
        self.mass = None if mass is None else np.asarray(mass, float)[:, None]
        self.dense = dense  # dense inverses (small systems) instead of sparse LU
        self.tol, self.max_iter = tol, max_iter
        self._solvers = None  # (real, complex) solves of the current factors
        self._h = None
        self._z_prev: np.ndarray | None = None  # last step's stage increments (predictor)
        self._eta = 1.0  # estimated rate factor theta/(1-theta) of the last Newton solve
        # refresh the factors before the next step once the steps since they were made took
        # this many iterations beyond the fewest any of them took (None: only on failure,
        # events and a new h)
        self.refresh_cost = refresh_cost
        self._stale = False
        self._factor_age = 0  # steps taken since the factors were made
        self._fewest = 0  # fewest iterations a step took with the current factors
        self._extra = 0  # iterations beyond _fewest summed over the steps since the factors
        self.stats = {"steps": 0, "newton_iterations": 0, "factorisations": 0, "rhs_calls": 0,
                      "stalls_refactored": 0}

    def end_derivative(self) -> np.ndarray | None:
        """dx/dt at the end of the last step, from its stages: the collocation polynomial's
        slope at its last node (c_3 = 1, the step's end), sum_j (A^-1)_3j Z_j / h, equal to
        f(x(t + h)) to the Newton tolerance. None when no step is held (none taken yet, or
        forgotten after an event)."""
        if self._z_prev is None:
            return None
        return self._z_prev @ (RADAU_A_INV[2] / self._z_h)

    def invalidate(self) -> None:
        """Forget the factorisation and predictor (after a change of structure or inputs)."""
        self._solvers = None
        self._z_prev = None
        self._eta = 1.0

    def _factor(self, t: float, x: np.ndarray, h: float) -> None:
        self._solvers = self._solvers_for(self.jac(t, x), h)
        self._step_solvers = self._solvers
        if self.corotation is not None:
            self._angle_at_factors = self.corotation.angle(x)
        if self._h is not None and abs(self._h - h) > 1e-9 * h:
            self._z_prev = None
        self._h = h
        self._stale, self._factor_age, self._fewest, self._extra = False, 0, 0, 0
        self.stats["factorisations"] += 1

    def _mass_matrix(self):
        """M: dense for the dense factors, else CSC (the identity for an ODE)."""
        if self.dense:
            return np.eye(self.n) if self.mass is None else np.diag(self.mass[:, 0])
        return (sp.identity(self.n, format="csc") if self.mass is None
                else sp.diags(self.mass[:, 0], format="csc"))

    def _solvers_for(self, J, h: float) -> tuple:
        """The solves of the real and the complex stage matrix, gamma/h M - J and mu/h M - J."""
        M = self._mass_matrix()
        if self.dense:
            Jd = J.toarray() if sp.issparse(J) else np.asarray(J)
            real = np.linalg.inv(RADAU_GAMMA / h * M - Jd)
            cplx = np.linalg.inv(RADAU_MU / h * M - Jd)
            return real.__matmul__, cplx.__matmul__
        J = sp.csc_matrix(J)
        if self.sparse_solver is not None:
            return self.sparse_solver.pair(J, self.mass[:, 0], RADAU_GAMMA / h, RADAU_MU / h)
        return (sparse_lu(RADAU_GAMMA / h * M - J, self.ordering).solve,
                sparse_lu((RADAU_MU / h * M - J).astype(complex), self.ordering).solve)

    def step(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        """One step of size h from (t, x); returns x(t + h).

        A step whose Newton iteration fails is retried with factors made at (t, x) unless
        its factors were made there already (the retry would repeat the same arithmetic;
        one that stalls with those continues with factors made where it got to, in
        ``_solve``), then taken as two half steps; the factors of h made at (t, x) are kept
        for the steps after them (the half steps need their own)."""
        if self._solvers is None or abs(self._h - h) > 1e-9 * h or self._stale:
            self._factor(t, x, h)
        try:
            return self._solve(t, x, h)
        except ConvergenceError:
            if self._factor_age > 0:  # factors from before this step: refresh and retry
                self._factor(t, x, h)
                try:
                    return self._solve(t, x, h)
                except ConvergenceError:
                    pass
        half = 0.5 * h
        if half < 1e-9:
            raise ConvergenceError(f"Radau step failed at t = {t:.6f} s")
        kept = self._solvers, self._h, self._angle_at_factors
        self.invalidate()
        xm = self.step(t, x, half)
        out = self.step(t + half, xm, half)
        self.invalidate()
        # made at (t, x): as good as any factors of h from before
        self._solvers, self._h, self._angle_at_factors = kept
        self._stale, self._factor_age, self._fewest, self._extra = False, 0, 0, 0
        return out

    def increment(self, F: np.ndarray, Z: np.ndarray, h: float) -> np.ndarray:
        """Simplified-Newton increment dZ of the stages Z (n, 3) with F = f(stages):
        (I - h A kron J) dZ = -(Z - h F A^T), solved as (A^-1/h kron I - I kron J) dZ =
        F - Z A^-T / h in the eigenbasis of A^-1 (one real and one complex n x n solve)."""
        solve_real, solve_complex = self._step_solvers
        MZ = Z if self.mass is None else self.mass * Z
        R = F @ _T_INV_T - MZ @ (RADAU_STAGE_RESIDUAL / h)
        dW = np.empty_like(Z)
        dW[:, 0] = solve_real(R[:, 0])
        r = np.empty(len(R), complex)  # R[:, 1] + i R[:, 2], without two temporaries
        r.real, r.imag = R[:, 1], R[:, 2]
        w = solve_complex(r)
        dW[:, 1], dW[:, 2] = w.real, w.imag
        return dW @ _T_T

    def _count_iterations(self, iterations: int) -> None:
        """Book a converged step's iterations against the current factors; mark them stale
        once the extra iterations they have cost reach the cost of new ones."""
        self._factor_age += 1
        if self._factor_age == 1 or iterations < self._fewest:
            # (a lower floor: the iterations booked as extra so far stay booked)
            self._fewest = iterations
        self._extra += iterations - self._fewest
        if self.refresh_cost is not None and self._extra >= self.refresh_cost:
            self._stale = True  # a Jacobian from before these steps slows Newton down

    def _solve(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        """The step's Newton iteration from its predictor. One that stalls with factors made
        at this step's start has crossed a limiter's kink on the way (the Jacobian of x0's
        side of it): it continues once with factors made at the step's end where it got to,
        which are on the step's side. With older factors ``step`` refreshes at x0 first,
        unless they are turned (``Corotation``): turned factors do not age with the plant's
        rotation, so their stall is a kink as well (ACTIVSg2000 under E-AGC: 45 factorisations
        in 1 000 steps instead of 70, none halved)."""
        start, setting = self._newton_start(t, x, h)
        self._turn_solvers(self._end_state(x, start))
        try:
            return self._newton(t, x, h, start, setting)
        except _StalledError as exc:
            if self._factor_age > 0 and self.corotation is None:
                raise ConvergenceError(str(exc)) from None
            reached = exc.x1
        self.stats["stalls_refactored"] += 1
        end = self._end_state(x, reached)
        self._factor(t + RADAU_C_INSIDE[2] * h, end, h)
        self._turn_solvers(end)
        self._eta = 1.0
        return self._newton(t, x, h, reached, setting)

    def _turn_solvers(self, x: np.ndarray) -> None:
        """The step's solves: the factors' own, or turned by the common angle the plant
        has rotated through from where they were made to x, the step's predicted end
        (``Corotation``)."""
        if self.corotation is None:
            self._step_solvers = self._solvers
            return
        turn = self.corotation.angle(x) - self._angle_at_factors
        self._step_solvers = tuple(self.corotation.turned(solve, turn)
                                   for solve in self._solvers)

    def _end_state(self, x: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """x(t + h) of stage increments Z (the last stage: c_3 = 1)."""
        return x + Z[:, 2]

    def _newton_start(self, t: float, x: np.ndarray, h: float) -> tuple[np.ndarray, tuple]:
        """The stages' predictor, and (stage times, error scale) for ``_newton``."""
        n = self.n
        # stage times, kept strictly inside (t, t + h): inputs that step at a step boundary
        # are seen on the correct side whatever the rounding of t + h
        ts = t + RADAU_C_INSIDE * h
        if self._z_prev is not None and self._z_prev.shape == (n, 3):
            # predictor: the last step's collocation polynomial, extrapolated (same h)
            Z = self._z_prev @ _EXTRAPOLATE_T - self._z_prev[:, 2:3]
        else:
            f0 = self.rhs(t, x[:, None], np.array([t]))[:, 0]
            self.stats["rhs_calls"] += 1
            if self.mass is not None:  # algebraic states: start from where they are
                f0 = f0 * self.mass[:, 0]
            Z = np.outer(f0, RADAU_C * h)  # predictor: explicit Euler to each stage
        return Z, (ts, (1.0 / (self.tol * (1.0 + np.abs(x))))[:, None])

    def _newton(self, t: float, x: np.ndarray, h: float, Z: np.ndarray, setting: tuple
                ) -> np.ndarray:
        """Simplified Newton on the stages from Z; _StalledError with where it got to."""
        ts, inv_scale = setting
        prev = np.inf
        eta = self._eta
        Z = Z.copy()
        for it in range(self.max_iter):
            F = self.rhs(t, x[:, None] + Z, ts)
            self.stats["rhs_calls"] += 1
            dZ = self.increment(F, Z, h)
            Z += dZ
            self.stats["newton_iterations"] += 1
            err = np.multiply(np.abs(dZ, out=dZ), inv_scale, out=dZ).max()  # dZ is spent
            verdict, eta = self._verdict(it, err, prev, eta)
            if verdict is False:
                break
            if verdict:
                self._z_prev, self._z_h = Z, h
                return x + Z[:, 2]
            prev = err
        raise _StalledError(Z, "Newton iteration of the Radau stages did not converge")

    def _verdict(self, it: int, err: float, prev: float, eta: float
                 ) -> tuple[bool | None, float]:
        """Simplified Newton after iteration ``it`` with scaled increment ``err`` (``prev``
        before it): (True: converged, and booked; False: give up; None: go on) and the rate
        factor eta = rate / (1 - rate) (Hairer & Wanner IV.8)."""
        if it > 0:
            rate = err / prev  # contraction of simplified Newton
            if rate >= 0.9:
                return False, eta
            eta = rate / (1.0 - rate)
            # at this rate the iterations left cannot reach tol: fail now, not after them
            # (a kink of a limiter inside the step does this)
            if eta * err * rate ** (self.max_iter - 1 - it) > 1.0:
                return False, eta
        # converged when the estimated error left, eta * |dZ|, is within tol
        # (Hairer & Wanner IV.8 (8.10)); eta of the first iteration from the last step
        if eta * err <= 1.0:
            self.stats["steps"] += 1
            self._count_iterations(it + 1)
            self._eta = max(eta, 1e-2) ** 0.8
            return True, eta
        return None, eta


# Newton's tolerance of a BDF2 step (relative to 1 + |x|): a thousandth of the truncation error
# it makes at 20 ms (about 1e-5 pu on ieee39's speeds); Radau's 1e-10 would buy nothing here
BDF2_NEWTON_TOLERANCE = 1e-8


class Bdf2Stepper(RadauStepper):
    """Advance M x' = f(x) by fixed steps of the two-step backward differentiation formula

        M (x1 - 4/3 x0 + 1/3 x_-1) = 2/3 h f(x1)   (BDF2: order 2, L-stable),

    its first step, and the first after an event or a new h, from x_-1 = x0 - h x0' (an Euler
    step back). The algebraic rows (zero mass) hold at each step's end, 0 = f(x1). Newton
    starts from the parabola through the last three step ends, and its kept factors are
    turned by the plant's common rotation when a ``Corotation`` is given.
    Simplified Newton with the one real matrix 3/(2h) M - J, and RadauStepper's rules
    for refreshing its factors, retrying and halving a failed step. One factorisation and
    one solve an iteration against Radau's real and complex pair: the choice for a
    quasi-static network on a large grid (``[control] phasor_integrator``). L-stable, like
    Radau, it damps what is too fast for the step (an exciter loop's tens of Hz) instead of
    ringing with it, which the trapezoidal rule does.
    """

    def __init__(self, rhs: Rhs, jac: Jac, n: int, tol: float | None = None, **options):
        super().__init__(rhs, jac, n, tol=BDF2_NEWTON_TOLERANCE if tol is None else tol,
                         **options)
        self._older: np.ndarray | None = None  # x at the start of the step before the last

    def _solvers_for(self, J, h: float) -> tuple:
        """The solve of BDF2's one matrix 3/(2h) M - J."""
        shift = 1.5 / h
        if self.dense:
            Jd = J.toarray() if sp.issparse(J) else np.asarray(J)
            return (np.linalg.inv(shift * self._mass_matrix() - Jd).__matmul__,)
        J = sp.csc_matrix(J)
        if self.sparse_solver is not None:
            return (self.sparse_solver.single(J, self.mass[:, 0], shift),)
        return (sparse_lu(shift * self._mass_matrix() - J, self.ordering).solve,)

    def end_derivative(self) -> np.ndarray | None:
        """f(x(t + h)) of the last step (its last Newton evaluation, to the tolerance)."""
        return None if self._z_prev is None else self._f_end

    def _end_state(self, x: np.ndarray, x1: np.ndarray) -> np.ndarray:
        return x1

    def _newton_start(self, t: float, x: np.ndarray, h: float) -> tuple[np.ndarray, tuple]:
        """The predictor of x(t + h), and (history, end time, error scale) for ``_newton``."""
        mass = None if self.mass is None else self.mass[:, 0]
        t1 = np.array([t + RADAU_C_INSIDE[2] * h])  # the step's end, just inside it
        before = self._z_prev  # x at the start of the last step (same h), or None
        older = None  # x at the start of the step before it (same h), or None
        if before is None or before.shape != x.shape:
            # no last step: start from x - h x'(t) on the differential rows (an Euler step
            # back; the algebraic rows have no history), the same matrix for every step
            t0 = np.array([t + (1.0 - RADAU_C_INSIDE[2]) * h])  # the start, just inside
            slope = self.rhs(t, x[:, None], t0)[:, 0]
            self.stats["rhs_calls"] += 1
            if mass is not None:
                slope = np.divide(slope, mass, out=np.zeros_like(x), where=mass != 0.0)
            before = x - h * slope
        elif self._older is not None and self._older.shape == x.shape:
            older = self._older
        # BDF2: M x1 - (4/3 M x0 - 1/3 M x_-1) = 2/3 h f(x1)
        history = (4.0 * x - before) / 3.0
        if mass is not None:
            history = mass * history
        # predictor: the parabola through the last three step ends, extrapolated (the line
        # through the last two while fewer are held): its error is third order in h where the
        # line's is second, which on ACTIVSg2000 leaves 2 iterations a step, not 2-3, and
        # slower-aging factors (2 269 -> 1 982 iterations, 34 -> 6 factorisations in 1 000)
        x1 = 2.0 * x - before if older is None else 3.0 * (x - before) + older
        return x1, (history, t1, 1.0 / (self.tol * (1.0 + np.abs(x))))

    def _newton(self, t: float, x: np.ndarray, h: float, x1: np.ndarray, setting: tuple
                ) -> np.ndarray:
        """Simplified Newton on x(t + h) from x1; _StalledError with where it got to."""
        history, t1, inv_scale = setting
        scale = 1.5 / h  # the residual over 2/3 h: its Newton matrix is 3/(2h) M - J
        (solve,) = self._step_solvers
        mass = None if self.mass is None else self.mass[:, 0]
        prev = np.inf
        eta = self._eta
        for it in range(self.max_iter):
            f1 = self.rhs(t, x1[:, None], t1)[:, 0]
            self.stats["rhs_calls"] += 1
            lhs = x1 if mass is None else mass * x1
            dx = solve(scale * (history - lhs) + f1)
            x1 = x1 + dx
            self.stats["newton_iterations"] += 1
            err = float(np.max(np.abs(dx) * inv_scale))
            verdict, eta = self._verdict(it, err, prev, eta)
            if verdict is False:
                break
            if verdict:
                self._older = self._z_prev  # None when the last step was not of this h
                self._z_prev, self._z_h, self._f_end = x.copy(), h, f1
                return x1
            prev = err
        raise _StalledError(x1, "Newton iteration of the BDF2 step did not converge")


class _StalledError(ConvergenceError):
    """A Newton iteration that stopped short, with where it got to (Radau's stages or BDF2's
    end state)."""

    def __init__(self, x1: np.ndarray, text: str):
        super().__init__(text)
        self.x1 = x1
