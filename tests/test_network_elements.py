"""Exciters, ZIP and frequency-dependent loads, negative loads, RES current limit and
frequency-watt: physics against formulas, the Jacobian against finite differences, no drift."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

from eagc.modes import closed_loop_matrix
from eagc.simulate import simulate
from plant_sim.exciter import emf_magnitude
from plant_sim.measure import area_measurements, load_powers, res_powers
from plant_sim.model import build_plant, dense_jacobian, jacobian, rhs
from plant_sim.simulator import PlantSimulator
from recordings.metrics import case_summary, final_value
from topology import load_case
from topology.errors import TopologyError
from topology.load import build_case, resolve_case_path


def _raw(name: str) -> dict:
    with open(resolve_case_path(name), "rb") as fh:
        return tomllib.load(fh)


def _five_bus(loads: dict[str, dict] | None = None, res: dict | None = None,
              exciters: dict[str, dict] | None = None, scenario: dict | None = None,
              extra_loads: list[dict] | None = None, damping: float | None = None):
    """five_bus with some loads, the RES and exciters changed (``damping``: D of every unit,
    to let primary-control runs settle)."""
    raw = copy.deepcopy(_raw("five_bus"))
    for g in raw["generator"]:
        g["D"] = g["D"] if damping is None else damping
    for ld in raw["load"]:
        ld.update((loads or {}).get(ld["id"], {}))
    raw["load"] += extra_loads or []
    raw["res"][0].update(res or {})
    if exciters:
        raw["exciter"] = [{"generator": g, **v} for g, v in exciters.items()]
    if scenario is not None:
        raw["scenario"] = scenario
    return build_case(raw, "five_bus_elements.toml")


EVERY_ELEMENT = dict(
    loads={"LD2": {"p_const_i": 0.5, "p_const_p": 0.2, "q_const_p": 0.4, "p_freq": 1.5,
                   "q_freq": 2.0},
           "LD3": {"p_const_i": 1.0, "q_const_i": 1.0},
           "LD4": {"p_const_p": 1.0, "q_const_p": 1.0}},
    extra_loads=[{"id": "EMB5", "bus": 5, "p_mw": -1.5, "q_mvar": -0.4}],  # net generation
    res={"mva": 5.0, "i_max": 1.0, "q_mvar": 0.5, "freq_watt": True},
    exciters={"G1": {"K": 200.0}, "G2": {}, "G4": {"K": 50.0, "T_A": 0.5, "T_B": 5.0},
              "G5": {}},
)


def _still(case, seconds: float = 30.0) -> float:
    sim = PlantSimulator(case)
    x0 = sim.x.copy()
    steps = round(seconds / 0.02)
    drift = 0.0
    for _ in range(steps):
        sim.advance(np.zeros(case.gens.n), 0.02)
        drift = max(drift, float(np.max(np.abs(sim.x - x0))))
    return drift


def test_every_element_initialises_without_drift():
    case = _five_bus(**EVERY_ELEMENT, scenario={"duration_s": 30.0})
    p, _ = build_plant(case)
    assert p.lay.n_exc == 4 and p.lay.n_ldc == 4 and p.lay.n_fw == 1
    assert _still(case) < 1e-6


def test_shipped_cases_with_new_elements_do_not_drift():
    for name in ("kundur_two_area", "ieee39"):
        raw = copy.deepcopy(_raw(name))
        raw["scenario"] = {"duration_s": 30.0}
        case = build_case(raw, f"{name}.toml")
        assert case.exciters.n == case.gens.n
        assert _still(case) < 1e-6, name


def test_negative_load_initialises_and_holds_its_power():
    """Net embedded generation: constant power, no drift, and a step scales its output."""
    case = _five_bus(extra_loads=[{"id": "EMB3", "bus": 3, "p_mw": -2.0, "q_mvar": -0.5}],
                     scenario={"duration_s": 30.0})
    k = case.loads.ids.index("EMB3")
    assert case.loads.p_zip[k].tolist() == [0.0, 0.0, 1.0]
    assert _still(case) < 1e-6
    stepped = _five_bus(extra_loads=[{"id": "EMB3", "bus": 3, "p_mw": -2.0, "q_mvar": -0.5}],
                        scenario={"duration_s": 10.0, "event": [
                            {"kind": "load_step", "t": 1.0, "loads": ["EMB3"], "scale": 1.2}]})
    res = simulate(stepped, "eagc", 20.0)  # E-AGC: back at nominal frequency
    p, _ = build_plant(stepped)
    p_emb = load_powers(p, res.x_final)[k] * stepped.s_base_mva
    assert p_emb == pytest.approx(-2.4, rel=1e-4)
    assert np.all(np.isfinite(res.traj["omega"]))


def test_jacobian_exact_with_every_element():
    case = _five_bus(**EVERY_ELEMENT)
    p, x0 = build_plant(case)
    rng = np.random.default_rng(3)
    x = x0 + 1e-3 * rng.standard_normal(p.n)
    x[p.lay.omega] = 1.0 - 2e-3  # outside the frequency-watt deadband (0.6 mHz/60 Hz)
    ls = np.linspace(0.9, 1.2, case.loads.n)
    rs = np.array([1.4])  # RES command above its current limit: the limit acts
    u = np.zeros(case.gens.n)
    J = jacobian(p, x, ls, rs).toarray()
    assert np.array_equal(dense_jacobian(p, x, ls, rs), J)  # the same numbers, dense
    fd = np.empty_like(J)
    for k in range(p.n):
        h = 1e-7 * max(1.0, abs(x[k]))
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        fd[:, k] = (rhs(p, xp, u, ls, rs) - rhs(p, xm, u, ls, rs)) / (2 * h)
    err = np.abs(J - fd) / (1.0 + np.abs(fd))
    assert err.max() < 1e-5
    # the new rows really are in J (not trivially zero)
    lay = p.lay
    for block in ("exc_E", "ldc_d", "res_fw"):
        rows = lay.rows(block)
        assert np.abs(J[rows]).max() > 0.1


def test_modes_with_exciters_and_zip_loads():
    """`eagc modes` still linearises the plant: one zero eigenvalue, the rest stable."""
    A, names = closed_loop_matrix(load_case("kundur_two_area"), "eagc")
    w = np.linalg.eigvals(A)
    assert np.sum(np.abs(w) < 1e-6) == 1
    assert np.max(w.real[np.abs(w) >= 1e-6]) < 0
    assert any(n.startswith("E[") for n in names)


def _settle(case, seconds: float):
    sim = PlantSimulator(case)
    for _ in range(round(seconds / 0.02)):
        sim.advance(np.zeros(case.gens.n), 0.02)
    return sim


def _step_all(scale: float, seconds: float) -> dict:
    return {"duration_s": seconds, "event": [
        {"kind": "load_step", "t": 1.0, "loads": "all", "scale": scale}]}


def _voltages(p, x, bus):
    return np.abs(x[p.lay.v_d][bus] + 1j * x[p.lay.v_q][bus])


def test_zip_parts_follow_their_formulas_off_nominal_voltage():
    """Each part's P and Q against s P_0 (z m^2 + i m + p) at the new steady state of a
    +10 % step of every load under E-AGC (frequency back at nominal, voltages not)."""
    comp = {"LD2": {},  # Z
            "LD3": {"p_const_i": 1.0, "q_const_i": 1.0},  # I
            "LD4": {"p_const_p": 1.0, "q_const_p": 1.0},  # P
            "LD5": {"p_const_i": 0.3, "p_const_p": 0.3, "q_const_p": 0.5}}  # a mix
    case = _five_bus(loads=comp, scenario=_step_all(1.1, 40.0))
    res = simulate(case, "eagc", 40.0)
    p, x0 = build_plant(case)
    x = res.x_final
    bus = case.loads.bus
    m = _voltages(p, x, bus) / _voltages(p, x0, bus)
    assert np.all(np.abs(m - 1.0) > 2e-3)  # really off nominal
    assert np.abs(area_measurements(p, x).freq - 1.0).max() < 1e-5
    drawn = load_powers(p, x)
    P0, Q0 = case.loads.p * 1.1, case.loads.q * 1.1
    poly = np.array([m[0] ** 2, m[1], 1.0, 0.4 * m[3] ** 2 + 0.3 * m[3] + 0.3])
    assert drawn == pytest.approx(P0 * poly, rel=1e-5)
    assert abs(drawn[0] - P0[0] * m[0]) > 50 * 1e-5 * P0[0]  # the wrong law is far off
    # reactive power of the controlled parts: Im(v conj(i_c)) (the Z parts' Q includes the
    # fixed capacitor of plant_sim.model.LOAD_MIN_Q_RATIO, not a load quantity)
    zl = p.zload
    vb = x[p.lay.v_d][zl.bus] + 1j * x[p.lay.v_q][zl.bus]
    q_c = (vb * np.conj(x[p.lay.ldc_d] + 1j * x[p.lay.ldc_q])).imag
    assert zl.load.tolist() == [1, 2, 3]
    q_expect = Q0[1:] * np.array([m[1], 1.0, 0.5])
    assert q_c == pytest.approx(q_expect, rel=1e-5)


def test_load_frequency_dependence_against_its_coefficient():
    """Constant-power P with p_freq = 2 under primary control: P = s P_0 (1 + 2 df)."""
    comp = {ld: {"p_const_p": 1.0, "q_mvar": 0.0} for ld in ("LD3", "LD4")}
    comp["LD4"]["p_freq"] = 2.0
    case = _five_bus(loads=comp, scenario=_step_all(1.1, 40.0), damping=20.0)
    sim = _settle(case, 40.0)
    p, x = sim.plant, sim.x
    df = area_measurements(p, x).freq - 1.0
    drawn = load_powers(p, x)
    P0 = case.loads.p * 1.1
    assert df.max() < -1e-3
    k3, k4 = 1, 2
    a4 = case.buses.area[case.loads.bus[k4]]
    # the lagged current trails the voltage by df*omega_0*tau_c in the network frame
    # (docs/formulation.md): P off by about (df omega_0 tau_c)^2, 5e-5 here
    assert drawn[k3] == pytest.approx(P0[k3], rel=1e-4)
    assert drawn[k4] == pytest.approx(P0[k4] * (1 + 2.0 * df[a4]), rel=1e-4)
    assert abs(drawn[k4] - P0[k4]) > 20 * 1e-4 * P0[k4]


def test_zip_fractions_validated():
    with pytest.raises(TopologyError, match="must be 1"):
        _five_bus(loads={"LD2": {"p_const_z": 0.5, "p_const_i": 0.2}})
    with pytest.raises(TopologyError, match="exceeds 1"):
        _five_bus(loads={"LD2": {"p_const_i": 0.7, "p_const_p": 0.5}})
    with pytest.raises(TopologyError, match="negative load"):
        _five_bus(extra_loads=[{"id": "N", "bus": 2, "p_mw": -1.0, "p_const_i": 0.5}])
    with pytest.raises(TopologyError, match="current_priority"):
        _five_bus(res={"i_max": 1.0, "mva": 5.0, "current_priority": "x"})
    with pytest.raises(TopologyError, match="exceeds the current limit"):
        _five_bus(res={"i_max": 0.5, "mva": 5.0})
    with pytest.raises(TopologyError, match="unknown generator"):
        _five_bus(exciters={"G9": {}})


@pytest.mark.parametrize("control", ["agc", "eagc"])
def test_kundur_load_step_draws_its_nominal_power(closed_loop, control):
    """The shipped kundur_two_area (AVR on, P constant power, Q constant impedance): the
    +10 % step of L7 (96.7 MW) draws within 2 % of it at steady state."""
    case = load_case("kundur_two_area")
    ev = case.scenario.events[0]
    k = case.loads.ids.index("L7")
    assert ev.kind == "load_step" and ev.targets.tolist() == [k] and ev.value == 1.1
    assert case.buses.area[case.loads.bus[k]] == 0  # an area-1 load
    nominal = case.loads.p[k] * (ev.value - 1.0) * case.s_base_mva
    res = closed_loop("kundur_two_area", control, 60.0)
    s = case_summary(res.traj, case, control, 60.0)
    assert s["load_change_mw"] == pytest.approx(nominal, rel=0.02)


def test_kundur_exciters_hold_terminal_voltage(closed_loop):
    """After the load step each AVR's terminal voltage error is -dE/K (its gain), small (at
    steady state: with reheat turbines the AGC takes about two minutes)."""
    case = load_case("kundur_two_area")
    res = closed_loop("kundur_two_area", "agc", 180.0)
    p, x = build_plant(case)
    lay, ex = p.lay, p.exc
    xf = res.x_final
    vt = np.abs(xf[lay.v_d][ex.bus] + 1j * xf[lay.v_q][ex.bus])
    vt0 = np.abs(x[lay.v_d][ex.bus] + 1j * x[lay.v_q][ex.bus])
    dE = xf[lay.exc_E] - x[lay.exc_E]
    assert np.abs(dE).max() > 1e-3  # the exciters did act
    assert vt - vt0 == pytest.approx(-dE / ex.par.K, abs=1e-6)
    assert np.abs(vt - vt0).max() < 1e-3


def test_exciter_limit_holds():
    """An EMF ceiling just above the operating point: |E| stops there after a load step."""
    base = _five_bus(exciters={"G1": {}})
    p, x0 = build_plant(base)
    e0 = x0[p.lay.exc_E][0]
    case = _five_bus(exciters={"G1": {"E_max": e0 + 0.005}}, scenario={
        "duration_s": 20.0, "event": [{"kind": "load_step", "t": 1.0, "loads": "all",
                                       "scale": 1.2}]})
    sim = PlantSimulator(case)
    E, state = [], []
    for _ in range(1000):
        sim.advance(np.zeros(case.gens.n), 0.02)
        E.append(emf_magnitude(sim.plant, sim.x)[0])  # what the machine sees
        state.append(sim.x[sim.plant.lay.exc_E][0])
    E = np.array(E)
    assert E.max() <= e0 + 0.005
    assert E[-1] == e0 + 0.005  # held at the ceiling
    assert state[-1] == pytest.approx(e0 + 0.005, abs=1e-9)  # the state is back at it
    # without the limit it would go further
    free = PlantSimulator(_five_bus(exciters={"G1": {}}, scenario=case.raw["scenario"]))
    for _ in range(1000):
        free.advance(np.zeros(case.gens.n), 0.02)
    assert free.x[free.plant.lay.exc_E][0] > e0 + 0.01


def _res_case(res: dict, scale: float, seconds: float, loads_step: float | None = None,
              damping: float | None = None):
    events = []
    if loads_step:
        events = [{"kind": "load_step", "t": 1.0, "loads": "all", "scale": loads_step}]
    profile = [{"kind": "step", "res": "RES3", "t": 1.0, "value": scale}]
    return _five_bus(res=res, damping=damping, scenario={
        "duration_s": seconds, "event": events, "res_profile": profile})


@pytest.mark.parametrize("priority", ["p", "q"])
def test_res_current_limit(priority):
    """RES3 (4 MW) rated 5 MVA, i_max 1.0 pu, Q 1 Mvar; its profile steps to 1.5 (6 MW):
    |i| never exceeds i_max, and at steady state the kept current is the priority one."""
    res = {"mva": 5.0, "i_max": 1.0, "q_mvar": 1.0, "current_priority": priority}
    case = _res_case(res, 1.5, 20.0)
    i_max = 5.0 / case.s_base_mva
    sim = PlantSimulator(case)
    lay = sim.plant.lay
    mags = []
    for _ in range(1000):  # primary control: the largest transient
        sim.advance(np.zeros(case.gens.n), 0.02)
        mags.append(np.hypot(sim.x[lay.ires_d][0], sim.x[lay.ires_q][0]))
    assert max(mags) <= i_max * (1 + 1e-9)
    x = simulate(case, "eagc", 20.0).x_final  # at nominal frequency
    v = x[lay.v_d][case.res.bus[0]] + 1j * x[lay.v_q][case.res.bus[0]]
    i = x[lay.ires_d][0] + 1j * x[lay.ires_q][0]
    assert abs(i) == pytest.approx(i_max, rel=1e-5)
    s = v * np.conj(i) * case.s_base_mva
    cap = abs(v) * 5.0
    # (the tolerance is what is left of the transient after 20 s)
    if priority == "p":  # active current first: P = I_max |v| < 6 MW, no reactive left
        assert s.real == pytest.approx(cap, rel=1e-5)
        assert abs(s.imag) < 1e-4
    else:  # reactive first: Q = 1 Mvar kept, P gets the rest
        assert s.imag == pytest.approx(1.0, rel=1e-4)
        assert s.real == pytest.approx(np.sqrt(cap**2 - 1.0), rel=1e-5)


def test_res_frequency_watt_droop_beyond_deadband():
    """IEEE 1547-2018 defaults (36 mHz, 5 %, 5 s): at steady state after a load step under
    primary control, P = P_0 - (f - f_0 + db)/(f_0 k) S_rated (under-frequency)."""
    case = _res_case({"mva": 5.0, "freq_watt": True}, 1.0, 40.0, loads_step=1.1, damping=5.0)
    sim = _settle(case, 40.0)
    p, x = sim.plant, sim.x
    f = area_measurements(p, x).freq[0] * 60.0
    assert f - 60.0 < -0.036 - 0.05  # well beyond the deadband
    expect = 4.0 - (f - 60.0 + 0.036) / (60.0 * 0.05) * 5.0
    command = (p.res_p[0] + x[p.lay.res_fw][0]) * case.s_base_mva
    assert command == pytest.approx(expect, rel=1e-6)
    assert command - 4.0 > 0.1  # a real response
    # what the inverter delivers, with its current lag trailing in the off-nominal frame
    assert res_powers(p, x)[0] * case.s_base_mva == pytest.approx(expect, rel=5e-4)
    # 90 % of a change within the 1547 open-loop response time of 5 s
    assert case.res.fw_tau[0] == pytest.approx(5.0 / np.log(10.0))


def test_res_frequency_watt_inside_deadband():
    case = _res_case({"mva": 5.0, "freq_watt": True}, 1.0, 20.0, loads_step=1.01)
    sim = _settle(case, 20.0)
    f = area_measurements(sim.plant, sim.x).freq[0] * 60.0
    assert -0.036 < f - 60.0 < -0.005  # about -19 mHz
    assert sim.x[sim.plant.lay.res_fw][0] == 0.0


def test_energy_balance_with_every_element():
    case = _five_bus(**EVERY_ELEMENT, scenario={"duration_s": 10.0, "event": [
        {"kind": "load_step", "t": 1.0, "loads": "all", "scale": 1.1}]})
    res = simulate(case, "eagc", 10.0)
    assert np.max(np.abs(res.traj["energy_residual"])) < 1e-6
    assert final_value(res.traj["load_p"], 0.02) > res.traj["load_p"][0] + 0.01


def test_command_line_rejects_an_exciter_that_cannot_hold_the_operating_point(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "case.toml"
    text = resolve_case_path("five_bus").read_text()
    path.write_text(text + '\n[[exciter]]\ngenerator = "G2"\nE_max = 0.5\n')
    out = subprocess.run([sys.executable, "-m", "eagc.cli", "simulate", str(path),
                          "--control", "primary", "--duration", "1", "--out",
                          str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0
    assert "exciter of generator 'G2'" in out.stderr and "E_max" in out.stderr


def test_lockstep_run_equals_simulate_with_exciters_and_zip_loads(tmp_path):
    """kundur_two_area (AVRs, constant-power loads) as separate processes over Zenoh, lock
    step: the recording equals the monolithic run bit for bit."""
    import subprocess
    import sys

    from recordings.mcapio import iter_messages
    from recordings.trajectory import trajectories

    out = subprocess.run([sys.executable, "-m", "eagc.cli", "run", "kundur_two_area",
                          "--control", "eagc", "--duration", "4", "--out", str(tmp_path),
                          "--quiet"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    case = load_case("kundur_two_area")
    dist = trajectories(case, [(k, d) for k, d, *_ in iter_messages(tmp_path / "run.mcap")])
    mono = simulate(case, "eagc", 4.0).traj
    for key in ("omega", "p_e", "u", "v_cmd", "z_r", "tie_export", "load_p", "energy_residual"):
        assert np.array_equal(dist[key], mono[key]), key
