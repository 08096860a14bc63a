"""The slow subsystem of plant_sim.timescales against the dense analysis it replaces for
large plants: the same slow modes, the same transfer functions, the same delay margins."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from eagc.margins import LINKS, DiscretePlant, delay_margin, discrete_plant, spectral_radius
from plant_sim.phasor import with_network
from plant_sim.timescales import TimescaleError, slow_subsystem
from topology import load_case
from topology.load import with_control_mode
from topology.periods import periods_of


def _two_scales(n_s: int, n_f: int, fast: float, seed: int = 1):
    """A random plant: slow states about 1/s, fast ones about ``fast``/s, coupled both ways."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n_s + n_f, n_s + n_f))
    A[:n_s, :n_s] -= 3 * np.eye(n_s)
    A[n_s:, n_s:] = fast * (rng.normal(size=(n_f, n_f)) / np.sqrt(n_f) - 2 * np.eye(n_f))
    return A, rng.normal(size=(n_s + n_f, 3)), rng.normal(size=(2, n_s + n_f))


def test_slow_subsystem_has_the_slow_eigenvalues_and_the_whole_dc_gain():
    """Exactly: the slow subsystem's eigenvalues are the n_s slowest of the whole, and its
    d.c. gain plus the fast part's is the whole plant's, -C A^-1 B."""
    n_s, n_f = 12, 60
    A, B, C = _two_scales(n_s, n_f, fast=200.0)
    sub = slow_subsystem(sp.csr_matrix(A), B, C, np.arange(n_s, n_s + n_f), algebraic=False)
    whole = np.linalg.eigvals(A)
    slowest = whole[np.argsort(np.abs(whole))[:n_s]]
    assert np.allclose(np.sort_complex(np.linalg.eigvals(sub.A)), np.sort_complex(slowest),
                       rtol=1e-10, atol=1e-10)
    dc_whole = -C @ np.linalg.solve(A, B)
    dc_parts = -sub.C @ np.linalg.solve(sub.A, sub.B) + sub.D
    assert np.allclose(dc_parts, dc_whole, rtol=1e-9, atol=1e-12)
    assert sub.fast_floor == pytest.approx(np.abs(whole).take(np.argsort(np.abs(whole))[n_s]),
                                           rel=1e-6)


def test_slow_subsystem_of_a_constraint_is_the_schur_complement():
    """Algebraic fast states: the slow subsystem is the Schur complement, no fast dynamics."""
    n_s, n_f = 8, 30
    A, B, C = _two_scales(n_s, n_f, fast=5.0, seed=3)
    s, f = np.arange(n_s), np.arange(n_s, n_s + n_f)
    sub = slow_subsystem(sp.csr_matrix(A), B, C, f, algebraic=True)
    X = np.linalg.solve(A[np.ix_(f, f)], A[np.ix_(f, s)])
    assert np.allclose(sub.A, A[np.ix_(s, s)] - A[np.ix_(s, f)] @ X, atol=1e-12)
    assert np.allclose(sub.D, -C[:, f] @ np.linalg.solve(A[np.ix_(f, f)], B[f]), atol=1e-12)


def test_time_scales_that_are_not_separated_are_refused():
    """Fast states as slow as the slow ones: no decoupling, said, not a wrong answer."""
    A, B, C = _two_scales(10, 40, fast=1.0, seed=2)
    with pytest.raises(TimescaleError, match="not separated"):
        slow_subsystem(sp.csr_matrix(A), B, C, np.arange(10, 50), algebraic=False)


def _transfer(p: DiscretePlant, z: complex) -> np.ndarray:
    """The discrete plant's transfer function at z (basis-free: repeated modes of identical
    units have no residues of their own, their sum does)."""
    return (p.C @ (p.gamma / (z - p.mu)[:, None])).real + p.D_fast / z


@pytest.mark.parametrize("case,network", [("ieee39", "dynamic"), ("ieee39", "phasor"),
                                          ("kundur_two_area", "dynamic")])
def test_sparse_discrete_plant_equals_the_dense_one(case, network):
    """The large-plant path, forced onto shipped cases: the kept modes within 1e-8, the
    transfer functions within 1e-6, the spectral radius with delays within 1e-8, and the
    delay margin of every link to the tick."""
    c = with_control_mode(with_network(load_case(case), network), "eagc")
    tick = periods_of(c).tick
    dense, sparse = discrete_plant(c, tick, sparse=False), discrete_plant(c, tick, sparse=True)
    assert len(sparse.mu) == len(dense.mu)
    assert np.allclose(np.sort_complex(sparse.lam), np.sort_complex(dense.lam),
                       rtol=1e-8, atol=1e-8)
    # the dense path's own error: its slowest network-side modes' residues are off by up to
    # 3.4e-7 against inverse iteration on the whole Jacobian (ieee39), the sparse ones by 6e-9
    # (against the d.c. response's scale: at z = -0.5 the plant hardly answers)
    scale = np.abs(_transfer(dense, 1.0)).max()
    for z in (1.0, 0.9 + 0.3j, np.exp(0.05j), -0.5):
        assert np.abs(_transfer(sparse, z) - _transfer(dense, z)).max() <= 1e-6 * scale
    for d in (0, 7, 30):
        delays = dict.fromkeys(LINKS, d)
        assert spectral_radius(c, "eagc", delays, sparse) == pytest.approx(
            spectral_radius(c, "eagc", delays, dense), abs=1e-8)
    if network == "dynamic" and case == "ieee39":
        a, b = (delay_margin(c, "eagc", "all", 2.0, plant=p) for p in (dense, sparse))
        assert (a.stable_ticks, a.onset_ticks) == (b.stable_ticks, b.onset_ticks)


def test_the_split_directions_are_exact_eigenvectors_of_the_monodromy():
    """E-AGC's z_c / tie-integral split: M v = v exactly for each area's direction, with
    delays on every link (their registers hold copies of z_c)."""
    from eagc.margins import monodromy, sampled_loop, split_directions

    loop = sampled_loop(load_case("five_bus"), "eagc", dict.fromkeys(LINKS, 12))
    S, ties = split_directions(loop)
    M = monodromy(loop, real=True)
    assert S.shape[1] == 2 and np.abs(M @ S - S).max() < 1e-12
    assert np.all(S[ties, np.arange(2)] == -1.0)
    # the real coordinates give the complex modal loop's eigenvalues (those away from the
    # registers' zero eigenvalue, whose Jordan blocks round-off scatters)
    def outer(A):
        w = np.linalg.eigvals(A)
        return w[np.abs(w) > 0.3]

    a, b = outer(M), outer(monodromy(loop))
    assert len(a) == len(b) and np.abs(a[:, None] - b[None, :]).min(axis=1).max() < 1e-10


@pytest.mark.parametrize("control,delay", [("eagc", 0), ("eagc", 20), ("agc", 15)])
def test_a_large_loops_arpack_path_finds_the_dense_largest(monkeypatch, control, delay):
    """Forced onto five_bus, the path for loops above DENSE_MAX (ARPACK on the real
    monodromy, E-AGC's split deflated) finds the dense path's largest eigenvalues, and
    eigenvectors that are the monodromy's in the complex modal coordinates."""
    import eagc.margins as margins

    loop = margins.sampled_loop(load_case("five_bus"), control, dict.fromkeys(LINKS, delay))
    dense = margins.loop_modes(loop, k=6)
    monkeypatch.setattr(margins, "DENSE_MAX", 0)
    large = margins.loop_modes(loop, k=6)
    assert large.n_split == dense.n_split
    assert np.allclose(np.abs(large.mu[:4]), np.abs(dense.mu[:4]), rtol=1e-8)
    assert large.radius == pytest.approx(dense.radius, rel=1e-9)
    M = margins.monodromy(loop)
    v = large.vectors[:, 0]
    assert np.abs(M @ v - large.mu[0] * v).max() < 1e-7 * np.abs(v).max()
