"""The linearised plant's slow subsystem, the network's fast time scale separated exactly.

Order the states as s (machines, turbines, exciters, load lags: the phasor network's
differential states) and f (the network's, ``plant_sim.phasor.NETWORK_BLOCKS``):

    s' = A_ss s + A_sf f + B_s u,        y = C_s s + C_f f,
    f' = A_fs s + A_ff f + B_f u         (phasor network: 0 = A_fs s + A_ff f + B_f u).

Phasor network: f is eliminated, f = -A_ff^-1 (A_fs s + B_f u) (the Schur complement of
``plant_sim.phasor.reduce``, here with a sparse factorisation of A_ff).

Dynamic network: the change of variables eta = f - L s with L solving the Riccati equation
A_fs + A_ff L - L A_ss - L A_sf L = 0 makes the network's dynamics independent of the
machines' (Kokotovic's decoupling of two time scales):

    s'   = A_slow s + A_sf eta + B_s u,    A_slow = A_ss + A_sf L,
    eta' = A_fast eta + B_eta u,           A_fast = A_ff - L A_sf,  B_eta = B_f - L B_s,

and xi = s - H eta with A_slow H - H A_fast + A_sf = 0 removes the last coupling. The
eigenvalues of A_slow are exactly the plant's slow ones; the slow modes' input is
B_s - H B_eta, their output C_s + C_f L; the fast subsystem's d.c. gain is
-(C_f + (C_s + C_f L) H) A_fast^-1 B_eta. L is found by the fixed point
L <- A_ff^-1 (L A_slow(L) - A_fs) from -A_ff^-1 A_fs, and H B_eta by its series
sum_k A_slow^k A_sf A_fast^-(k+1) B_eta: both contract by about |lambda_slow| / |lambda_fast|
(the network's modes sit at hundreds of Hz, the machines' below a few), and neither is
formed as a matrix of the network's size squared. A_fast^-1 is applied through the sparse
factors of A_ff (Woodbury: A_fast is A_ff less a rank-n_s term).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

CONTRACTION_TOL = 1e-13  # relative size of the last term of L's fixed point and H's series
MAX_TERMS = 200  # more terms than this: the time scales are not separated
GROWING_MAX = 3  # as many iterations in a row growing: not contracting


class TimescaleError(ValueError):
    """The network is not fast enough against the machines for the decoupling to converge."""


@dataclass(frozen=True)
class SlowSubsystem:
    """x_s' = A x_s + B u, y = C x_s + D u: the plant's slow part and its fast part's d.c. gain
    (phasor network: the network's direct feedthrough)."""

    A: np.ndarray  # (n_s, n_s)
    B: np.ndarray  # (n_s, n_in)
    C: np.ndarray  # (n_y, n_s)
    D: np.ndarray  # (n_y, n_in)
    slow: np.ndarray  # indices of the slow states in the plant's state vector
    # smallest |eigenvalue| of A_fast, 1/s (inf for the phasor network)
    fast_floor: float = float("inf")


def slow_subsystem(J: sp.spmatrix, B: np.ndarray, C: np.ndarray, fast: np.ndarray,
                   algebraic: bool, progress: Callable[[str], None] | None = None
                   ) -> SlowSubsystem:
    """The slow subsystem of x' = J x + B u, y = C x (``algebraic``: the ``fast`` states'
    rows are constraints 0 = ..., the phasor network), by the module's construction."""
    n = J.shape[0]
    slow = np.setdiff1d(np.arange(n), fast)
    J = sp.csr_matrix(J)
    A_ss = J[slow][:, slow].toarray()
    A_sf = J[slow][:, fast].tocsr()
    A_fs = J[fast][:, slow].toarray()
    lu = spla.splu(J[fast][:, fast].tocsc())
    B_s, B_f = B[slow], B[fast]
    C_s, C_f = C[:, slow], C[:, fast]
    say = progress or (lambda text: None)
    L = -lu.solve(A_fs)  # f = L s on the slow manifold (exact for the phasor network)
    if algebraic:
        X = lu.solve(B_f)
        return SlowSubsystem(A_ss + A_sf @ L, B_s - A_sf @ X, C_s + C_f @ L, -C_f @ X, slow)
    terms, growing, change = 0, 0, np.inf
    for terms in range(1, MAX_TERMS + 1):
        A_slow = A_ss + A_sf @ L
        with np.errstate(all="ignore"):
            L_next = lu.solve(L @ A_slow - A_fs)
            last, change = change, np.abs(L_next - L).max() / max(np.abs(L_next).max(), 1e-300)
        L = L_next
        say(f"time scales: L, iteration {terms}, change {change:.1e}")
        if change < CONTRACTION_TOL:
            break
        growing = growing + 1 if change >= last else 0
        if not np.isfinite(change) or growing >= GROWING_MAX:
            break
    if not change < CONTRACTION_TOL:
        raise TimescaleError(f"the network's time scale is not separated from the machines' "
                             f"(L's fixed point changing by {change:.1e} after {terms} "
                             "iterations, not contracting)")
    A_slow = A_ss + A_sf @ L
    # A_fast^-1 by Woodbury: A_fast = A_ff - L A_sf
    M = lu.solve(L)
    cap = la.lu_factor(np.eye(len(slow)) - A_sf @ M)

    def fast_solve(Y: np.ndarray) -> np.ndarray:
        X = lu.solve(Y)
        return X + M @ la.lu_solve(cap, A_sf @ X)

    B_eta = B_f - L @ B_s
    Z0 = Z = fast_solve(B_eta)  # A_fast^-(k+1) B_eta, k = 0 first
    head = A_sf @ Z
    tail = np.zeros_like(head)  # sum_k A_slow^k A_sf A_fast^-(k+2) B_eta
    power = np.eye(len(slow))
    for k in range(MAX_TERMS):
        Z = fast_solve(Z)
        term = power @ (A_sf @ Z)
        tail += term
        size = np.abs(term).max() / max(np.abs(tail).max(), 1e-300)
        say(f"time scales: H B, term {k + 1}, size {size:.1e}")
        if size < CONTRACTION_TOL:
            break
        power = A_slow @ power
    else:
        raise TimescaleError(f"the network's time scale is not separated from the machines' "
                             f"(H's series still at {size:.1e} after {MAX_TERMS} terms)")
    H_B = head + A_slow @ tail  # H B_eta
    C_slow = C_s + C_f @ L
    D = -C_f @ Z0 - C_slow @ tail  # -(C_f + C_slow H) A_fast^-1 B_eta
    floor = _fast_floor(fast_solve, len(fast))
    return SlowSubsystem(A_slow, B_s - H_B, C_slow, D, slow, floor)


def _fast_floor(fast_solve: Callable[[np.ndarray], np.ndarray], n_fast: int) -> float:
    """The smallest |eigenvalue| of A_fast: 1 / the largest of A_fast^-1 (ARPACK)."""
    op = spla.LinearOperator((n_fast, n_fast), dtype=float,
                             matvec=lambda x: fast_solve(x.reshape(-1, 1)).ravel())
    nu = spla.eigs(op, k=min(4, n_fast - 2), which="LM", tol=1e-8,
                   return_eigenvectors=False)
    return float(1.0 / np.abs(nu).max())
