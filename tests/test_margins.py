"""The sampled-data model of the closed loop (eagc.margins) against the nonlinear lock-step
runs it predicts: a small load step's response, and where a delay makes the loop unstable."""

from __future__ import annotations

import numpy as np
import pytest

from eagc.inprocess import record_in_process
from eagc.margins import (
    LINKS,
    delay_margin,
    discrete_plant,
    envelope_growth,
    linear_response,
    sampled_loop,
)
from recordings.report import load_run
from topology import load_case
from wire.impair import command_line_rule

SMALL_STEP = """
[scenario]
duration_s = 20.0

[[scenario.event]]
kind = "load_step"
t = 1.0
loads = "all"
scale = 1.002
"""


def _run(case, control, delay_s, duration, path):
    rule = command_line_rule(delay_s, None, None)
    record_in_process(case, control, path, duration, impairments=(rule,) if rule else ())
    return load_run(path, case).traj


@pytest.mark.parametrize("control,delay_ms", [("eagc", 0), ("eagc", 60), ("agc", 300)])
def test_linear_model_predicts_a_small_step(tmp_path, control, delay_ms):
    """The discrete model's response to a 0.2 % load step equals the nonlinear run's to
    small-signal accuracy, delays included (every link, as --delay gives them)."""
    sc = tmp_path / "small.toml"
    sc.write_text(SMALL_STEP)
    case = load_case("five_bus", str(sc))
    traj = _run(case, control, delay_ms / 1e3, 20.0, tmp_path / "run.mcap")
    df_sim = traj["area_freq"] - 1.0
    ticks = round(delay_ms / 20)
    loop = sampled_loop(case, control, dict.fromkeys(LINKS, ticks))
    d = np.full(case.loads.n, 0.002)
    y = linear_response(loop, d, step_tick=50, n_ticks=len(df_sim) - 1)
    na = case.n_areas
    df_lin = y[:, case.gens.n + na:]
    scale = np.max(np.abs(df_sim))
    assert scale > 1e-5  # the step is seen (pu)
    err = np.max(np.abs(df_lin - df_sim)) / scale
    assert err < 0.02, f"linear vs nonlinear frequency: {100 * err:.2f} % of the peak"
    # the tie flows after the network's own transient (the model keeps the fast network
    # modes' d.c. gain only: they settle within a few ticks of the step)
    after = slice(50 + 5, None)
    tie_sim = (traj["tie_export"] - traj["tie_export"][0])[after]
    tie_lin = y[after, case.gens.n:case.gens.n + na]
    err_tie = np.max(np.abs(tie_lin - tie_sim)) / np.max(np.abs(tie_sim))
    assert err_tie < 0.05, f"linear vs nonlinear tie flow: {100 * err_tie:.2f} % of the peak"


def test_five_bus_margin_is_the_measured_onset(tmp_path):
    """The predicted delay margin of E-AGC on five_bus (every link delayed) is where the
    nonlinear run starts to grow: decaying at the last stable delay, growing one tick above
    it, at the predicted rate (log|mu| / lifted period) within 20 %. A small step keeps the
    run at the operating point the model is linearised about (the shipped 10 % step moves
    it enough to halve the slow growth right at the margin)."""
    sc = tmp_path / "small.toml"
    sc.write_text(SMALL_STEP)
    case = load_case("five_bus", str(sc))
    plant = discrete_plant(case, 0.02)
    mg = delay_margin(case, "eagc", "all", 1.0, plant=plant)
    assert mg.onset_ticks == mg.stable_ticks + 1
    rate = float(mg.onset_modes.rate[0])
    assert rate > 0
    measured = {}
    for ticks in (mg.stable_ticks, mg.onset_ticks):
        traj = _run(case, "eagc", ticks * 0.02, 120.0, tmp_path / f"d{ticks}.mcap")
        f = traj["area_freq"][:, 0]
        # peak-to-peak swing of the first 30 s, the 30 s before the last and the last 30 s
        first, early, late = np.ptp(f[:1500]), np.ptp(f[-3000:-1500]), np.ptp(f[-1500:])
        measured[ticks] = (late / first, late / early, envelope_growth(traj["t"], f, 60.0))
    assert measured[mg.stable_ticks][0] < 1e-6  # decayed to round-off
    _, ratio, growth = measured[mg.onset_ticks]
    assert ratio > 1.0
    assert growth == pytest.approx(rate, rel=0.2)


PULSE = """
[scenario]
duration_s = 300.0

[[scenario.event]]
kind = "load_step"
t = 1.0
loads = "all"
scale = 1.0001

[[scenario.event]]
kind = "load_step"
t = 2.0
loads = "all"
scale = 0.9999000099990001
"""


def test_five_bus_agc_onset_by_its_dominant_mode(tmp_path):
    """AGC's margin on five_bus sits on a slow mode (0.03 Hz, rates of 10^-4/s near the
    margin), too slow for an envelope fit: the matrix pencil of the area frequencies,
    sampled once per lifted period after a 0.01 % load pulse (the plant returns to the
    operating point of the linearisation), gives its rate. It is negative at the predicted
    margin, positive one tick above, and within 20 % of log|mu| / period at both."""
    from eagc.margins import loop_modes
    from eagc.modefit import matrix_pencil, periodic_channels

    sc = tmp_path / "pulse.toml"
    sc.write_text(PULSE)
    case = load_case("five_bus", str(sc))
    plant = discrete_plant(case, 0.02)
    mg = delay_margin(case, "agc", "all", 10.0, plant=plant)
    assert mg.onset_ticks == mg.stable_ticks + 1
    for ticks, sign in ((mg.stable_ticks, -1), (mg.onset_ticks, 1)):
        loop = sampled_loop(case, "agc", dict.fromkeys(LINKS, ticks), plant)
        m = loop_modes(loop, vectors=False)
        traj = _run(case, "agc", ticks * 0.02, 300.0, tmp_path / f"d{ticks}.mcap")
        late = traj["t"] >= 100.0
        fit = matrix_pencil(periodic_channels(traj["area_freq"][late] - 1.0, loop.L),
                            m.period_s)
        rate = fit.rate[fit.nearest(m.mu[0])]
        assert np.sign(rate) == np.sign(m.rate[0]) == sign
        assert rate == pytest.approx(m.rate[0], rel=0.2)


def test_a_margin_search_tells_each_delay_it_tries(monkeypatch, capsys):
    """delay_margin reports every delay it tries with its spectral radius: the last stable
    one and the first unstable one among them are the margin it returns; the verb's
    printer says such steps on stderr once the work has taken PROGRESS_AFTER_S."""
    import re

    import eagc.verbs.recording as verbs

    case = load_case("five_bus")
    said: list[str] = []
    m = delay_margin(case, "eagc", "all", 2.0, progress=said.append)
    tried = {round(float(d) / 1e3 / m.tick): float(r) for d, r in
             (re.fullmatch(r"all: (\S+) ms, spectral radius (\S+)", s).groups() for s in said)}
    assert m.onset_ticks is not None and tried[m.onset_ticks] > 1.0
    assert tried[m.stable_ticks] <= 1.0
    assert all(r <= 1.0 for d, r in tried.items() if d <= m.stable_ticks)
    assert m.radii.keys() == tried.keys()  # and the margin keeps what it said
    assert all(abs(m.radii[d] - r) <= 5e-7 for d, r in tried.items())
    monkeypatch.setattr(verbs, "PROGRESS_AFTER_S", 0.0)
    show = verbs.slow_steps("eagc margins")
    show(said[0])
    show(said[1])  # within PROGRESS_EVERY_S of the last line: not said
    assert capsys.readouterr().err.splitlines() == [f"eagc margins: {said[0]} (0 s)"]


def test_the_area_loops_rate_sets_the_margin():
    """An area's LQR closes dz_r/dt = -sum(K_r) z_r; the faster that loop
    ([control.eagc] area_rate_per_s), the less delay E-AGC holds on five_bus: from 200 ms at
    0.5/s to none at 16/s, where the first tick of delay makes a 1.5 Hz mode grow (the
    mechanism that makes ACTIVSg2000's defaults, up to 12/s, fail at one tick:
    docs/results.md)."""
    import copy

    from topology.load import build_case

    base = load_case("five_bus")
    plant = discrete_plant(base, 0.02)
    margins = {}
    for rate in (0.5, 2.0, 8.0, 16.0):
        raw = copy.deepcopy(base.raw)
        raw.setdefault("control", {}).setdefault("eagc", {})["area_rate_per_s"] = rate
        margins[rate] = delay_margin(build_case(raw, base.source), "eagc", "all", 1.0,
                                     plant=plant)
    ticks = [m.stable_ticks for m in margins.values()]
    assert ticks == sorted(ticks, reverse=True) and ticks[0] >= 5 * max(ticks[-2], 1)
    fastest = margins[16.0]
    assert fastest.stable_ticks == 0 and fastest.onset_ticks == 1
    assert fastest.onset_modes.rate[0] > 0.5  # growing fast, not a marginal crossing


def test_the_margins_verb_names_each_areas_loop_rate():
    """eagc margins says each area's sum(K_r) under E-AGC (ieee39: sqrt(3), sqrt(2),
    sqrt(5) at Q_r = 1), and none under AGC."""
    import json
    import subprocess
    import sys

    def run(control):
        res = subprocess.run([sys.executable, "-m", "eagc.cli", "margins", "ieee39", "--control",
                              control, "--link", "measurement", "--max-delay", "40ms", "--json"],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout)

    rates = run("eagc")["area_rate_per_s"]
    assert rates == pytest.approx({"1": 3**0.5, "2": 2**0.5, "3": 5**0.5}, rel=1e-6)
    assert "area_rate_per_s" not in run("agc")

