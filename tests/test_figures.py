"""Figures: a long run drawn as its envelope keeps every extreme and every gap; many units
are drawn as their band, their mean and the unit that strays furthest."""

from __future__ import annotations

import warnings

import numpy as np

from eagc.figures import LEGEND_UNITS, band_envelope, draw_units, envelope, plot_run, unit_band


def test_envelope_keeps_extremes_in_time_order_and_short_series_whole():
    t = 0.02 * np.arange(180_001)
    y = np.sin(t / 7.0) + 0.01 * np.random.default_rng(0).standard_normal(len(t))
    y[123_457] = -5.0  # a nadir between samples of any regular decimation
    tt, yy = envelope(t, y, buckets=1000)
    assert len(tt) <= 2 * 1000 + 180_001 % 1000 + 1
    assert yy.min() == -5.0 and yy.max() == y.max()
    assert tt[np.argmin(yy)] == t[123_457]
    assert np.all(np.diff(tt) >= 0)  # in time order
    for a, b in ((0, 10_000), (90_000, 90_180)):  # each bucket's extremes are the series'
        inside = (t >= t[a]) & (t < t[b])
        shown = (tt >= t[a]) & (tt < t[b])
        assert yy[shown].max() <= y[inside].max() and yy[shown].min() >= y[inside].min()
    short_t, short_y = t[:500], y[:500]
    assert envelope(short_t, short_y, buckets=1000)[1] is short_y


def test_envelope_keeps_a_gap_where_nothing_was_sent():
    t = np.arange(100_000) * 0.02
    y = np.ones(len(t))
    y[40_000:60_000] = np.nan  # a process gone: no samples
    tt, yy = envelope(t, y, buckets=1000)
    assert np.isnan(yy[(tt > t[41_000]) & (tt < t[59_000])]).all()
    assert np.all(yy[(tt < t[39_000]) | (tt > t[61_000])] == 1.0)


def test_unit_band_is_lowest_mean_highest_and_names_the_unit_that_strays_furthest():
    t = np.arange(1000) * 0.02
    y = np.tile(np.sin(t)[:, None], (1, 30)) + np.linspace(-0.1, 0.1, 30)  # 30 units
    y[500:520, 17] += 2.0  # one unit's excursion
    y[100:300, 3] = np.nan  # a unit's agent gone: no samples
    y[700, :] = np.nan  # a tick with none at all
    lo, mean, hi, far = unit_band(y)
    assert far == 17
    ok = ~np.isnan(y).all(axis=1)
    assert np.allclose(lo[ok], np.nanmin(y[ok], axis=1))
    assert np.allclose(hi[ok], np.nanmax(y[ok], axis=1))
    assert np.allclose(mean[ok], np.nanmean(y[ok], axis=1))
    assert np.isnan(lo[700]) and np.isnan(hi[700]) and np.isnan(mean[700])
    assert hi[510] == y[510, 17]


def test_band_envelope_keeps_the_band_whole_and_short_bands_as_they_are():
    t = 0.02 * np.arange(100_003)
    lo = -1 - np.abs(np.sin(t / 5.0))
    hi = 1 + np.abs(np.cos(t / 3.0))
    lo[77_777], hi[33_333] = -9.0, 9.0  # extremes between samples of any decimation
    tb, lb, hb = band_envelope(t, lo, hi, buckets=1000)
    assert len(tb) == len(lb) == len(hb) <= 1000 + 100_003 % 1000
    assert lb.min() == -9.0 and hb.max() == 9.0
    assert np.all(np.diff(tb) > 0)
    assert np.all(lb <= hb)
    t5, lo5, hi5 = t[:500], lo[:500], hi[:500]
    short = band_envelope(t5, lo5, hi5, buckets=1000)
    assert short[0] is t5 and short[1] is lo5 and short[2] is hi5


def test_many_units_are_drawn_as_a_band_with_a_short_legend_and_few_one_line_each():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(2000) * 0.02
    for n, entries in ((LEGEND_UNITS, LEGEND_UNITS), (432, 3)):
        y = np.outer(np.sin(t), np.linspace(0.5, 1.5, n))
        fig, ax = plt.subplots()
        draw_units(ax, t, y, [f"G{i}" for i in range(n)])
        legend = ax.legend()
        labels = [x.get_text() for x in legend.get_texts()]
        plt.close(fig)
        assert len(labels) == entries
        if n > LEGEND_UNITS:  # the band, the mean and the unit furthest from it
            assert labels[0].startswith("432 units") and labels[2].startswith("G431")


def test_a_run_of_432_units_draws_without_a_layout_warning(tmp_path):
    n, m = 432, 1001
    t = np.arange(m) * 0.02
    rng = np.random.default_rng(1)
    traj = {"t": t, "omega": 1 + 1e-4 * rng.standard_normal((m, n)),
            "v_cmd": 1e-3 * rng.standard_normal((m, n)),
            "tie_export": rng.standard_normal((m, 8)), "z_r": rng.standard_normal((m, 8)),
            "z_s": rng.standard_normal(m)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a legend of 432 entries made tight_layout warn
        path = plot_run(traj, tmp_path / "f.png", title="432 units", f_base_hz=60.0,
                        s_base_mva=100.0, gen_ids=[f"G{i}" for i in range(n)],
                        area_ids=list(range(1, 9)))
    assert path.stat().st_size > 10_000
