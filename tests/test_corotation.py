"""The co-rotated simplified Newton (plant_sim.integrate.Corotation): the plant is equivariant
under a common rotation of its dq pairs and rotor angles, so factors made at x_f, turned,
solve the Newton matrix of the rotated state exactly; and a run whose frequency sits off
nominal needs fewer iterations and factorisations with them, to the same answer."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from plant_sim.integrate import Corotation
from plant_sim.phasor import with_network
from plant_sim.simulator import PlantSimulator
from topology import load_case


def _rotation(corotation: Corotation, n: int, theta: float) -> sp.csr_matrix:
    """P(theta) as a sparse matrix, built pair by pair (independently of ``turned``)."""
    c, s = np.cos(theta), np.sin(theta)
    rows, cols, vals = list(range(n)), list(range(n)), [1.0] * n
    for block, m in corotation.pairs:
        for i in range(m):
            d, q = block.start + i, block.start + m + i
            vals[d], vals[q] = c, c
            rows += [d, q]
            cols += [q, d]
            vals += [-s, s]
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def _rotated_state(corotation: Corotation, P, x: np.ndarray, theta: float) -> np.ndarray:
    xr = P @ x
    xr[corotation.angles] += theta
    return xr


@pytest.mark.parametrize("name,network", [("five_bus", "dynamic"), ("ieee39", "dynamic"),
                                          ("ieee39", "phasor"), ("kundur_two_area", "phasor")])
def test_plant_is_equivariant_under_a_common_rotation(name, network):
    """f(g(x)) = P f(x) and J(g(x)) = P J(x) P^T, g turning every pair by theta and every rotor
    angle by theta: the premise of turning old factors (a mistaken sign or a missed pair
    breaks it by the Jacobian's own size)."""
    case = with_network(load_case(name), network)
    case.control["phasor_integrator" if network == "phasor" else "plant_integrator"] = "bdf2"
    sim = PlantSimulator(case)
    for _ in range(10):
        sim.advance(np.full(sim.case.gens.n, 0.01), 0.02)
    rot = sim.stepper.corotation
    x, t, theta = sim.x.copy(), sim.t, 0.3
    P = _rotation(rot, len(x), theta)
    xr = _rotated_state(rot, P, x, theta)
    ts = np.array([t + 1e-9])
    f0, f1 = sim._rhs(t, x[:, None], ts)[:, 0], sim._rhs(t, xr[:, None], ts)[:, 0]
    J0, J1 = sp.csr_matrix(sim._jac(t, x)), sp.csr_matrix(sim._jac(t, xr))
    scale = abs(J0).max()
    assert abs(J1 - J0).max() > 1e-3 * scale  # the rotation does change J
    assert abs(J1 - P @ J0 @ P.T).max() < 1e-12 * scale
    assert np.max(np.abs(f1 - P @ f0)) < 1e-12 * scale * (1 + np.max(np.abs(x)))


@pytest.mark.parametrize("integrator", ["radau", "bdf2"])
def test_turned_factors_solve_the_rotated_newton_matrix(integrator):
    """The stepper's turned solves at a rotated state equal a direct solve of that state's
    Newton matrices (both of Radau's, BDF2's one), sparse and branch-eliminated."""
    case = with_network(load_case("ieee39"), "phasor")
    case.control["phasor_integrator"] = integrator
    sim = PlantSimulator(case)
    st, h, theta = sim.stepper, 0.02, 0.25
    if st.corotation is None:  # Radau's steps are not turned by default; its solves can be
        st.corotation = Corotation(*sim.plant.lay.corotating_rows())
    x = sim.x.copy()
    st._factor(0.0, x, h)
    P = _rotation(st.corotation, len(x), theta)
    xr = _rotated_state(st.corotation, P, x, theta)
    st._turn_solvers(xr)
    M = sp.diags(st.mass[:, 0])
    J = sp.csc_matrix(sim._jac(0.0, xr))
    if integrator == "radau":
        from plant_sim.integrate import RADAU_GAMMA, RADAU_MU

        shifts = [RADAU_GAMMA / h, RADAU_MU / h]
    else:
        shifts = [1.5 / h]
    rng = np.random.default_rng(5)
    for shift, solve in zip(shifts, st._step_solvers, strict=True):
        r = rng.normal(size=len(x)) + (1j * rng.normal(size=len(x)) if np.iscomplex(shift)
                                       else 0.0)
        A = (shift * M - J).astype(complex if np.iscomplex(shift) else float)
        y = solve(r)
        assert np.max(np.abs(A @ y - r)) < 1e-9 * np.max(np.abs(r))
    # without the turn the old factors are off by the rotation's change of J
    st.corotation, saved = None, st.corotation
    st._turn_solvers(xr)
    y = st._step_solvers[0](r.real)
    assert np.max(np.abs((shifts[0].real * M - J) @ y - r.real)) > 1e-4 * np.max(np.abs(r))
    st.corotation = saved


def _invariants(lay, x: np.ndarray) -> dict[str, np.ndarray]:
    """What a common rotation leaves alone: speeds, powers, angles against their mean, voltage
    and current magnitudes (the common angle itself is a neutral mode: nothing restores it)."""
    delta = x[lay.delta]
    return {"omega": x[lay.omega], "p_m": x[lay.p_m], "angle": delta - delta.mean(),
            "|v|": np.hypot(x[lay.v_d], x[lay.v_q]), "|i_line|": np.hypot(x[lay.il_d], x[lay.il_q])}


def test_corotation_saves_iterations_and_keeps_the_answer():
    """ieee39 on the phasor network with BDF2, a governor input that holds the frequency off
    nominal (1.4 Hz over: the whole plant turns against the frame): co-rotated factors take far fewer
    Newton iterations and factorisations than the factors as made, and end, in every
    quantity a rotation leaves alone, within a fifth of BDF2's own error (against Radau) of
    BDF2 solved to 1e-13 with fresh factors each step."""
    runs = {}
    for key in ("turned", "as made", "converged", "radau"):
        case = with_network(load_case("ieee39"), "phasor")
        case.control["phasor_integrator"] = "radau" if key == "radau" else "bdf2"
        sim = PlantSimulator(case)
        if key in ("as made", "converged"):
            sim.stepper.corotation = None
        if key == "converged":
            sim.stepper.tol, sim.stepper.refresh_cost = 1e-13, 0
        u = np.full(case.gens.n, 0.02)
        for _ in range(300):
            sim.advance(u, 0.02)
        runs[key] = _invariants(sim.plant.lay, sim.x), dict(sim.stepper.stats)
    assert np.abs(runs["radau"][0]["omega"] - 1.0).min() > 5e-3  # off nominal
    (turned, on), (_, off) = runs["turned"], runs["as made"]
    assert on["newton_iterations"] < 0.6 * off["newton_iterations"]
    assert on["factorisations"] < 0.2 * off["factorisations"]
    converged, radau = runs["converged"][0], runs["radau"][0]
    for name, value in turned.items():
        method_error = np.max(np.abs(converged[name] - radau[name]))
        assert np.max(np.abs(value - converged[name])) < 0.2 * method_error, name


@pytest.mark.parametrize("turned", [True, False])
def test_a_stall_with_old_factors_refactors_where_newton_got_to_when_turned(turned):
    """A stall with factors from before the step: turned factors do not age with the plant's
    rotation, so the stall is a kink and the step goes on with factors made where Newton got
    to; factors as made are refreshed at the step's start first (they may just be old)."""
    from plant_sim.integrate import _StalledError

    case = with_network(load_case("ieee39"), "phasor")
    case.control["phasor_integrator"] = "bdf2"
    sim = PlantSimulator(case)
    st = sim.stepper
    if not turned:
        st.corotation = None
    u = np.zeros(case.gens.n)
    for _ in range(5):
        sim.advance(u, 0.02)
    assert st._factor_age > 0
    made_at, real_factor, real_newton, calls = [], st._factor, st._newton, []

    def factor(t, x, h):
        made_at.append(x.copy())
        real_factor(t, x, h)

    def newton(t, x, h, x1, setting):
        calls.append(1)
        if len(calls) == 1:  # the first attempt stalls, a little off where it started
            raise _StalledError(x1 + 1e-7, "stalled")
        return real_newton(t, x, h, x1, setting)

    st._factor, st._newton = factor, newton
    x0, stalls = sim.x.copy(), st.stats["stalls_refactored"]
    sim.advance(u, 0.02)
    assert len(made_at) == 1 and st.stats["steps"] == 6  # one refresh, no halving
    at_start = np.array_equal(made_at[0], x0)
    assert at_start != turned
    assert st.stats["stalls_refactored"] == stalls + turned
