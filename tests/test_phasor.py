"""The quasi-static (phasor) network: equilibrium, droop, agreement with the dynamic network in
the electromechanical band, Jacobian, eigen-analysis, energy, bad input, lock-step equality."""

from __future__ import annotations

import functools
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from eagc.modes import closed_loop_matrix
from eagc.outputs import summary_of
from eagc.simulate import simulate
from plant_sim.energy import energy_balance
from plant_sim.integrate import RADAU_GAMMA, RADAU_MU
from plant_sim.model import build_plant, jacobian, rhs
from plant_sim.phasor import (
    BranchEliminatedSolver,
    algebraic_states,
    consistent_network,
    differential_states,
    mass_diagonal,
    with_network,
)
from plant_sim.simulator import PlantSimulator
from topology import load_case
from topology.errors import TopologyError
from topology.load import build_case

CASES = ["five_bus", "kundur_two_area"]


def _phasor(name: str, scenario: dict | None = None):
    case = load_case(name)
    if scenario is not None:
        raw = dict(case.raw)
        raw["scenario"] = scenario
        case = build_case(raw, case.source)
    return with_network(case, "phasor")


@functools.cache
def _run(name: str, network: str, control: str, duration: float):
    return simulate(with_network(load_case(name), network), control, duration)


@pytest.mark.parametrize("name", CASES)
def test_phasor_power_flow_start_is_an_exact_equilibrium(name):
    """Every row, the network's constraints included, is zero at the power-flow state, and
    30 s without a disturbance leave the state where it was."""
    case = _phasor(name, {"duration_s": 30.0})
    p, x0 = build_plant(case)
    f = rhs(p, x0, np.zeros(case.gens.n), np.ones(case.loads.n), np.ones(case.res.n))
    assert np.max(np.abs(f)) < 1e-7
    sim = PlantSimulator(case)
    assert sim.stepper.mass is not None and sim.stepper.mass.sum() < p.n  # really a DAE
    u = np.zeros(case.gens.n)
    worst_omega = worst_x = 0.0
    for _ in range(int(30.0 / 0.02)):
        sim.advance(u, 0.02)
        worst_omega = max(worst_omega, np.max(np.abs(sim.x[p.lay.omega] - 1.0)))
        worst_x = max(worst_x, np.max(np.abs(sim.x - x0)))
    assert worst_omega < 1e-9
    assert worst_x < 1e-7


@pytest.mark.parametrize("name", CASES)
def test_phasor_primary_droop_steady_state(name):
    """df = -(dP + sum(K_t/r d)) / sum(K_t/r + D) with the phasor network (as
    tests/test_closed_loop.py checks it for the dynamic one)."""
    c = load_case(name)
    duration = {"five_bus": 60.0, "kundur_two_area": 120.0}[name]
    s = summary_of(_run(name, "phasor", "primary", duration))
    beta = np.sum(c.gens.K_t / c.gens.r + c.gens.D)
    units = c.gens.units
    band = np.sum(c.gens.K_t / c.gens.r * np.where(units.deadband_step, 0.0, units.deadband))
    expect_hz = -(s["load_change_mw"] / c.s_base_mva + band) / beta * c.f_base_hz
    df = np.array(list(s["freq_dev_final_hz"].values()))
    assert abs(expect_hz) > 0.01
    assert np.all(np.abs(df - expect_hz) < 0.05 * abs(expect_hz))


@pytest.mark.parametrize("control", ["primary", "eagc"])
def test_phasor_agrees_with_dynamic_in_the_electromechanical_band(control):
    """five_bus: the frequency nadir within 3 %, the trajectories within a few % of the
    deviation, the settled frequency equal (1e-6 pu under E-AGC, which restores it)."""
    dyn = _run("five_bus", "dynamic", control, 60.0).traj
    pha = _run("five_bus", "phasor", control, 60.0).traj
    dev_d, dev_p = dyn["omega"] - 1.0, pha["omega"] - 1.0
    nadir_d, nadir_p = dev_d.min(), dev_p.min()
    assert nadir_d < -1e-4
    assert abs(nadir_p - nadir_d) < 0.03 * abs(nadir_d)
    assert np.max(np.abs(dev_p - dev_d)) < 0.05 * abs(nadir_d)
    if control == "eagc":
        assert np.max(np.abs(pha["omega"][-1] - dyn["omega"][-1])) < 1e-6
        assert np.max(np.abs(pha["omega"][-1] - 1.0)) < 1e-6
    else:
        # droop: the settled frequencies differ (about 1 %) by exactly what the droop makes
        # of the different load change: the dynamic network's reactances are x*omega/omega_0
        # at the settled speed, the phasor network's stay at nominal frequency
        c = load_case("five_bus")
        beta = np.sum(c.gens.K_t / c.gens.r + c.gens.D)
        s_d = summary_of(_run("five_bus", "dynamic", control, 60.0))
        s_p = summary_of(_run("five_bus", "phasor", control, 60.0))
        d_load = (s_p["load_change_mw"] - s_d["load_change_mw"]) / c.s_base_mva
        diff = dev_p[-1].mean() - dev_d[-1].mean()
        assert 0 < abs(diff) < 0.02 * abs(dev_d[-1].mean())
        assert abs(diff - (-d_load / beta)) < 0.05 * abs(diff)


@pytest.mark.parametrize("name", CASES)
def test_phasor_jacobian_matches_finite_differences(name):
    """The full DAE Jacobian, and the reduced one (network eliminated) against finite
    differences of the reduced right-hand side f_d(x_d, y(x_d)) with y solved from the
    network's constraints."""
    case = _phasor(name)
    p, x0 = build_plant(case)
    rng = np.random.default_rng(3)
    s, m = 1.1 * np.ones(case.loads.n), 0.9 * np.ones(case.res.n)
    u = np.zeros(case.gens.n)
    x = consistent_network(p, x0 + 1e-3 * rng.standard_normal(p.n), u, s, m)
    alg = algebraic_states(p.lay)
    assert np.max(np.abs(rhs(p, x, u, s, m)[alg])) < 1e-8  # the constraints hold
    J = jacobian(p, x, s, m).toarray()
    eps = 1e-6
    E = np.eye(p.n) * eps
    Jn = (rhs(p, x[:, None] + E, u, s, m) - rhs(p, x[:, None] - E, u, s, m)) / (2 * eps)
    assert np.max(np.abs(J - Jn)) < 1e-5 * max(1.0, np.max(np.abs(J)))
    keep = differential_states(p.n, alg)
    Jaa, Jad = J[np.ix_(alg, alg)], J[np.ix_(alg, keep)]
    J_red = J[np.ix_(keep, keep)] - J[np.ix_(keep, alg)] @ np.linalg.solve(Jaa, Jad)

    def reduced(xd: np.ndarray) -> np.ndarray:
        y = x.copy()
        y[keep] = xd
        return rhs(p, consistent_network(p, y, u, s, m), u, s, m)[keep]

    cols = rng.choice(len(keep), size=min(12, len(keep)), replace=False)
    for k in cols:
        h = 1e-6 * max(1.0, abs(x[keep][k]))
        e = np.zeros(len(keep))
        e[k] = h
        fd = (reduced(x[keep] + e) - reduced(x[keep] - e)) / (2 * h)
        assert np.max(np.abs(fd - J_red[:, k])) < 1e-5 * max(1.0, np.max(np.abs(J_red)))


def test_branch_eliminated_solve_equals_a_factorisation_of_the_whole_matrix():
    case = _phasor("kundur_two_area")
    p, x0 = build_plant(case)
    J = sp.csc_matrix(jacobian(p, x0, np.ones(case.loads.n), np.ones(case.res.n)))
    M = sp.diags(mass_diagonal(p))
    rng = np.random.default_rng(0)
    h = 0.005
    for shift, dtype in ((RADAU_GAMMA / h, float), (RADAU_MU / h, complex)):
        K = sp.csc_matrix(shift * M - J, dtype=dtype)
        r = rng.standard_normal(p.n) + (1j * rng.standard_normal(p.n) if dtype is complex else 0)
        y = BranchEliminatedSolver(p.lay)(K, dtype)(r)
        y0 = spla.splu(K).solve(r)
        assert np.max(np.abs(K @ y - r)) < 1e-9 * np.max(np.abs(r)) * max(1.0, abs(K).max())
        assert np.max(np.abs(y - y0)) < 1e-9 * np.max(np.abs(y0))


@pytest.mark.parametrize("name", CASES)
def test_phasor_modes_keep_the_electromechanical_modes_and_lose_the_network(name):
    """The reduced closed loop has no state of the network, the electromechanical modes
    (0.2-3 Hz, rotor angles and speeds) stay within 3 % in frequency, and it is stable."""
    A_d, names_d = closed_loop_matrix(with_network(load_case(name), "dynamic"), "eagc")
    A_p, names_p = closed_loop_matrix(with_network(load_case(name), "phasor"), "eagc")
    p, _ = build_plant(load_case(name))
    assert len(names_p) == len(names_d) - len(algebraic_states(p.lay))
    assert not any(n.startswith(("i_gd", "i_gq", "v_d[", "v_q[")) for n in names_p)
    ev_d, ev_p = np.linalg.eigvals(A_d), np.linalg.eigvals(A_p)
    assert np.max(ev_p.real) < 1e-6  # stable (one zero eigenvalue: the common angle)
    assert np.max(np.abs(ev_d)) > 50 * np.max(np.abs(ev_p))  # the fast network modes went
    em_d = np.sort(ev_d[(ev_d.imag > 2 * np.pi * 0.2) & (ev_d.imag < 2 * np.pi * 3.0)].imag)
    em_p = np.sort(ev_p[(ev_p.imag > 2 * np.pi * 0.2) & (ev_p.imag < 2 * np.pi * 3.0)].imag)
    assert len(em_d) == len(em_p) >= 1
    assert np.all(np.abs(em_p - em_d) < 0.03 * em_d)


def test_phasor_energy_balance_closes_without_stored_energy():
    """After a load step the phasor network stores nothing and generation + RES = loads +
    losses to the Newton tolerance; the dynamic network needs its stored term."""
    case = _phasor("five_bus")
    sim = PlantSimulator(case)
    u = np.zeros(case.gens.n)
    sim.advance(u, case.scenario.events[0].t + 0.04)
    eb = energy_balance(sim.plant, sim.x, sim.derivative(u))
    assert eb.stored_rate == 0.0
    assert abs(eb.generation + eb.res - eb.loads) > 1e-3  # a real exchange with the losses
    assert abs(eb.residual) < 1e-8
    res = _run("five_bus", "phasor", "eagc", 60.0)
    assert np.max(np.abs(res.traj["energy_residual"])) < 1e-6


def test_bad_network_value_is_one_line(tmp_path):
    case = load_case("five_bus")
    raw = dict(case.raw)
    raw["control"] = {**raw.get("control", {}), "network": "quasi"}
    with pytest.raises(TopologyError, match="'network' must be 'dynamic' or 'phasor'"):
        build_case(raw, case.source)
    scen = tmp_path / "bad.toml"
    scen.write_text('[control]\nnetwork = "quasi"\n')
    out = subprocess.run([sys.executable, "-m", "eagc.cli", "simulate", "five_bus", "--scenario",
                          str(scen), "--out", str(tmp_path / "o"), "--quiet"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "'network' must be 'dynamic' or 'phasor'" in lines[0]
    assert "Traceback" not in out.stderr


def test_phasor_margins_match_the_dynamic_network():
    """eagc margins on the phasor network (network eliminated, its feedthrough kept): the
    sampled loop's spectral radius and the gen-area delay margin as with the dynamic one."""
    from eagc.margins import delay_margin, spectral_radius

    dyn, pha = (with_network(load_case("five_bus"), n) for n in ("dynamic", "phasor"))
    r_d = spectral_radius(dyn, "eagc", {})
    r_p = spectral_radius(pha, "eagc", {})
    assert r_p < 1.0 and abs(r_p - r_d) < 1e-3
    m_d = delay_margin(dyn, "eagc", "gen_area", max_s=0.5)
    m_p = delay_margin(pha, "eagc", "gen_area", max_s=0.5)
    assert m_d.onset_ticks is not None and m_p.onset_ticks == m_d.onset_ticks


def test_phasor_network_takes_a_series_capacitor():
    """x < 0 (series compensation) is refused by the dynamic network and taken by the phasor
    one, whose branch relation v = (r + jx) i holds for either sign: its power-flow start is
    an equilibrium and a load step settles."""
    case = load_case("five_bus")
    raw = dict(case.raw)
    raw["line"] = [dict(ln) for ln in raw["line"]]
    raw["line"][1]["x"] = -0.5 * raw["line"][1]["x"]
    comp = build_case(raw, case.source)
    with pytest.raises(TopologyError, match="series compensation"):
        build_plant(comp)
    pha = with_network(comp, "phasor")
    p, x0 = build_plant(pha)
    f = rhs(p, x0, np.zeros(pha.gens.n), np.ones(pha.loads.n), np.ones(pha.res.n))
    assert np.max(np.abs(f)) < 1e-7
    res = simulate(pha, "eagc", 30.0)
    assert np.max(np.abs(res.traj["omega"][-1] - 1.0)) < 1e-5
    assert np.min(res.traj["omega"]) < 1.0 - 1e-4


def test_phasor_line_trip_resolves_the_network_at_once():
    """After a line trip the phasor network's currents and voltages are solved again at the
    trip instant (no sample of an inconsistent network), the flow moves and the machines stay
    synchronised."""
    case = load_case("five_bus")
    raw = dict(case.raw)
    raw["scenario"] = {"duration_s": 5.0,
                       "event": [{"kind": "line_trip", "t": 1.0, "line": "T3-4"}]}
    c = with_network(build_case(raw, case.source), "phasor")
    sim = PlantSimulator(c)
    alg = algebraic_states(sim.plant.lay)
    trip = c.lines.ids.index("T3-4")
    u = np.zeros(c.gens.n)
    before = None
    for k in range(150):
        sim.advance(u, 0.02)
        if k == 48:
            before = sim.x.copy()
        f = rhs(sim.plant, sim.x, u, np.ones(c.loads.n), np.ones(c.res.n))
        assert np.max(np.abs(f[alg])) < 1e-6, k
    assert not sim.plant.line_on[trip] and sim.x[sim.plant.lay.il_d.start + trip] == 0.0
    assert np.max(np.abs(sim.x[sim.plant.lay.v_d] - before[sim.plant.lay.v_d])) > 1e-3
    assert np.all(np.abs(sim.x[sim.plant.lay.omega] - 1) < 0.05)


def _bdf2_errors(mass: np.ndarray | None) -> list[float]:
    """Global errors at t = 5 s of BDF2 on x' = A x + (0, y), 0 = y - sin t (the algebraic
    row only with ``mass``), at 50, 100 and 200 steps, against 1 600 steps."""
    from plant_sim.integrate import Bdf2Stepper

    A = np.array([[0.0, 1.0, 0.0], [-4.0, -0.2, 0.0], [0.0, 0.0, -1.0]])

    def f(t, X, ts):
        out = A @ X
        if mass is None:
            out[1] += np.sin(ts)
            out[2] += np.cos(ts)  # y' = -y + cos t: the same y, differentiated
        else:
            out[1] += X[2]
            out[2] = np.sin(ts) - X[2]  # 0 = sin t - y
        return out

    def jac(t, x):
        Jm = A.copy()
        if mass is not None:
            Jm[1, 2] = 1.0
        return Jm

    ends = []
    for n in (50, 100, 200, 1600):
        st = Bdf2Stepper(f, jac, 3, dense=True, mass=mass)
        x, h = np.array([1.0, 0.0, 0.0]), 5.0 / n
        for k in range(n):
            x = st.step(k * h, x, h)
        ends.append(x[:2])
    return [float(np.max(np.abs(e - ends[-1]))) for e in ends[:-1]]


@pytest.mark.parametrize("mass", [None, np.array([1.0, 1.0, 0.0])])
def test_bdf2_is_second_order_on_odes_and_on_an_index_one_dae(mass):
    errs = _bdf2_errors(mass)
    assert errs[0] > errs[1] > errs[2] > 0
    assert errs[0] / errs[1] > 3.5 and errs[1] / errs[2] > 3.5  # 4 x per halving


def test_bdf2_predictor_is_the_parabola_through_the_last_three_step_ends():
    """After two steps of the same h the predictor of x(t + h) is exact on any quadratic path
    (the parabola through x(t - 2h), x(t - h), x(t), extrapolated); with only the last step
    held (the first after an event) it is the line, which misses the curvature."""
    from plant_sim.integrate import Bdf2Stepper

    coef = np.array([[0.4, -1.1, 2.3], [1.0, 0.5, -0.7]])  # two states, t^0..t^2

    def path(t: float) -> np.ndarray:
        return coef @ (t ** np.arange(3))

    st = Bdf2Stepper(lambda t, X, ts: np.zeros_like(X), lambda t, x: np.zeros((2, 2)), 2,
                     dense=True)
    t, h = 0.3, 0.02
    st._older, st._z_prev = path(t - 2 * h), path(t - h)
    x1, _ = st._newton_start(t, path(t), h)
    assert np.max(np.abs(x1 - path(t + h))) < 1e-13
    st._older = None  # only the last step held
    x1, _ = st._newton_start(t, path(t), h)
    assert np.max(np.abs(x1 - path(t + h))) > 1e-4


@pytest.mark.parametrize("network", ["phasor", "dynamic"])
def test_bdf2_follows_radau_on_ieee39(network):
    """ieee39, every load +2 % at 1 s, 10 s, one step per 20 ms period: BDF2 (one
    factorisation a step; ``phasor_integrator`` or ``plant_integrator``) against Radau IIA.
    The system frequency (the generators' mean speed) within 1.5 mHz all along (0.73 and
    0.75 mHz measured) and its nadir within 0.1 mHz; every unit's speed within 3 mHz (BDF2
    damps the local modes: 1.7 mHz)."""
    from dataclasses import replace

    from plant_sim.measure import generator_measurements

    key = f"{'phasor' if network == 'phasor' else 'plant'}_integrator"
    speeds = {}
    for integrator in ("radau", "bdf2"):
        case = with_network(_phasor("ieee39", {"duration_s": 10.0, "event": [
            {"kind": "load_step", "t": 1.0, "loads": "all", "scale": 1.02}]}), network)
        case = replace(case, control={**case.control, key: integrator})
        assert case.control["plant_substeps"] == 1
        sim = PlantSimulator(case)
        u, rows = np.zeros(case.gens.n), []
        for _ in range(500):
            sim.advance(u, 0.02)
            rows.append(generator_measurements(sim.plant, sim.x).omega)
        speeds[integrator] = (np.array(rows) - 1.0) * case.f_base_hz * 1e3  # mHz
        assert sim.stepper.stats["steps"] == 500  # none failed or halved
    radau, bdf2 = speeds["radau"], speeds["bdf2"]
    system_r, system_b = radau.mean(axis=1), bdf2.mean(axis=1)
    assert system_r.min() < -50.0  # the load step moved it
    assert np.max(np.abs(system_b - system_r)) < 1.5
    assert abs(system_b.min() - system_r.min()) < 0.1
    assert np.max(np.abs(bdf2 - radau)) < 3.0


@pytest.mark.parametrize("key", ["phasor_integrator", "plant_integrator"])
def test_bad_integrator_is_one_line(key):
    case = load_case("five_bus")
    raw = dict(case.raw)
    raw["control"] = {**raw.get("control", {}), key: "euler"}
    with pytest.raises(TopologyError, match=f"'{key}' must be 'radau' or 'bdf2'"):
        build_case(raw, case.source)
