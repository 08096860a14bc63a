"""Closed-loop acceptance on the shipped cases: primary droop, conventional AGC, E-AGC."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from eagc.modes import modes
from eagc.outputs import summary_of
from eagc.simulate import simulate
from topology import load_case
from topology.load import build_case

CASES = ["five_bus", "kundur_two_area"]
# kundur's reheat units (T_RH = 7 s) deliver 70 % of a set-point change through the
# reheater: the secondary layers take about 100 s to restore it
DURATIONS = {"five_bus": 60.0, "kundur_two_area": 120.0}


def summary(closed_loop, case, control):
    return summary_of(closed_loop(case, control, DURATIONS[case]))


@pytest.mark.parametrize("case", CASES)
def test_primary_droop_steady_state(closed_loop, case):
    """df = -(dP + sum(K_t/r d)) / sum(K_t/r + D), dP the actual change of load power
    (losses included), d the no-step governor deadbands (the speed is outside them)."""
    c = load_case(case)
    s = summary(closed_loop, case, "primary")
    beta = np.sum(c.gens.K_t / c.gens.r + c.gens.D)
    units = c.gens.units
    band = np.sum(c.gens.K_t / c.gens.r * np.where(units.deadband_step, 0.0, units.deadband))
    d_load = s["load_change_mw"] / c.s_base_mva
    expect_hz = -(d_load + band) / beta * c.f_base_hz
    df = np.array(list(s["freq_dev_final_hz"].values()))
    assert abs(expect_hz) > 0.01  # a real deviation, above 10 mHz
    assert np.all(np.abs(df - expect_hz) < 0.05 * abs(expect_hz))
    # oscillations bounded: small beside the steady-state error, nowhere near growing
    osc = np.array(list(s["osc_rms_mhz"].values())) * 1e-3
    assert np.all(np.isfinite(osc)) and np.all(osc < 0.05 * abs(expect_hz))


@pytest.mark.parametrize("case", CASES)
def test_conventional_agc_restores_frequency_and_ace(closed_loop, case):
    c = load_case(case)
    s = summary(closed_loop, case, "agc")
    assert all(abs(v) < 1e-3 for v in s["freq_dev_final_hz"].values())
    area_load = np.bincount(c.buses.area[c.loads.bus], weights=c.loads.p, minlength=c.n_areas)
    for a, key in enumerate(s["ace_final_mw"]):
        assert abs(s["ace_final_mw"][key]) < 1e-3 * area_load[a] * c.s_base_mva


@pytest.mark.parametrize("case", CASES)
def test_eagc_regulates_and_interaction_variables_settle(closed_loop, case):
    res = closed_loop(case, "eagc", DURATIONS[case])
    s = summary_of(res)
    assert all(abs(v) < 1e-3 for v in s["freq_dev_final_hz"].values())
    t = res.traj["t"]
    last10 = t >= t[-1] - 10.0
    z_r, z_s = res.traj["z_r"], res.traj["z_s"]
    # z_r and z_s settle to constants: their rates (the area/system net imbalance) go to 0
    assert np.all(np.ptp(z_r[last10], axis=0) < 1e-3 * np.max(np.abs(z_r), axis=0))
    assert np.ptp(z_s[last10]) < 1e-3 * np.max(np.abs(z_s))
    rate_r = np.gradient(z_r, t, axis=0)
    disturbance = abs(s["load_change_mw"]) / load_case(case).s_base_mva
    assert np.all(np.abs(rate_r[-1]) < 1e-3 * disturbance)
    # the settled values are nonzero: they hold the correction each layer supplies
    assert np.all(np.abs(z_r[-1]) > 1e-4)


@pytest.mark.parametrize("case", CASES)
def test_eagc_steady_state_is_unique(closed_loop, case):
    """Start the interaction variables elsewhere: the same split and the same z_r, z_s."""
    c = load_case(case)
    base = closed_loop(case, "eagc", DURATIONS[case])
    rng = np.random.default_rng(7)
    z0 = 0.02 * rng.standard_normal(c.gens.n)
    other = simulate(c, "eagc", DURATIONS[case], initial_z_c=z0)
    a, b = summary_of(base), summary_of(other)
    ga = np.array(list(a["gen_change_mw"].values()))
    gb = np.array(list(b["gen_change_mw"].values()))
    assert np.allclose(ga, gb, rtol=1e-3, atol=1e-4 * np.abs(ga).max())
    assert np.allclose(base.traj["z_r"][-1], other.traj["z_r"][-1], rtol=2e-3, atol=1e-6)
    assert base.traj["z_s"][-1] == pytest.approx(other.traj["z_s"][-1], rel=2e-3)
    # within an area the load change is split by the cost weights: dP_i R_i equal
    for area in range(c.n_areas):
        gi = c.area_gens(area)
        weighted = ga[gi] * c.gens.R[gi]
        assert np.allclose(weighted, weighted[0], rtol=1e-2)


@pytest.mark.parametrize("case", CASES)
def test_cheaper_generator_takes_larger_share(closed_loop, case):
    c = load_case(case)
    base = summary(closed_loop, case, "eagc")
    raw = copy.deepcopy(c.raw)
    raw["generator"][0]["eagc_R"] = raw["generator"][0].get("eagc_R", 1.0) / 2
    cheaper = summary_of(simulate(build_case(raw, c.source), "eagc", DURATIONS[case]))
    g0 = str(c.gens.ids[0])
    assert cheaper["gen_share"][g0] > base["gen_share"][g0] * 1.2
    assert all(abs(v) < 1e-3 for v in cheaper["freq_dev_final_hz"].values())


@pytest.mark.parametrize("case", CASES)
def test_eagc_damps_oscillations_more_than_agc(closed_loop, case):
    agc = summary(closed_loop, case, "agc")["osc_rms_mhz"]
    eagc = summary(closed_loop, case, "eagc")["osc_rms_mhz"]
    assert max(eagc.values()) < max(agc.values())
    assert all(eagc[g] < agc[g] for g in agc)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("control", ["primary", "agc", "eagc"])
def test_exactly_one_zero_eigenvalue(case, control):
    m = modes(load_case(case), control)
    assert m.zero_count() == 1
    others = m.eigenvalues[np.abs(m.eigenvalues) >= 1e-6]
    assert np.all(others.real < 0)
    # the zero mode is the angle reference: the rotor angles participate in it
    k = int(np.argmin(np.abs(m.eigenvalues)))
    assert m.top_states(k, 1)[0][0].startswith("delta")


def test_component_layer_adds_damping_to_electromechanical_modes():
    c = load_case("five_bus")
    def least_damped(control):
        m = modes(c, control)
        sel = (m.freq_hz > 0.5) & (m.freq_hz < 5.0)
        return np.min(m.damping[sel]), np.min(m.freq_hz[sel]), np.max(m.freq_hz[sel])
    z_p, lo, hi = least_damped("primary")
    z_e, _, _ = least_damped("eagc")
    assert 2.0 <= lo and hi <= 5.0  # lightly damped modes in the 2-5 Hz range
    assert z_p < 0.01  # lightly damped under primary control
    assert z_e > 5 * z_p


def test_numpy_bandpass_equals_scipy_butterworth_filtfilt():
    """recordings.bandpass (what osc_rms_mhz uses) against scipy.signal's butter + sosfiltfilt."""
    from scipy.signal import butter, sosfilt, sosfiltfilt

    from recordings.bandpass import butter_bandpass_sos
    from recordings.bandpass import sosfiltfilt as ours

    rng = np.random.default_rng(3)
    drift = np.cumsum(rng.normal(size=(2000, 3)), axis=0) * 1e-3
    for low, high in [(0.02, 0.2), (0.1, 0.5), (0.3, 0.95)]:
        x = drift + np.sin(0.5 * (low + high) * np.pi * np.arange(2000))[:, None]  # mid-band
        ref = butter(4, [low, high], btype="bandpass", output="sos")
        sos = butter_bandpass_sos(4, low, high)
        imp = np.zeros(400)
        imp[0] = 1.0
        assert np.max(np.abs(sosfilt(sos, imp) - sosfilt(ref, imp))) < 1e-12  # same filter
        y, y_ref = ours(sos, x), sosfiltfilt(ref, x, axis=0)
        assert np.max(np.abs(y - y_ref)) < 1e-10 * np.max(np.abs(y_ref))
        assert np.max(np.abs(y_ref)) > 0.1  # the band really passes something
    # many channels go through the cascade at once: the same numbers, channel for channel
    from recordings import bandpass

    many = np.cumsum(rng.normal(size=(600, bandpass.COLUMNS_AT_ONCE + 3)), axis=0)
    sos = butter_bandpass_sos(4, 0.05, 0.4)
    together = ours(sos, many)
    for c in (0, 7, many.shape[1] - 1):
        assert np.array_equal(together[:, c], ours(sos, many[:, c]))
    assert np.max(np.abs(together - sosfiltfilt(sos, many, axis=0))) < 1e-10 * np.max(
        np.abs(together))
    with pytest.raises(ValueError, match="band edges"):
        butter_bandpass_sos(4, 0.5, 0.2)
