"""Disturbance records and RES profiles: what the plant is driven by."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from eagc.simulate import simulate
from plant_sim.disturbances import build_disturbances, stochastic_profile
from topology import TopologyError, load_case
from topology.load import build_case


@pytest.fixture(scope="module")
def five():
    return load_case("five_bus")


def with_scenario(case, scenario):
    raw = copy.deepcopy(case.raw)
    raw["scenario"] = scenario
    return build_case(raw, case.source)


def test_load_step_and_ramp_compose(five):
    c = with_scenario(five, {"duration_s": 10.0, "event": [
        {"kind": "load_step", "t": 1.0, "loads": ["LD2"], "scale": 1.2},
        {"kind": "load_ramp", "t": 2.0, "t_end": 4.0, "loads": "all", "scale": 0.9}]})
    d = build_disturbances(c)
    s = d.load_scale(np.array([0.5, 1.0, 1.01, 3.0, 5.0]))
    i2 = c.loads.ids.index("LD2")
    assert np.allclose(s[i2], [1.0, 1.0, 1.2, 1.2 * 0.95, 1.2 * 0.9])
    others = [k for k in range(c.loads.n) if k != i2]
    assert np.allclose(s[others][:, -1], 0.9)
    assert set(d.breakpoints()) == {1.0, 2.0, 4.0}


def test_stochastic_profile_is_seeded_and_has_configured_spread():
    _, m1 = stochastic_profile(3, 0.2, 1.0, 0.05, 0.0, 2000.0)
    _, m2 = stochastic_profile(3, 0.2, 1.0, 0.05, 0.0, 2000.0)
    _, m3 = stochastic_profile(4, 0.2, 1.0, 0.05, 0.0, 2000.0)
    assert np.array_equal(m1, m2) and not np.array_equal(m1, m3)
    assert np.std(m1) == pytest.approx(0.2, rel=0.1)
    # correlation over one tau is about exp(-1)
    lag = 20
    r = np.corrcoef(m1[:-lag], m1[lag:])[0, 1]
    assert r == pytest.approx(np.exp(-1), abs=0.08)


def test_res_step_changes_injected_power(five):
    c = with_scenario(five, {"duration_s": 3.0, "res_profile": [
        {"res": "RES3", "kind": "step", "t": 1.0, "value": 0.5}]})
    res = simulate(c, "primary", 3.0)
    p = res.traj["res_p"] * c.s_base_mva
    t = res.traj["t"]
    assert p[t < 1.0] == pytest.approx(4.0, abs=1e-6)
    assert p[-1] == pytest.approx(2.0, abs=0.02)  # 4 MW halved, through the current-loop lag
    assert np.mean(res.traj["omega"][-20:]) < 1.0  # less RES: the frequency falls


def test_csv_profile(tmp_path, five):
    csv = tmp_path / "pv.csv"
    csv.write_text("t_s,p_mw\n0,4.0\n1,4.0\n2,3.0\n10,3.0\n")
    c = with_scenario(five, {"duration_s": 3.0, "res_profile": [
        {"res": "RES3", "kind": "csv", "path": str(csv)}]})
    d = build_disturbances(c)
    assert np.allclose(d.res_scale(np.array([0.5, 1.5, 2.5]))[0], [1.0, 0.875, 0.75])


def test_bad_csv_profile_is_a_topology_error(tmp_path, five):
    csv = tmp_path / "bad.csv"
    csv.write_text("time,power\n0,1\n")
    c = with_scenario(five, {"duration_s": 3.0, "res_profile": [
        {"res": "RES3", "kind": "csv", "path": str(csv)}]})
    with pytest.raises(TopologyError, match="needs columns t_s,p_mw"):
        build_disturbances(c)


@pytest.mark.parametrize("event,msg", [
    ({"kind": "load_bump", "t": 1.0}, "'kind' must be one of"),
    ({"kind": "load_step", "t": -1.0, "scale": 1.1}, "'t' must be >= 0.0"),
    ({"kind": "load_step", "t": 1.0, "scale": 0.0}, "'scale' must be > 0.0"),
    ({"kind": "line_trip", "t": 1.0, "line": "L9-9"}, "names unknown line 'L9-9'"),
    ({"kind": "load_step", "t": 1.0}, "missing key 'scale'"),
])
def test_bad_events_rejected(five, event, msg):
    with pytest.raises(TopologyError, match=msg):
        with_scenario(five, {"duration_s": 5.0, "event": [event]})


def test_multiscale_profile_has_each_timescale_and_is_seeded():
    """Each component is an exact AR(1) of its correlation time: the lag-tau autocorrelation
    of a long single-component record is exp(-1); the sum's variance is sum sigma_j^2; the
    same seed gives the same record."""
    import numpy as np

    from plant_sim.disturbances import multiscale_profile

    t, m = multiscale_profile(7, [0.1], [2.0], 0.05, 0.0, 20000.0)
    y = m - 1.0
    lag = round(2.0 / 0.05)
    rho = np.corrcoef(y[:-lag], y[lag:])[0, 1]
    assert abs(rho - np.exp(-1.0)) < 0.03
    _, m2 = multiscale_profile(7, [0.02, 0.05], [1.0, 10.0], 0.05, 0.0, 20000.0)
    assert np.std(m2 - 1.0) == pytest.approx(np.hypot(0.02, 0.05), rel=0.1)
    _, again = multiscale_profile(7, [0.02, 0.05], [1.0, 10.0], 0.05, 0.0, 20000.0)
    assert np.array_equal(m2, again) and t[0] == 0.0 and m[0] == 1.0


def test_shipped_hour_scenarios_load_and_the_pv_series_resolves_from_its_file():
    from plant_sim.disturbances import build_disturbances

    for name in ("five_bus_hour", "five_bus_hour_pv"):
        case = load_case("five_bus", name)
        assert case.scenario.duration_s == 3600.0
        d = build_disturbances(case)
        scale = d.res_scale(np.array([0.0, 1800.0]))
        assert scale[0, 0] == 1.0 and 0.5 < scale[0, 1] < 1.5
    pv = build_disturbances(load_case("five_bus", "five_bus_hour_pv"))
    assert pv.res_scale(np.array([60.0]))[0, 0] == pytest.approx(3.915176 / 4.0)


def test_load_scale_equals_the_elementwise_formula(five):
    """Per-event factors as floats at the stage times give numpy's elementwise values
    exactly, for events on some loads and on every load, before, inside and after them."""
    c = with_scenario(five, {"duration_s": 10.0, "event": [
        {"kind": "load_step", "t": 1.0, "loads": ["LD2"], "scale": 1.2},
        {"kind": "load_ramp", "t": 2.0, "t_end": 4.0, "loads": "all", "scale": 0.9},
        {"kind": "load_step", "t": 3.0, "loads": "all", "scale": 1.05}]})
    d = build_disturbances(c)
    assert d.load_event_every == (False, True, True)
    ts = np.array([0.5, 1.0, 1.0 + 1e-12, 2.7, 3.0, 3.5, 4.0, 9.0])
    want = np.ones((c.loads.n, len(ts)))
    for ev in d.load_events:
        if ev.kind == "load_step":
            f = np.where(ts > ev.t, ev.value, 1.0)
        else:
            f = 1.0 + np.clip((ts - ev.t) / (ev.t_end - ev.t), 0.0, 1.0) * (ev.value - 1.0)
        want[ev.targets] *= f
    assert np.array_equal(d.load_scale(ts), want)
    every = with_scenario(five, {"duration_s": 10.0, "event": c.raw["scenario"]["event"][1:]})
    d_every = build_disturbances(every)  # every event on every load: one broadcast row
    assert d_every.load_event_every == (True, True)
    want_every = np.ones((c.loads.n, len(ts)))
    for ev in d_every.load_events:
        if ev.kind == "load_step":
            want_every *= np.where(ts > ev.t, ev.value, 1.0)
        else:
            want_every *= 1.0 + np.clip((ts - ev.t) / (ev.t_end - ev.t), 0.0, 1.0) * (
                ev.value - 1.0)
    assert np.array_equal(d_every.load_scale(ts), want_every)
