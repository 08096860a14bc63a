"""Figures of a run (PNG, matplotlib's Agg backend; no display needed)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def plot_run(traj: dict[str, np.ndarray], path: Path, *, title: str, f_base_hz: float,
             s_base_mva: float, gen_ids: list[Any], area_ids: list[Any]) -> Path:
    """Generator frequencies, tie-line deviations, interaction variables and controls."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = traj["t"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for i, g in enumerate(gen_ids):
        ax[0, 0].plot(t, (traj["omega"][:, i] - 1) * f_base_hz * 1e3, lw=0.8, label=f"{g}")
        ax[1, 1].plot(t, traj["v_cmd"][:, i] * s_base_mva, lw=0.8, label=f"{g}")
    tie0 = traj["tie_export"][0]
    for a, aid in enumerate(area_ids):
        ax[0, 1].plot(t, (traj["tie_export"][:, a] - tie0[a]) * s_base_mva, lw=0.8,
                      label=f"area {aid}")
        ax[1, 0].plot(t, traj["z_r"][:, a], lw=0.8, label=f"z_r area {aid}")
    ax[1, 0].plot(t, traj["z_s"], "k", lw=1.0, label="z_s")
    ax[0, 0].set_ylabel("frequency deviation (mHz)")
    ax[0, 1].set_ylabel("tie-line export deviation (MW)")
    ax[1, 0].set_ylabel("interaction variable (pu·s)")
    ax[1, 1].set_ylabel("power command v (MW)")
    for a in ax.ravel():
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    for a in ax[1]:
        a.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_comparison(runs: dict[str, dict[str, np.ndarray]], path: Path, *, case) -> Path:
    """Generator frequencies under each controller side by side (the paper's Figs. 2-3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {"primary": "(a) primary control only", "agc": "(b) conventional AGC",
              "eagc": "(c) E-AGC"}
    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 4), sharey=True)
    for ax, (ctl, tr) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        for i, g in enumerate(case.gens.ids):
            area = case.areas.ids[case.gens.area[i]]
            ax.plot(tr["t"], (tr["omega"][:, i] - 1) * case.f_base_hz * 1e3, lw=0.8,
                    label=f"{g} (area {area})")
        ax.set_title(titles.get(ctl, ctl))
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("frequency deviation (mHz)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.suptitle(f"{case.name}: frequency response")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
