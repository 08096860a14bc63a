"""Physics of the plant: equilibrium, Jacobian, accuracy against scipy, energy balance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_sim.energy import energy_balance
from plant_sim.measure import load_powers
from plant_sim.model import build_plant, dense_jacobian, jacobian, rhs
from plant_sim.powerflow import admittance_matrix, solve_power_flow
from plant_sim.simulator import PlantSimulator
from topology import load_case
from topology.load import build_case

CASES = ["five_bus", "kundur_two_area"]


@pytest.fixture(scope="module", params=CASES)
def case(request):
    return load_case(request.param)


def _quiet(case):
    """The case with its scenario emptied (no disturbance)."""
    raw = dict(case.raw)
    raw["scenario"] = {"duration_s": 30.0}
    return build_case(raw, case.source)


def test_power_flow_balances(case):
    op = solve_power_flow(case)
    Y = admittance_matrix(case)
    s_inj = op.v * np.conj(Y @ op.v)
    load = np.zeros(len(op.v), complex)
    np.add.at(load, case.loads.bus, case.loads.p + 1j * case.loads.q)
    res = np.zeros(len(op.v), complex)
    np.add.at(res, case.res.bus, case.res.p + 1j * case.res.q)
    assert np.allclose(op.s_gen_bus - load + res, s_inj, atol=1e-10)
    assert np.allclose(np.abs(op.v[case.gens.bus]), case.gens.v_set, atol=1e-10)


def test_initial_state_is_equilibrium(case):
    p, x0 = build_plant(case)
    f = rhs(p, x0, np.zeros(case.gens.n), np.ones(case.loads.n), np.ones(case.res.n))
    assert np.max(np.abs(f)) < 1e-7


def test_analytic_jacobian_matches_finite_differences(case):
    p, x0 = build_plant(case)
    rng = np.random.default_rng(1)
    x = x0 + 1e-3 * rng.standard_normal(p.n)
    s, m = 1.1 * np.ones(case.loads.n), 0.9 * np.ones(case.res.n)
    u = np.zeros(case.gens.n)
    J = jacobian(p, x, s, m).toarray()
    eps = 1e-6
    E = np.eye(p.n) * eps
    Jn = (rhs(p, x[:, None] + E, u, s, m) - rhs(p, x[:, None] - E, u, s, m)) / (2 * eps)
    assert np.max(np.abs(J - Jn)) < 1e-5 * max(1.0, np.max(np.abs(J)))


def test_dense_jacobian_is_the_sparse_one_entry_for_entry(case):
    """The dense Jacobian a small plant's stepper uses holds the same numbers as the
    sparse one, bit for bit, at the states of a run whose units ramp at their limits
    (E-AGC's inputs pushed well past them) and with every governor input reversed."""
    sim = PlantSimulator(case)
    p = sim.plant
    assert p.dense
    ls, rs = 1.1 * np.ones(case.loads.n), 0.9 * np.ones(case.res.n)
    u = np.linspace(-0.2, 0.2, case.gens.n)
    for _ in range(40):
        sim.advance(u, 0.02)
        for uk in (u, -u, np.zeros(case.gens.n)):
            J = jacobian(p, sim.x, ls, rs, uk).toarray()
            assert np.array_equal(dense_jacobian(p, sim.x, ls, rs, uk), J)


def test_undisturbed_run_does_not_drift(case):
    sim = PlantSimulator(_quiet(case))
    u = np.zeros(case.gens.n)
    worst = 0.0
    for _ in range(int(30.0 / 0.02)):
        sim.advance(u, 0.02)
        worst = max(worst, np.max(np.abs(sim.x[sim.plant.lay.omega] - 1.0)))
    assert worst < 1e-6


def test_fixed_step_matches_radau_reference():
    """five_bus, +10 % load step at 1 s: omega within 1e-5 pu of solve_ivp Radau (rtol 1e-9) over 20 s."""
    case = load_case("five_bus")
    period, T = case.control["component_period_s"], 20.0
    sim = PlantSimulator(case)
    p = sim.plant
    u = np.zeros(case.gens.n)
    n = round(T / period)
    ours = np.empty((n, case.gens.n))
    for k in range(n):
        sim.advance(u, period)
        ours[k] = sim.x[p.lay.omega]

    f, jac = sim.ode_functions(u)

    te = period * np.arange(1, n + 1)
    t_step = case.scenario.events[0].t
    a = solve_ivp(f, (0, t_step), sim.x0, method="Radau", rtol=1e-9, atol=1e-11, jac=jac,
                  t_eval=te[te <= t_step])
    b = solve_ivp(f, (t_step, T), a.y[:, -1], method="Radau", rtol=1e-9, atol=1e-11, jac=jac,
                  t_eval=te[te > t_step])
    ref = np.hstack([a.y, b.y])[p.lay.omega].T
    assert a.success and b.success
    assert np.max(np.abs(ref - 1.0)) > 1e-3  # the step really moved the frequency
    assert np.max(np.abs(ours - ref)) < 1e-5


@pytest.mark.parametrize("control", ["primary", "eagc"])
def test_energy_balance_every_sample(closed_loop, case, control):
    res = closed_loop(case.name, control, 20.0)
    assert len(res.traj["energy_residual"]) == round(20.0 / 0.02) + 1
    assert np.max(np.abs(res.traj["energy_residual"])) < 1e-6


def test_energy_balance_terms_not_trivial(case):
    """The stored-energy term is what closes the balance during a transient."""
    sim = PlantSimulator(case)
    sim.advance(np.zeros(case.gens.n), case.scenario.events[0].t + 0.04)
    eb = energy_balance(sim.plant, sim.x, sim.derivative(np.zeros(case.gens.n)))
    assert abs(eb.stored_rate) > 1e-4
    assert abs(eb.residual) < 1e-9
    assert eb.loads == pytest.approx(np.sum(load_powers(sim.plant, sim.x)))


def test_line_trip_redistributes_flow():
    case = load_case("five_bus")
    raw = dict(case.raw)
    raw["scenario"] = {"duration_s": 5.0, "event": [{"kind": "line_trip", "t": 1.0, "line": "T3-4"}]}
    sim = PlantSimulator(build_case(raw, case.source))
    lay = sim.plant.lay
    trip = case.lines.ids.index("T3-4")
    for _ in range(150):
        sim.advance(np.zeros(case.gens.n), 0.02)
    assert not sim.plant.line_on[trip]
    assert sim.x[lay.il_d.start + trip] == 0.0
    assert np.all(np.abs(sim.x[lay.omega] - 1) < 0.05)  # stays synchronised


def test_radau_predictor_extrapolates_a_cubic_exactly():
    """The stage predictor (the last step's collocation polynomial) is exact for any cubic."""
    from plant_sim.integrate import RADAU_C, RADAU_EXTRAPOLATE

    coef = np.array([[0.3, -1.2, 0.7, 2.5], [1.0, 0.0, -0.4, 0.1]])  # two states, t^0..t^3
    def x(t: float) -> np.ndarray:
        return coef @ (t ** np.arange(4))
    t0, h = 0.37, 0.02
    last = np.stack([x(t0 + c * h) - x(t0) for c in RADAU_C], axis=1)
    nxt = np.stack([x(t0 + h + c * h) - x(t0 + h) for c in RADAU_C], axis=1)
    pred = last @ RADAU_EXTRAPOLATE.T - last[:, 2:3]
    assert np.max(np.abs(pred - nxt)) < 1e-13
    assert np.max(np.abs(last - nxt)) > 1e-3  # the old guess (same increments) is not


@pytest.mark.parametrize("dense", [True, False])
def test_radau_eigenbasis_solve_equals_the_full_stage_system(dense):
    """The real and complex n x n solves give the Newton increment of the 3n x 3n system
    (I - h A kron J) dZ = -(Z - h F A^T), dense inverses and sparse LU alike."""
    from plant_sim.integrate import RADAU_A, RadauStepper

    sim = PlantSimulator(load_case("five_bus"))
    n, h = sim.plant.n, 0.02
    J = sim._jac(0.0, sim.x)  # dense for this small plant (dense_jacobian)
    assert isinstance(J, np.ndarray)
    stepper = RadauStepper(sim._rhs, sim._jac, n, dense=dense)
    stepper._factor(0.0, sim.x, h)
    rng = np.random.default_rng(3)
    F, Z = rng.normal(size=(n, 3)), 1e-3 * rng.normal(size=(n, 3))
    full = np.eye(3 * n) - h * np.kron(RADAU_A, J)
    expected = np.linalg.solve(full, -(Z - h * F @ RADAU_A.T).T.reshape(-1)).reshape(3, n).T
    got = stepper.increment(F, Z, h)
    assert np.max(np.abs(got - expected)) < 1e-12 * np.max(np.abs(expected))


def test_radau_newton_converges_in_few_iterations():
    """With the extrapolated predictor and the rate-based stop, a closed-loop-like run (inputs
    changing every tick) needs at most 4 simplified-Newton iterations per step on average."""
    sim = PlantSimulator(load_case("five_bus"))
    for k in range(500):
        sim.advance(np.full(sim.case.gens.n, 1e-3 * np.sin(k / 25)), 0.02)
    st = sim.stepper.stats
    assert st["newton_iterations"] / st["steps"] <= 4.0


@pytest.mark.parametrize("control", ["eagc", "agc"])
def test_tie_goes_out_when_the_areas_act_and_grid_records_it_every_tick(control):
    from plant_sim.logic import PlantLogic
    from topology.periods import periods_of
    from wire.protocol import Keys

    case = load_case("five_bus")
    keys, per = Keys("t"), periods_of(case)
    plant = PlantLogic(case, keys, control)
    u = np.full(case.gens.n, 2e-3)
    sent_at = []
    for k in range(per.agc + 1):
        local = {o.key: o for o in plant.local(k)}
        (grid,) = plant.monitor(k)
        for a in case.areas.ids:
            tie = local.get(keys.tie(str(a)))
            assert (tie is not None) == per.sends_commands(k, control)
            if tie is not None:
                assert tie.val["tie_export"] == grid.val[f"tie_export:{a}"]
                assert tie.val["freq"] == grid.val[f"freq:{a}"]
        sent_at += [k] if keys.tie("1") in local else []
        plant.apply({}, k)
        plant.u[:] = u
        plant.advance()
    assert sent_at[:3] == [0, per.area, 2 * per.area] and per.agc in sent_at
    assert len(sent_at) < per.agc // 2  # most ticks send no tie


def test_network_derivative_is_the_network_rows_of_the_rhs(case):
    """The energy balance's dx/dt from the last step's end slope equals rhs(x) on the rows it
    reads (i_G, line currents, bus voltages) to the Newton tolerance, through a load step; a
    line trip (the plant changed after the step) falls back to the rhs itself."""
    sim = PlantSimulator(case)
    lay = sim.plant.lay
    rows = np.r_[lay.ig_d.start:lay.ig_q.stop, lay.il_d.start:lay.il_q.stop,
                 lay.v_d.start:lay.v_q.stop]
    u = np.zeros(case.gens.n)
    assert np.array_equal(sim.network_derivative(u), sim.derivative(u))  # no step yet
    worst = 0.0
    for k in range(120):  # across the case's first event
        u = u + 1e-4 * np.sin(0.3 * k + np.arange(case.gens.n))
        sim.advance(u, 0.02)
        exact = sim.derivative(u)[rows]
        worst = max(worst, np.abs(sim.network_derivative(u)[rows] - exact).max()
                    / (1.0 + np.abs(exact).max()))
        assert abs(energy_balance(sim.plant, sim.x, sim.network_derivative(u)).residual) < 1e-6
    assert 0.0 < worst < 1e-5
    sim.stepper.invalidate()  # what a line trip does: nothing held to read
    assert np.array_equal(sim.network_derivative(u), sim.derivative(u))
