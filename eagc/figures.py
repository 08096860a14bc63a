"""Figures of a run (PNG, matplotlib's Agg backend; no display needed)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np


def save_figure(fig, path: Path) -> None:
    """Save a figure whole or not at all (a temporary file beside it, then a rename)."""
    from eagc.safefiles import atomic_path

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, dpi=110)


ENVELOPE_POINTS = 4000  # a line of more samples is drawn as this many buckets' min and max
LEGEND_UNITS = 12  # more units than this are drawn as their band, mean and extreme unit


def unit_band(y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Across the units (columns) of ``y`` (time x units): the lowest and highest value at
    each time, their mean, and the unit that strays furthest from the mean at any time
    (its column). NaN samples (nothing was sent) are left out; a time with none is NaN."""
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: NaN, as wanted
        lo, hi, mean = np.nanmin(y, axis=1), np.nanmax(y, axis=1), np.nanmean(y, axis=1)
        stray = np.nan_to_num(np.abs(y - mean[:, None]), nan=-1.0).max(axis=0)
    return lo, mean, hi, int(np.argmax(stray))


def band_envelope(t: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  buckets: int = ENVELOPE_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, lo, hi) to fill for a long band: each of ``buckets`` equal runs of samples as its
    lowest ``lo`` and highest ``hi``, at the run's first time (as ``envelope``, every
    extreme kept). Short series come back as they are."""
    n = len(t)
    if n <= 2 * buckets:
        return t, lo, hi
    m = (n // buckets) * buckets
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN run stays a gap
        blo = np.nanmin(lo[:m].reshape(buckets, -1), axis=1)
        bhi = np.nanmax(hi[:m].reshape(buckets, -1), axis=1)
    return (np.concatenate([t[:m:m // buckets], t[m:]]), np.concatenate([blo, lo[m:]]),
            np.concatenate([bhi, hi[m:]]))


def draw_units(axis, t: np.ndarray, y: np.ndarray, labels: list[str], what: str = "units"
               ) -> None:
    """One line per unit (column of ``y``), labelled; more than LEGEND_UNITS of them as
    their band (lowest to highest), their mean and the unit that strays furthest, so that a
    2000-bus case's 432 units make a readable figure with a legend of three entries. Long
    series are drawn as their envelope."""
    if y.shape[1] <= LEGEND_UNITS:
        for i, label in enumerate(labels):
            axis.plot(*envelope(t, y[:, i]), lw=0.8, label=label)
        return
    lo, mean, hi, far = unit_band(y)
    axis.fill_between(*band_envelope(t, lo, hi), color="tab:blue", alpha=0.25, lw=0,
                      label=f"{y.shape[1]} {what}: lowest to highest")
    axis.plot(*envelope(t, mean), color="tab:blue", lw=1.0, label="their mean")
    axis.plot(*envelope(t, y[:, far]), color="tab:red", lw=0.8,
              label=f"{labels[far]}: furthest from the mean")


def envelope(t: np.ndarray, y: np.ndarray, buckets: int = ENVELOPE_POINTS
             ) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) to draw for a long series: each of ``buckets`` equal runs of samples as its
    minimum and maximum, in time order within the run (a 1100-pixel-wide figure shows
    nothing more; every extreme, a nadir included, is kept). Short series come back as
    they are; NaN samples (gaps: nothing was sent) stay gaps where a whole run is NaN."""
    n = len(t)
    if n <= 2 * buckets:
        return t, y
    per = n // buckets
    m = per * buckets
    yb = y[:m].reshape(buckets, per)
    tb = t[:m].reshape(buckets, per)
    with np.errstate(invalid="ignore"):
        gone = np.isnan(yb).all(axis=1)
        lo = np.where(gone, 0, np.nanargmin(np.where(np.isnan(yb), np.inf, yb), axis=1))
        hi = np.where(gone, 0, np.nanargmax(np.where(np.isnan(yb), -np.inf, yb), axis=1))
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)  # in time order
    rows = np.arange(buckets)
    tt = np.stack([tb[rows, first], tb[rows, second]], axis=1).ravel()
    yy = np.stack([yb[rows, first], yb[rows, second]], axis=1).ravel()
    yy[np.repeat(gone, 2)] = np.nan
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


def plot_run(traj: dict[str, np.ndarray], path: Path, *, title: str, f_base_hz: float,
             s_base_mva: float, gen_ids: list[Any], area_ids: list[Any],
             faults: tuple = ()) -> Path:
    """Generator frequencies, tie-line deviations, interaction variables and controls;
    the time each faulted process was gone shaded (a gap in a line: nothing was sent)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = traj["t"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)

    def line(axis, y, *fmt, **kw):  # a long run is drawn as its envelope
        axis.plot(*envelope(t, y), *fmt, **kw)

    units = [f"{g}" for g in gen_ids]
    draw_units(ax[0, 0], t, (traj["omega"] - 1) * f_base_hz * 1e3, units)
    draw_units(ax[1, 1], t, traj["v_cmd"] * s_base_mva, units)
    tie0 = traj["tie_export"][0]
    draw_units(ax[0, 1], t, (traj["tie_export"] - tie0) * s_base_mva,
               [f"area {aid}" for aid in area_ids], "areas")
    draw_units(ax[1, 0], t, traj["z_r"], [f"z_r area {aid}" for aid in area_ids], "areas")
    line(ax[1, 0], traj["z_s"], "k", lw=1.0, label="z_s")
    ax[0, 0].set_ylabel("frequency deviation (mHz)")
    ax[0, 1].set_ylabel("tie-line export deviation (MW)")
    ax[1, 0].set_ylabel("interaction variable (pu·s)")
    ax[1, 1].set_ylabel("power command v (MW)")
    colors = ("tab:red", "tab:purple", "tab:brown", "tab:olive")
    for j, f in enumerate(faults):
        end = f.restart_at if f.restart_at is not None else t[-1]
        for a in ax.ravel():
            a.axvspan(f.kill_at, end, color=colors[j % len(colors)], alpha=0.12,
                      label=f"{f.process} gone" if a is ax[0, 0] else None)
    for a in ax.ravel():
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    for a in ax[1]:
        a.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def unit_labels(case) -> list[str]:
    """Each generator's legend label: its id and its area's."""
    return [f"{g} (area {case.areas.ids[case.gens.area[i]]})"
            for i, g in enumerate(case.gens.ids)]


def plot_comparison(runs: dict[str, dict[str, np.ndarray]], path: Path, *, case) -> Path:
    """Generator frequencies under each controller side by side (the paper's Figs. 2-3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {"primary": "(a) primary control only", "agc": "(b) conventional AGC",
              "eagc": "(c) E-AGC"}
    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 4), sharey=True)
    for ax, (ctl, tr) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        draw_units(ax, tr["t"], (tr["omega"] - 1) * case.f_base_hz * 1e3, unit_labels(case))
        ax.set_title(titles.get(ctl, ctl))
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("frequency deviation (mHz)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.suptitle(f"{case.name}: frequency response")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_frequency(tr: dict[str, np.ndarray], path: Path, *, case, title: str) -> Path:
    """One controller's generator frequencies, the paper's Fig. 2(a), 2(b) or 3."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    draw_units(ax, tr["t"], 1.0 + (tr["omega"] - 1.0), unit_labels(case))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("frequency (pu)")
    ax.ticklabel_format(axis="y", useOffset=False)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_modes(modes_by_control: dict, path: Path, *, case, max_hz: float = 5.0) -> Path:
    """Damping ratio against frequency of the oscillatory modes under each controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    markers = {"primary": "o", "agc": "s", "eagc": "^"}
    for ctl, m in modes_by_control.items():
        sel = (m.eigenvalues.imag > 0) & (m.freq_hz >= 0.1) & (m.freq_hz <= max_hz)
        ax.scatter(m.freq_hz[sel], 100 * m.damping[sel], marker=markers.get(ctl, "x"),
                   label=ctl, alpha=0.8)
    ax.set_xlabel("mode frequency (Hz)")
    ax.set_ylabel("damping ratio (%)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title(f"{case.name}: oscillatory modes of the linearised closed loop")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_attribution(runs: dict[str, dict[str, np.ndarray]], rows: dict[str, dict],
                     path: Path, *, case) -> Path:
    """The attribution figure: each controller's centre-of-inertia frequency deviation over
    time (left), its nadir and settling time to ±10 mHz (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    weights = case.gens.M / case.gens.M.sum()
    fig, (ax, bars) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    for ctl, tr in runs.items():
        ax.plot(tr["t"], (tr["omega"] @ weights - 1) * case.f_base_hz * 1e3, lw=0.9, label=ctl)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("centre-of-inertia frequency deviation (mHz)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    names = list(rows)
    x = np.arange(len(names))
    nadir = [abs(rows[c]["nadir (mHz)"]) for c in names]
    settle = [rows[c]["settle ±10 mHz (s)"] for c in names]
    bars.bar(x - 0.2, nadir, 0.4, label="|nadir| (mHz)", color="tab:red")
    twin = bars.twinx()
    twin.bar(x + 0.2, [np.nan if s is None else s for s in settle], 0.4,
             label="settle ±10 mHz (s)", color="tab:blue")
    bars.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    bars.set_ylabel("|nadir| (mHz)", color="tab:red")
    twin.set_ylabel("settling to ±10 mHz (s; none: not reached)", color="tab:blue")
    fig.suptitle(f"{case.name}: which mechanism gives which benefit")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
