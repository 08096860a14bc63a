"""Unit limits, governor deadbands, reheat and hydro turbines in the plant (plant_sim.turbine)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.signal import lsim

from eagc.modes import modes
from eagc.outputs import summary_of
from eagc.simulate import simulate
from plant_sim.model import build_plant, dense_jacobian, jacobian, rhs
from plant_sim.simulator import PlantSimulator
from plant_sim.turbine import LIMIT_APPROACH_RATE, limit_status
from topology import load_case
from topology.errors import TopologyError
from topology.load import build_case


def variant(name: str, gens: dict[str, dict] | None = None, every: dict | None = None,
            scenario: dict | None = None):
    """A shipped case with generator fields changed (by id, or for every generator) and
    optionally another scenario."""
    c = load_case(name)
    raw = copy.deepcopy(c.raw)
    for g in raw["generator"]:
        g.update(every or {})
        g.update((gens or {}).get(g["id"], {}))
    if scenario is not None:
        raw["scenario"] = scenario
    return build_case(raw, c.source)


def load_step(scale: float, t: float = 1.0, duration: float = 30.0, back: float | None = None):
    ev = [{"kind": "load_step", "t": t, "loads": "all", "scale": scale}]
    if back is not None:
        ev.append({"kind": "load_step", "t": back, "loads": "all", "scale": 1.0 / scale})
    return {"duration_s": duration, "event": ev}


QUIET = {"duration_s": 30.0}
# hydro with HYGOV's typical gate servo T_g = 0.5 s (five_bus's 0.02 s engine governor on
# a non-minimum-phase turbine turns E-AGC's component law into negative damping)
# (the class deadbands restated: the shipped cases switch them off)
HYDRO = {"unit_class": "hydro", "T_g": 0.5, "deadband_mhz": 36.0}
STEAM = {"unit_class": "steam_reheat", "deadband_mhz": 36.0}
ENGINE = {"unit_class": "gas_engine", "deadband_mhz": 16.7}
MIXED = {"G1": STEAM, "G2": HYDRO, "G4": ENGINE,
         "G5": {"deadband_mhz": 20.0, "deadband_form": "step"}}


def _fd_jacobian(p, x, u, s, m, eps=1e-7):
    E = np.eye(p.n) * eps
    return (rhs(p, x[:, None] + E, u, s, m) - rhs(p, x[:, None] - E, u, s, m)) / (2 * eps)


def test_jacobian_exact_for_new_turbines_deadbands_and_held_limits():
    """Reheat, hydro, both deadband forms; then the same with valves and P_m held by
    position and rate limits (states placed clearly inside each branch)."""
    c = variant("five_bus", MIXED, every={"ramp_up_pct_min": 30.0, "ramp_down_pct_min": 30.0})
    p, x0 = build_plant(c)
    lay, gv = p.lay, p.gov
    rng = np.random.default_rng(3)
    s, m = 1.05 * np.ones(c.loads.n), 0.95 * np.ones(c.res.n)
    x = x0 + 1e-4 * rng.standard_normal(p.n)
    # speeds outside (G1, G2, G5) and inside (G4) their deadbands, away from the edges
    x[lay.omega] = 1.0 + np.array([-2e-3, 1.5e-3, 1e-4, -1e-3])
    u = np.array([1e-3, -2e-3, 5e-4, 0.0])
    J = jacobian(p, x, s, m, u).toarray()
    assert np.max(np.abs(J - _fd_jacobian(p, x, u, s, m))) < 1e-5 * np.max(np.abs(J))
    assert np.array_equal(dense_jacobian(p, x, s, m, u), J)  # the same numbers, dense

    # held: G1's valve near its opening bound (position branch), G2's P_m pushed up by the
    # rate limit (GRC), G4's P_m near P_min pushed down (position branch)
    x2 = x.copy()
    x2[lay.valve.start + 0] = gv.a_max[0] - 1e-4
    u2 = np.array([0.05, 0.0, 0.0, -0.05])
    x2[lay.valve.start + 1] = 0.02
    x2[lay.p_m.start + 2] = gv.pm_min[2] + 1e-5
    x2[lay.valve.start + 2] = gv.pm_min[2] / gv.K_t[2] - 0.01
    held = limit_status(gv, lay, x2, rhs(p, x2, u2, s, m))
    assert held["valve_limit"][0] == 1 and held["ramp_limit"][1] == 1
    assert held["p_m_limit"][2] == -1
    J2 = jacobian(p, x2, s, m, u2).toarray()
    assert J2[lay.valve.start, lay.valve.start] == -LIMIT_APPROACH_RATE
    assert np.max(np.abs(J2 - _fd_jacobian(p, x2, u2, s, m))) < 1e-5 * np.max(np.abs(J2))
    assert np.array_equal(dense_jacobian(p, x2, s, m, u2), J2)


@pytest.mark.parametrize("unit", [STEAM, HYDRO, ENGINE], ids=lambda u: u["unit_class"])
@pytest.mark.parametrize("case", ["five_bus", "kundur_two_area"])
def test_new_turbines_start_in_equilibrium_and_do_not_drift(case, unit):
    c = variant(case, every=unit, scenario=QUIET)
    unit_class = unit["unit_class"]
    sim = PlantSimulator(c)
    lay = sim.plant.lay
    assert lay.turb.stop - lay.turb.start == (0 if unit_class == "gas_engine" else c.gens.n)
    u = np.zeros(c.gens.n)
    worst = 0.0
    for _ in range(int(30.0 / 0.02)):
        sim.advance(u, 0.02)
        worst = max(worst, np.max(np.abs(sim.x[lay.omega] - 1.0)),
                    np.max(np.abs(sim.x[lay.p_m])), np.max(np.abs(sim.x[lay.turb]), initial=0.0))
    assert worst < 1e-6


def test_ramp_limited_unit_never_exceeds_its_grc():
    """G1 at 10 %/min of its 3.5 MVA: the load step asks more of it than it may deliver in
    the run; its P_m slope, measured tick to tick, reaches the GRC and never exceeds it."""
    c = variant("five_bus", {"G1": {"ramp_up_pct_min": 10.0, "ramp_down_pct_min": 10.0}},
                scenario=load_step(1.1, duration=20.0))
    res = simulate(c, "primary", 20.0)
    t, pm = res.traj["t"], res.traj["p_m"][:, 0]
    slope = np.diff(pm) / np.diff(t)
    grc = c.gens.ramp_up[0]
    assert grc == pytest.approx(10.0 / 100 / 60 * 3.5 / 25)
    # never above it, but for the Newton tolerance (1e-10 pu per 20 ms tick)
    assert slope.max() <= grc + 1e-8
    assert slope.max() >= 0.999 * grc  # it binds
    assert np.mean(res.traj["ramp_limit"][:, 0] == 1) > 0.5
    # the unlimited units move faster than G1's GRC
    assert np.max(np.diff(res.traj["p_m"][:, 1]) / np.diff(t)) > 10 * grc


def test_unit_driven_to_p_max_stops_there_and_leaves_when_the_load_returns():
    """G1 with P_max 0.1 MW above its dispatch under primary control: a +10 % load step
    asks 0.35 MW of it. P_m + P_ref stops at P_max (never above), the trajectories say it
    is held, and after the step is removed it leaves the limit at once (no wind-up)."""
    c = variant("five_bus", {"G1": {"p_max_mw": 2.6}},
                scenario=load_step(1.1, duration=30.0, back=20.0))
    res = simulate(c, "primary", 30.0)
    t = res.traj["t"]
    p_ref = res.controllers.component.p_ref[0]
    p_abs = (res.traj["p_m"][:, 0] + p_ref) * c.s_base_mva
    assert p_abs.max() <= 2.6 + 1e-9
    hold = (t > 10.0) & (t < 20.0)
    assert np.all(np.abs(p_abs[hold] - 2.6) < 1e-6)
    assert np.all(res.traj["p_m_limit"][hold, 0] == 1)
    assert np.all(res.traj["p_m_limit"][hold, 1:] == 0)
    # the other units took the rest: G2 (same rating) moved further than G1
    assert res.traj["p_m"][hold, 1].mean() > 1.5 * res.traj["p_m"][hold, 0].mean()
    # no wind-up: P_m leaves P_max as soon as the governor's demand -dw/r falls below the
    # valve's P_max position (the valve row's input reverses), within the turbine lag
    gv = build_plant(c)[0].gov
    demand = -(res.traj["omega"][:, 0] - 1.0) / c.gens.r[0]
    t_rev = t[(t > 20.0) & (demand < gv.a_max[0])][0]
    t_left = t[(t > 20.0) & (p_abs < 2.6 - 1e-4)][0]
    assert 20.0 < t_rev < 25.0
    assert t_rev - 0.02 <= t_left <= t_rev + 3 * c.gens.T_u[0]
    assert np.all(res.traj["p_m_limit"][t > t_left + 0.1, 0] == 0)


def test_unlimited_unit_exceeds_that_p_max():
    """The same step without the limit takes G1 well above 2.6 MW (the test above binds)."""
    c = variant("five_bus", scenario=load_step(1.1, duration=15.0))
    res = simulate(c, "primary", 15.0)
    p_ref = res.controllers.component.p_ref[0]
    assert (res.traj["p_m"][-1, 0] + p_ref) * c.s_base_mva > 2.7


def _beta_gov_and_damping(c):
    return np.sum(c.gens.K_t / c.gens.r), np.sum(c.gens.D)


def test_inside_the_deadband_no_governor_response():
    """A 0.1 % load step on five_bus with 36 mHz deadbands: the damping alone holds the
    frequency inside the band, the valves and P_m do not move, df = -dP / sum(D)."""
    c = variant("five_bus", every={"deadband_mhz": 36.0},
                scenario=load_step(1.001, duration=30.0))
    res = simulate(c, "primary", 30.0)
    s = summary_of(res)
    assert np.max(np.abs(res.traj["p_m"])) == 0.0
    df = np.array(list(s["freq_dev_final_hz"].values()))
    _, d = _beta_gov_and_damping(c)
    expect = -s["load_change_mw"] / c.s_base_mva / d * c.f_base_hz
    assert 0.015 < abs(expect) < 0.036
    assert np.all(np.abs(df - expect) < 0.02 * abs(expect))


@pytest.mark.parametrize("form", ["no_step", "step"])
def test_outside_the_deadband_droop_steady_state_holds(form):
    """+10 % load step, 36 mHz deadbands: sum(K_t/r) db(df) + sum(D) df = -dP within 2 %,
    db the no-step (shifted) or step form."""
    c = variant("five_bus", every={"deadband_mhz": 36.0, "deadband_form": form},
                scenario=load_step(1.1, duration=30.0))
    s = summary_of(simulate(c, "primary", 30.0))
    beta_g, d = _beta_gov_and_damping(c)
    dp = s["load_change_mw"] / c.s_base_mva
    band = 36e-3 / c.f_base_hz
    dw = -(dp + (beta_g * band if form == "no_step" else 0.0)) / (beta_g + d)
    expect = dw * c.f_base_hz
    plain = -dp / (beta_g + d) * c.f_base_hz  # no deadband
    df = np.array(list(s["freq_dev_final_hz"].values()))
    assert np.all(np.abs(df - expect) < 0.02 * abs(expect))
    if form == "no_step":
        assert abs(expect - plain) > 0.1 * abs(plain)  # the band is visible in the result


def test_hydro_set_point_step_dips_then_follows_the_linear_penstock():
    """G2 hydro (T_w = 1 s); a small step of its governor input u at 1 s: P_m first moves
    against the gate (the non-minimum-phase dip), and P_m follows the linear model
    K_t (1 - T_w s)/(1 + T_w s/2) driven by the gate trajectory within 5 % of its peak."""
    c = variant("five_bus", {"G2": HYDRO}, scenario=QUIET)
    sim = PlantSimulator(c)
    lay = sim.plant.lay
    tick, step_u = 0.005, 2e-4
    ts, a, pm = [0.0], [0.0], [0.0]
    u = np.zeros(c.gens.n)
    for k in range(int(8.0 / tick)):
        u[1] = step_u if (k + 1) * tick > 1.0 else 0.0
        sim.advance(u, tick)
        ts.append(sim.t)
        a.append(sim.x[lay.valve.start + 1])
        pm.append(sim.x[lay.p_m.start + 1])
    ts, a, pm = map(np.asarray, (ts, a, pm))
    assert a[-1] > 0  # the gate opened
    after = ts > 1.0
    first = np.argmin(pm[after])
    assert pm[after][first] < -0.02 * np.abs(pm).max()  # dip first ...
    assert np.all(pm[after][:first] <= 1e-12)  # ... before any rise
    assert pm[-1] > 0
    T_w, K_t = c.gens.units.T_w[1], c.gens.K_t[1]
    _, model, _ = lsim(([-K_t * T_w, K_t], [0.5 * T_w, 1.0]), a, ts)
    assert np.max(np.abs(pm - model)) < 0.05 * np.max(np.abs(pm))
    # and the textbook step response of the penstock itself: -2 at 0+, 1 at steady state
    t = np.linspace(0, 10, 2001)
    _, y, _ = lsim(([-T_w, 1.0], [0.5 * T_w, 1.0]), np.ones_like(t), t)
    assert y[0] == pytest.approx(-2.0) and y[-1] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("control", ["primary", "agc", "eagc"])
def test_modes_with_new_turbines(control):
    """The closed loop with reheat, hydro and deadband units linearises: one zero
    eigenvalue (the angle reference), the others in the open left half plane, and the
    turbine states appear among the state names."""
    c = variant("five_bus", MIXED)
    m = modes(c, control)
    assert m.zero_count() == 1
    assert np.all(m.eigenvalues[np.abs(m.eigenvalues) >= 1e-6].real < 0)
    assert "x_t[G1]" in m.state_names and "x_t[G2]" in m.state_names


def test_bad_unit_fields_are_rejected():
    for gens, what in [({"G1": {"unit_class": "nuclear"}}, "unknown unit_class"),
                       ({"G1": {"turbine": "kaplan"}}, "unknown turbine"),
                       ({"G1": {"deadband_form": "hysteresis"}}, "unknown deadband_form"),
                       ({"G1": {"turbine": "reheat"}}, "needs 'hp_fraction'"),
                       ({"G1": {"unit_class": "steam_reheat", "hp_fraction": 1.0}},
                        "hp_fraction must be below 1"),
                       ({"G1": {"ramp_up_pct_min": "fast"}}, "must be a number or \"none\""),
                       ({"G1": {"deadband_mhz": -1.0}}, "deadband_mhz")]:
        with pytest.raises(TopologyError, match=what):
            variant("five_bus", gens)
    # a dispatch above P_max: named when the plant is built
    with pytest.raises(TopologyError, match=r"G1'.*outside \[p_min_mw, p_max_mw\]"):
        build_plant(variant("five_bus", {"G1": {"p_max_mw": 2.4}}))


def test_none_switches_a_class_grc_off():
    c = variant("five_bus", every={"unit_class": "steam_reheat"})
    assert np.allclose(c.gens.ramp_up, 0.03 / 60 * c.gens.mva / 25.0)  # 3 %/min of rating
    off = variant("five_bus", every={"unit_class": "steam_reheat", "ramp_up_pct_min": "none"})
    assert np.all(np.isinf(off.gens.ramp_up)) and np.allclose(off.gens.ramp_down, c.gens.ramp_down)


def test_lockstep_run_with_new_units_equals_monolithic(tmp_path):
    """five_bus with a reheat unit, a hydro unit, deadbands of both forms and a GRC that
    binds: `eagc run` (every layer its own process, lock-step) equals `eagc simulate`."""
    import re
    import subprocess
    import sys

    from recordings.mcapio import iter_messages
    from recordings.trajectory import trajectories

    text = load_case("five_bus").source
    extra = {"G1": 'unit_class = "steam_reheat"\nramp_up_pct_min = 10.0\n',
             "G2": 'unit_class = "hydro"\nT_g = 0.5\n',
             "G4": 'deadband_mhz = 16.7\nramp_up_pct_min = 30.0\n',
             "G5": 'deadband_mhz = 20.0\ndeadband_form = "step"\n'}
    src = open(text).read()

    def add(m: re.Match) -> str:
        block = m.group(0)
        gid = re.search(r'^id = "([^"]+)"', block, re.M).group(1)
        for key in re.findall(r"^(\w+) = ", extra[gid], re.M):  # the case's own value goes
            block = re.sub(rf"^{key} = [^\n]*\n", "", block, flags=re.M)
        return block + extra[gid]

    src = re.sub(r"\[\[generator\]\]\n(?:[^\[\n][^\n]*\n)*", add, src)
    path = tmp_path / "units.toml"
    path.write_text(src)
    case = load_case(str(path))
    assert case.gens.units.unit_class[:2] == ["steam_reheat", "hydro"]
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "run", str(path), "--control", "eagc",
                          "--duration", "10", "--out", str(tmp_path / "run"), "--quiet"],
                         capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr
    dist = trajectories(case, [(k, d) for k, d, *_ in iter_messages(tmp_path / "run" / "run.mcap")])
    mono = simulate(case, "eagc", 10.0).traj
    assert np.any(mono["ramp_limit"] != 0)  # a limit acted
    for key in ("omega", "p_e", "p_m", "u", "z_r"):
        assert dist[key].shape == mono[key].shape
        assert np.max(np.abs(dist[key] - mono[key])) <= 1e-9, key


def test_hydro_fast_gate_step_gives_the_textbook_minus_two_dip():
    """A hydro unit whose gate follows its input almost at once (gate lag T_g/r = 1 ms,
    negligible transient droop, no rate limit, no GRC): after a small set-point step P_m
    starts at -2 times its final value (the textbook dip) and follows the linear model
    (K_t/r)(1 - T_w s)/((1 + T_w s/2)(1 + (T_g/r) s)) within 1 % of its final value."""
    fast = {"unit_class": "hydro", "T_g": 5e-5, "droop_transient": 1e-6,
            "valve_open_rate": 1e3, "valve_close_rate": 1e3, "deadband_mhz": 36.0,
            "ramp_up_pct_min": "none", "ramp_down_pct_min": "none"}
    c = variant("five_bus", {"G2": fast}, scenario=QUIET)
    sim = PlantSimulator(c)
    lay = sim.plant.lay
    tick, step_u = 0.005, 1e-4
    u = np.zeros(c.gens.n)
    u[1] = step_u
    ts, pm = [0.0], [0.0]
    for _ in range(int(6.0 / tick)):
        sim.advance(u, tick)
        ts.append(sim.t)
        pm.append(sim.x[lay.p_m.start + 1])
    ts, pm = np.asarray(ts), np.asarray(pm)
    K_t, r, T_w = c.gens.K_t[1], c.gens.r[1], c.gens.units.T_w[1]
    final = K_t * step_u / r
    assert pm[-1] == pytest.approx(final, rel=0.01)
    assert -2.0 <= pm.min() / final <= -1.9  # sampled every 5 ms, the gate 1 ms behind
    lag = 5e-5 / r
    _, model, _ = lsim(([-K_t * T_w / r, K_t / r], np.polymul([0.5 * T_w, 1.0], [lag, 1.0])),
                       np.full_like(ts, step_u), ts)
    # from the second tick on (the 1 ms gate lag is shorter than the 1.25 ms integrator step)
    later = ts >= 2 * tick - 1e-9
    assert np.max(np.abs(pm[later] - model[later])) < 0.01 * final
