"""Figures: a long run drawn as its envelope keeps every extreme and every gap."""

from __future__ import annotations

import numpy as np

from eagc.figures import envelope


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
