"""E-AGC's delay margin against the rate of the areas' loops, for docs/results.md.

An area's LQR (eq. 12) closes dz_r/dt = -sum(K_r) z_r with sum(K_r) = sqrt(Q_r sum(1/R_i)):
at the same Q_r an area of many units closes its loop faster. For each rate given the case
runs with [control.eagc] area_rate_per_s at it (every area the same rate, whatever its
size), and "shipped" runs the case's own Q_r; each row is the predicted delay margin on
the link class (eagc.margins: whole ticks, doubling then bisection, up to --max-delay),
the loop's spectral radius at no delay, and the mode that goes unstable first. The plant is
linearised once (the weights do not enter it).

Usage: python bench/area_rate_margins.py CASE [--rates shipped,1.414,4] [--network phasor]
           [--link all] [--max-delay 1] [--json OUT] [--figure PNG]
       python bench/area_rate_margins.py CASE --figure-from JSON --figure PNG
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
from common import emit  # bench/common.py (scripts run from bench/)

from eagc.margins import (
    LINK_CLASSES,
    area_loop_rates,
    delay_margin,
    discrete_plant,
    mode_frequency,
    sampled_loop,
)
from topology import load_case
from topology.load import build_case
from topology.periods import periods_of


def with_area_rate(case, rate: float | None):
    """The case with every area's Q_r for ``rate`` (1/s); None: the case as it is."""
    if rate is None:
        return case
    raw = copy.deepcopy(case.raw)
    eg = raw.setdefault("control", {}).setdefault("eagc", {})
    eg.pop("Q_area_per_area", None)
    eg["area_rate_per_s"] = rate
    return build_case(raw, case.source)


def row(case, plant, link: str, cap_s: float, say) -> dict:
    per = periods_of(case)
    rates = area_loop_rates(case).tolist()
    t0 = time.perf_counter()
    mg = delay_margin(case, "eagc", link, cap_s, plant=plant, progress=say)
    out = {"area_rate_per_s": [round(r, 4) for r in rates],
           "max_rate_times_area_period": round(max(rates) * per.area * per.tick, 4),
           "radius_at_0": round(mg.radii[0], 6),  # the search's first step
           # None: unstable already without delay (no margin)
           "stable_to_s": None if mg.stable_ticks < 0 else round(mg.margin_s, 6),
           "onset_s": None if mg.onset_s is None else round(mg.onset_s, 6), "onset_mode": None}
    if mg.onset_modes is not None:
        loop = sampled_loop(case, "eagc", dict.fromkeys(LINK_CLASSES[link], mg.onset_ticks),
                            plant)
        vec = mg.onset_modes.vectors[:, 0]
        names = loop.names()
        out["onset_mode"] = {"rate_per_s": round(float(mg.onset_modes.rate[0]), 4),
                             "freq_hz": round(mode_frequency(loop, vec), 3),
                             "states": [names[k] for k in np.argsort(-np.abs(vec))[:3]]}
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for r in results["rows"]:
        if r["stable_to_s"] is None:  # unstable without delay: no margin to draw
            continue
        x, lo = max(r["area_rate_per_s"]), r["stable_to_s"] * 1e3
        shipped = r["rate"] == "shipped"
        color = "C3" if shipped else "C0"
        hi = None if r["onset_s"] is None else r["onset_s"] * 1e3
        ax.plot([x], [lo], "s" if shipped else "o", color=color, ms=8 if shipped else 6,
                mfc="none" if shipped else color)
        if hi is not None:
            ax.plot([x, x], [lo, hi], color=color, lw=1)
            ax.plot([x], [hi], "_", color=color, ms=10)
        text = (f"shipped Q_r: {lo:g} ms" if shipped else f"{lo:g} ms") + (
            "" if hi is not None else " (cap)")
        ax.annotate(text, (x, lo), textcoords="offset points",
                    xytext=(-8, 10) if shipped else (6, -3), fontsize=8, color=color,
                    ha="right" if shipped else "left")
    ax.set_xscale("log")
    ax.set_ylim(bottom=-0.05 * ax.get_ylim()[1])
    ax.set_xlabel("area loop rate sum(K_r), 1/s (every area alike; shipped: its fastest area)")
    ax.set_ylabel("predicted delay margin, ms (every link)")
    ax.set_title(f"{results['case']}, E-AGC, {results['network']} network: stable to "
                 "(dot) and unstable from (bar)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("case")
    ap.add_argument("--rates", default="shipped,1.414,2.828,5.657,12")
    ap.add_argument("--network", choices=("dynamic", "phasor"), default=None)
    ap.add_argument("--link", default="all")
    ap.add_argument("--max-delay", type=float, default=1.0, help="search cap, s")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--figure-from", type=Path, default=None,
                    help="draw --figure from this JSON of an earlier run (no computation)")
    args = ap.parse_args()
    if args.figure_from:
        figure(json.loads(args.figure_from.read_text()), args.figure)
        return 0
    case = load_case(args.case)
    if args.network:
        from plant_sim.phasor import with_network

        case = with_network(case, args.network)
    start = time.monotonic()

    def say(text: str) -> None:
        sys.stderr.write(f"[{time.monotonic() - start:6.0f} s] {text}\n")
        sys.stderr.flush()

    say(f"linearising the plant ({case.gens.n} units)")
    plant = discrete_plant(case, periods_of(case).tick)
    results = {"case": case.name, "network": case.control["network"], "link": args.link,
               "max_delay_s": args.max_delay, "units_per_area":
               [len(case.area_gens(a)) for a in range(case.n_areas)], "rows": []}
    for r in args.rates.split(","):
        rate = None if r == "shipped" else float(r)
        say(f"area rate {r}")
        out = {"rate": r, **row(with_area_rate(case, rate), plant, args.link, args.max_delay,
                                 say)}
        say(f"area rate {r}: " + ("unstable at 0 ms" if out["stable_to_s"] is None else
                                   f"stable to {out['stable_to_s'] * 1e3:g} ms"))
        results["rows"].append(out)
    if args.figure:
        figure(results, args.figure)
    return emit(results, args.json)


if __name__ == "__main__":
    sys.exit(main())
