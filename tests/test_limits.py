"""Units that cannot deliver: every layer respects P_min/P_max and ramp rates, re-shares to the
units with headroom, and no integrator winds up (issue: units a utility would recognise)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.area import AgcParams, AgcState, AreaState, agc_step, area_params, area_step
from agents.component import ComponentParams, component_step, initial_component_state
from agents.limits import DOWN, FREE, UP, command_range, water_fill
from eagc.simulate import simulate
from recordings.mcapio import iter_messages
from recordings.trajectory import trajectories
from topology import load_case
from topology.load import build_case
from topology.load import load_case as load_case_file

FIVE_BUS = load_case("five_bus")
S_B = FIVE_BUS.s_base_mva


def _five_bus(p_max_mw: dict[str, float] | None = None, anti_windup: bool = True,
              events: list[dict] | None = None):
    raw = copy.deepcopy(FIVE_BUS.raw)
    for g in raw["generator"]:
        if p_max_mw and g["id"] in p_max_mw:
            g["p_max_mw"] = p_max_mw[g["id"]]
    raw.setdefault("control", {})["anti_windup"] = anti_windup
    if events is not None:
        raw["scenario"]["event"] = events
    return build_case(raw, FIVE_BUS.source)


# --- the laws alone ---------------------------------------------------------------------

bounds = st.lists(st.tuples(st.floats(0.05, 5.0), st.floats(0.0, 0.5), st.floats(0.0, 0.5)),
                  min_size=1, max_size=6)


@given(bounds, st.floats(-3.0, 3.0))
def test_water_fill_meets_the_total_within_every_range(units, total):
    w = np.array([u[0] for u in units])
    lo, hi = -np.array([u[1] for u in units]), np.array([u[2] for u in units])
    v = water_fill(total, w, lo, hi)
    assert np.all(v <= hi + 1e-12) and np.all(v >= lo - 1e-12)
    assert np.sum(v) == pytest.approx(np.clip(total, lo.sum(), hi.sum()), abs=1e-9)
    free = (v < hi - 1e-9) & (v > lo + 1e-9)
    if free.sum() >= 2:  # the units with headroom keep the LQR's proportions
        ratio = v[free] / w[free]
        assert np.allclose(ratio, ratio[0], rtol=1e-7, atol=1e-12)


def _water_fill_every_point(total, w, lo, hi):
    """water_fill's reference: g evaluated at every breakpoint, the first piece that holds
    the total (what water_fill finds by bisection)."""
    act = w > 0
    out = np.zeros_like(w)
    lo_a, hi_a, w_a = lo[act], hi[act], w[act]
    if total >= hi_a.sum() or total <= lo_a.sum():
        out[act] = hi_a if total >= hi_a.sum() else lo_a
        return out
    marks = np.unique(np.concatenate([lo_a / w_a, hi_a / w_a]))
    points = np.concatenate([[marks[0] - 1.0], marks, [marks[-1] + 1.0]])
    g = np.array([np.clip(w_a * p, lo_a, hi_a).sum() for p in points])
    i = int(np.argmax((g[:-1] <= total) & (total <= g[1:])))
    mid = 0.5 * (points[i] + points[i + 1])
    free = (w_a * mid > lo_a) & (w_a * mid < hi_a)
    lam = points[i] + (total - g[i]) / np.sum(w_a[free])
    out[act] = np.clip(w_a * lam, lo_a, hi_a)
    return out


def test_water_fill_finds_the_piece_every_point_would():
    """The bisection over g's breakpoints gives what evaluating g at all of them gives, to
    the bit, for areas of up to 400 units (some not live, some with an empty range), and
    totals at a breakpoint."""
    rng = np.random.default_rng(3)
    for trial in range(400):
        n = int(rng.integers(1, 400))
        w = rng.uniform(0.1, 2.0, n) * (rng.random(n) > 0.1)
        lo, hi = -rng.uniform(0, 1, n), rng.uniform(0, 1, n)
        hi[rng.random(n) < 0.1] = 0.0
        if not (w > 0).any():
            continue
        act = w > 0
        total = (rng.uniform(-1.2, 1.2) * hi[act].sum() if trial % 4
                 else float(np.clip(w[act] * (hi[act] / w[act])[0], lo[act], hi[act]).sum()))
        assert np.array_equal(water_fill(total, w, lo, hi),
                              _water_fill_every_point(total, w, lo, hi)), trial


def test_water_fill_without_binding_bounds_is_the_plain_split():
    w = np.array([1.0, 2.0, 1.0])
    v = water_fill(0.4, w, np.full(3, -1.0), np.full(3, 1.0))
    assert np.allclose(v, 0.4 * w / w.sum())


def test_command_range_contains_the_operating_point():
    lo, hi = command_range(np.array([0.5, 0.9]), np.array([0.1, 0.0]), np.array([0.8, 0.85]))
    assert np.allclose(lo, [-0.4, -0.9]) and np.allclose(hi, [0.3, 0.0])


def _unit(**kw) -> ComponentParams:
    base = dict(p_ref=0.2, K_t=0.14, r=0.05, period=0.02, washout=2.0, gain=1.0, u_max=0.1,
                v_min=-0.2, v_max=0.05, ramp_up=0.01, ramp_down=0.02)
    base.update(kw)
    return ComponentParams(**base)


def test_command_follows_the_generation_rate_constraint_and_range():
    prm = _unit()
    st_ = initial_component_state(1)
    st_ = type(st_)(*(float(x[0]) for x in (st_.p_e_lowpass, st_.z_c, st_.v_applied,
                                              st_.limited)))
    applied, flags = [], []
    for _ in range(400):  # a step request far beyond the range
        st_, _ = component_step(prm, st_, prm.p_ref, 1.0, local_control=False)
        applied.append(st_.v_applied)
        flags.append(st_.limited)
    slope = np.diff(applied) / prm.period
    assert np.max(slope) <= prm.ramp_up * (1 + 1e-9)  # never faster than its GRC
    assert applied[0] == pytest.approx(prm.ramp_up * prm.period)
    assert max(applied) == pytest.approx(prm.v_max) and applied[-1] == pytest.approx(prm.v_max)
    assert set(flags) == {UP}
    for _ in range(800):  # and down, at its own rate, to P_min
        st_, _ = component_step(prm, st_, prm.p_ref, -1.0, local_control=False)
        applied.append(st_.v_applied)
    slope = np.diff(applied[400:]) / prm.period
    assert np.min(slope) >= -prm.ramp_down * (1 + 1e-9)
    assert applied[-1] == pytest.approx(prm.v_min) and st_.limited == DOWN


def test_z_c_holds_while_its_unit_is_cut_and_delivers_more():
    """Droop pushes P_e above the command at P_max: without anti-windup z_c runs away."""
    held, wound = _unit(), _unit(anti_windup=False)
    out = {}
    for name, prm in (("held", held), ("wound", wound)):
        st_ = initial_component_state(1)
        for _ in range(500):
            st_, _ = component_step(prm, st_, np.array([prm.p_ref + 0.06]), np.array([1.0]),
                                    local_control=False)
        out[name] = float(st_.z_c[0])
    assert abs(out["held"]) < 0.01 * abs(out["wound"])
    assert out["wound"] < -0.05


def test_area_reshares_to_units_with_headroom():
    prm = area_params(0.1, 0.0, 1.0, np.array([1.0, 1.0]), v_min=np.array([-1.0, -1.0]),
                      v_max=np.array([0.01, 1.0]))
    free = area_params(0.1, 0.0, 1.0, np.array([1.0, 1.0]))
    z_c = np.array([-0.05, -0.05])
    _, v = area_step(prm, AreaState(0.0, 0.0), z_c, tie_export=0.0, v_s=0.0)
    _, v_free = area_step(free, AreaState(0.0, 0.0), z_c, tie_export=0.0, v_s=0.0)
    assert v[0] == pytest.approx(0.01)  # at its P_max
    assert v.sum() == pytest.approx(v_free.sum())  # the other takes the rest
    assert v[1] == pytest.approx(v_free.sum() - 0.01)


def test_area_integral_does_not_wind_up_beyond_what_its_units_can_deliver():
    bounded = area_params(0.1, 0.0, 1.0, np.array([1.0, 1.0]), v_min=np.full(2, -0.02),
                          v_max=np.full(2, 0.02))
    unbounded = area_params(0.1, 0.0, 1.0, np.array([1.0, 1.0]), v_min=np.full(2, -0.02),
                            v_max=np.full(2, 0.02), anti_windup=False)
    states = {}
    for name, prm in (("bounded", bounded), ("unbounded", unbounded)):
        s, z_c = AreaState(0.0, 0.0), np.zeros(2)
        for _ in range(300):  # 30 s importing 0.1 pu more than scheduled: short of reserve
            s, v = area_step(prm, s, z_c, tie_export=-0.1, v_s=0.0)
        states[name] = (s, v)
    s, v = states["bounded"]
    assert v == pytest.approx([0.02, 0.02])
    assert -bounded.gain.sum() * s.z_r == pytest.approx(0.04)  # sits at the bound, not past it
    assert states["unbounded"][0].z_r < 50 * s.z_r  # without anti-windup it ran away
    # the need reverses: the bounded area leaves the limit on its first period
    _, v = area_step(bounded, s, np.zeros(2), tie_export=0.05, v_s=0.0)
    assert v.sum() < 0.04


def test_area_integral_holds_while_every_unit_is_rate_limited():
    prm = area_params(0.1, 0.0, 1.0, np.array([1.0, 1.0]), v_min=np.full(2, -1.0),
                      v_max=np.full(2, 1.0))
    s = AreaState(0.0, 0.0)
    s1, _ = area_step(prm, s, np.zeros(2), -0.1, 0.0, limited=np.array([UP, UP]))
    assert s1.tie_integral == 0.0
    s2, _ = area_step(prm, s, np.zeros(2), -0.1, 0.0, limited=np.array([UP, FREE]))
    assert s2.tie_integral == pytest.approx(-0.01)


def test_agc_limits_to_what_the_units_deliver_and_reshares():
    prm = AgcParams(period=2.0, tie_schedule=0.0, bias=10.0, kp=0.0, ki=0.5, limit=1.0,
                    participation=np.array([0.5, 0.5]), v_min=np.full(2, -0.1),
                    v_max=np.array([0.01, 0.05]))
    s = AgcState(0.0, 0.0)
    for _ in range(20):
        s, v = agc_step(prm, s, tie_export=-0.1, freq=1.0)
    assert v == pytest.approx([0.01, 0.05])
    assert prm.ki * -s.integral == pytest.approx(0.06)  # back-calculated to the capacity
    _, v = agc_step(prm, AgcState(0.0, 0.0), tie_export=-0.01, freq=1.0)
    assert v == pytest.approx([0.005, 0.005])  # 0.01 in all: within the ranges, plain split
    _, v3 = agc_step(prm, AgcState(0.0, 0.0), tie_export=-0.06, freq=1.0)
    assert v3 == pytest.approx([0.01, 0.05])  # 0.06: G1's half beyond its range goes to G2
    held, _ = agc_step(prm, AgcState(0.0, 0.0), -0.01, 1.0, limited=np.array([UP, UP]))
    assert held.integral == 0.0


# --- the closed loop --------------------------------------------------------------------


@pytest.mark.parametrize("control,duration", [("agc", 120.0), ("eagc", 60.0)])
def test_unit_at_p_max_stops_there_and_its_area_takes_the_rest(control, duration):
    """G1 has 0.2 MW of reserve for a 10 % load step: it ends at P_max, G2 covers the rest
    of area 1, and the frequency is restored."""
    case = _five_bus({"G1": 2.7})
    res = simulate(case, control, duration)
    p_ref = res.controllers.component.p_ref
    p_m = (res.traj["p_m"] + p_ref) * S_B  # MW
    g1, g2 = p_m[:, 0], p_m[:, 1]
    assert g1[-1] == pytest.approx(2.7, abs=2e-3)
    free = simulate(_five_bus(), control, duration)
    p_m_free = (free.traj["p_m"] + p_ref) * S_B
    area1_gain = (g1[-1] + g2[-1]) - (p_m[0, 0] + p_m[0, 1])
    area1_gain_free = (p_m_free[-1, 0] + p_m_free[-1, 1]) - (p_m_free[0, 0] + p_m_free[0, 1])
    assert area1_gain == pytest.approx(area1_gain_free, rel=0.02)  # G2 took the rest
    assert np.max(np.abs(res.traj["area_freq"][-1] - 1.0)) * 60e3 < 1.0  # mHz


REMOVED_AT = 40.0
STEP_AND_BACK = [dict(kind="load_step", t=1.0, loads="all", scale=1.1),
                 dict(kind="load_step", t=REMOVED_AT, loads="all", scale=1 / 1.1)]


def _settling_after(res, t0: float, band_mhz: float) -> float:
    t = res.traj["t"]
    df = np.abs(res.traj["area_freq"] - 1.0).max(axis=1) * 60e3
    late = np.flatnonzero((t > t0) & (df > band_mhz))
    return float(t[late[-1]] - t0) if late.size else 0.0


@pytest.mark.parametrize("control", ["agc", "eagc"])
def test_without_reserve_controllers_hold_and_recover_without_windup(control):
    """Area 1 has 0.2 MW of reserve for a 0.5 MW share: Lemma 1's bound is violated, the
    frequency cannot be restored, and nothing winds up: when the load step is removed the
    recovery takes as long as it does with no limits at all (with anti-windup switched off
    the integrators wound up and the frequency stays off for the rest of the run)."""
    short = {"G1": 2.6, "G2": 2.6}
    held = simulate(_five_bus(short, events=STEP_AND_BACK), control, 100.0)
    free = simulate(_five_bus(events=STEP_AND_BACK), control, 100.0)
    wound = simulate(_five_bus(short, anti_windup=False, events=STEP_AND_BACK), control, 100.0)
    before = np.searchsorted(held.traj["t"], REMOVED_AT - 1.0)
    assert np.all((held.traj["area_freq"][before] - 1.0) * 60e3 < -20.0)  # not restorable
    settle_free = _settling_after(free, REMOVED_AT, 10.0)
    assert _settling_after(held, REMOVED_AT, 10.0) <= settle_free + 1.0
    assert _settling_after(wound, REMOVED_AT, 10.0) > 50.0  # stays off: the check can fail


def test_lockstep_equals_monolithic_with_a_unit_at_its_limit(tmp_path):
    """The limit flags travel in z_c: the distributed run acts on them as simulate does."""
    text = open(FIVE_BUS.source).read()
    limited = text.replace('id = "G1"\nbus = 1\nmva = 3.5\np_mw = 2.5\n',
                           'id = "G1"\nbus = 1\nmva = 3.5\np_mw = 2.5\np_max_mw = 2.6\n')
    assert limited != text
    path = tmp_path / "five_bus_limited.toml"
    path.write_text(limited)
    for control, duration in (("eagc", 20.0), ("agc", 20.0)):
        out = tmp_path / control
        res = subprocess.run([sys.executable, "-m", "eagc.cli", "run", str(path), "--control",
                              control, "--duration", str(duration), "--out", str(out),
                              "--quiet"], capture_output=True, text=True, timeout=240)
        assert res.returncode == 0, res.stderr
        case = load_case_file(str(path))
        dist = trajectories(case, [(k, d) for k, d, *_ in iter_messages(out / "run.mcap")])
        run = simulate(case, control, duration)
        mono = run.traj
        for key in ("omega", "u", "z_r", "z_s"):
            assert np.max(np.abs(dist[key] - mono[key])) <= 1e-9, key
        assert np.max(mono["v_cmd"][:, 0]) == pytest.approx(run.controllers.component.v_max[0],
                                                            rel=1e-12)  # it bound
        assert json.loads((out / "summary.json").read_text())["messages"]["lost"] == 0
