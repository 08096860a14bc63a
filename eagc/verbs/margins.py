"""``eagc margins CASE --control … [--delay …] [--json]``: the closed loop as a sampled-data
system (multi-rate holds, the one-tick command latency, per-link delays as shift registers,
lifted to the least common multiple of the periods), its eigenvalues with their continuous
equivalents, and the delay margin of each link class with the mode that goes unstable first."""

from __future__ import annotations

import argparse
import json
import math

from eagc.errors import UsageError
from topology import load_case
from topology.periods import CONTROL_MODES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("case", help="shipped case name or a .toml / .m path")
    p.add_argument("--control", choices=CONTROL_MODES, default="eagc")
    p.add_argument("--delay", default="0",
                   help="one-way delay on every communication link for the eigenvalues (e.g. 120ms)")
    p.add_argument("--link", default=None,
                   help="comma-separated link classes to search (default: all the control uses; "
                        "all, gen_area, area_coordinator, measurement, setpoint)")
    p.add_argument("--max-delay", default="10", help="search cap per link class (default 10 s)")
    p.add_argument("--modes", type=int, default=6, help="slowest-decaying modes listed")
    p.add_argument("--scenario", default=None)
    p.add_argument("--json", action="store_true", help="the figures as JSON")
    p.add_argument("--network", choices=("dynamic", "phasor"), default=None,
                   help="network model, overriding the case's [control] network "
                        "(phasor: quasi-static, algebraic network)")


def _seconds(text: str, flag: str) -> float:
    from wire.impair import parse_seconds

    try:
        return parse_seconds(text)
    except ValueError:
        raise UsageError(f"{flag}: a duration like 120ms or 0.12 (got {text!r})") from None


def _mode_rows(m, n: int, loop) -> list[dict]:
    from eagc.margins import mode_frequency

    rows = []
    for k in range(len(m.mu)):
        if len(rows) >= n:
            break
        if m.mu[k].imag < -1e-12:
            continue  # one line per conjugate pair
        f = mode_frequency(loop, m.vectors[:, k]) if m.vectors is not None else float(m.freq_hz[k])
        rate = float(m.rate[k])
        s_abs = math.hypot(rate, 2 * math.pi * f)
        rows.append({"abs_mu": float(abs(m.mu[k])), "rate_per_s": rate, "freq_hz": f,
                     "damping": -rate / s_abs if s_abs > 0 else 1.0,
                     "states": [{"name": s, "share": round(w, 3)} for s, w in m.top_states(k)]})
    return rows


def _area_rates(case, control: str) -> dict[str, float]:
    """Each area's sum(K_r) (1/s) under an E-AGC control; {} for the others."""
    from eagc.margins import area_loop_rates
    from topology.periods import CONTROL_MODES

    if CONTROL_MODES[control].base != "eagc":
        return {}
    return {str(aid): round(float(r), 6) for aid, r in zip(case.areas.ids, area_loop_rates(case),
                                                           strict=True)}


def main(args: argparse.Namespace) -> int:
    from eagc.margins import (
        LINK_CLASSES,
        LINKS,
        classes_for,
        delay_margin,
        discrete_plant,
        loop_modes,
        sampled_loop,
    )
    from plant_sim.timescales import TimescaleError
    from topology.load import with_control_mode
    from topology.periods import periods_of

    delay_s = _seconds(args.delay, "--delay")
    cap_s = _seconds(args.max_delay, "--max-delay")
    case = load_case(args.case, args.scenario)
    if args.network:
        from plant_sim.phasor import with_network

        case = with_network(case, args.network)
    run_case = with_control_mode(case, args.control)  # as the control runs it: its Q_r, periods
    per = periods_of(run_case)
    classes = classes_for(args.control)
    if args.link:
        classes = [c.strip() for c in args.link.split(",") if c.strip()]
        bad = [c for c in classes if c not in LINK_CLASSES]
        if bad:
            raise UsageError(f"--link: unknown link class {bad[0]!r} "
                             f"(expected {', '.join(LINK_CLASSES)})")
    if not classes:
        raise UsageError(f"--control {args.control}: no communication links to delay")
    from eagc.verbs.recording import slow_steps

    progress = slow_steps("eagc margins")
    progress(f"linearising the plant ({case.gens.n} units)")
    try:
        plant = discrete_plant(run_case, per.tick, progress=progress)
    except TimescaleError as exc:
        raise UsageError(f"{case.name}: {exc}") from None
    progress(f"the closed loop's eigenvalues ({len(plant.mu)} plant modes)")
    ticks = math.ceil(delay_s / per.tick - 1e-9)
    loop = sampled_loop(case, args.control, dict.fromkeys(LINKS, ticks), plant)
    m = loop_modes(loop, k=max(args.modes, 6))
    rows = _mode_rows(m, args.modes, loop)
    margins = []
    for c in classes:
        mg = delay_margin(case, args.control, c, cap_s, plant=plant, progress=progress)
        entry = {"link_class": c, "stable_to_s": round(mg.margin_s, 6),
                 "onset_s": None if mg.onset_s is None else round(mg.onset_s, 6),
                 "first_unstable": None}
        if mg.onset_modes is not None:
            onset_loop = sampled_loop(case, args.control,
                                      {k: mg.onset_ticks for k in LINK_CLASSES[c]}, plant)
            first = _mode_rows(mg.onset_modes, 1, onset_loop)
            entry["first_unstable"] = first[0] if first else None
        margins.append(entry)
    out = {"case": case.name, "control": args.control, "tick_s": per.tick,
           "lifted_period_s": loop.L * per.tick, "delay_s": ticks * per.tick,
           "n_states": loop.n, "plant_modes_kept": len(plant.mu), "plant_modes_fast": plant.n_fast,
           "plant_modes_hidden": plant.n_hidden, "spectral_radius": m.radius,
           "stable": m.radius <= 1.0 + 1e-9, "modes": rows, "margins": margins}
    rates = _area_rates(run_case, args.control)
    if rates:
        out["area_rate_per_s"] = rates
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"{case.name}, {args.control}, {ticks * per.tick * 1e3:g} ms on every link: "
          f"{loop.n} states lifted over {loop.L * per.tick:g} s ({loop.L} ticks of "
          f"{per.tick * 1e3:g} ms); spectral radius {m.radius:.6f} "
          f"({'stable' if out['stable'] else 'UNSTABLE'})")
    print(f"{'|mu|':>9} {'rate (1/s)':>11} {'freq (Hz)':>9} {'damping':>8}  states")
    for r in rows:
        states = ", ".join(f"{s['name']} {s['share']:.2f}" for s in r["states"])
        print(f"{r['abs_mu']:9.6f} {r['rate_per_s']:+11.4f} {r['freq_hz']:9.3f} "
              f"{100 * r['damping']:7.2f}%  {states}")
    if rates:
        print("area loop rates sum(K_r) (1/s; the area LQR's dz_r/dt = -sum(K_r) z_r): "
              + ", ".join(f"{a} {r:.3g}" for a, r in rates.items()))
    print(f"delay margin per link class (whole ticks, other links undelayed; search cap {cap_s:g} s):")
    for e in margins:
        if e["onset_s"] is None:
            print(f"  {e['link_class']:>16}: stable to at least {e['stable_to_s'] * 1e3:g} ms")
            continue
        f = e["first_unstable"]
        what = (f"; first unstable: {f['freq_hz']:.3f} Hz, rate {f['rate_per_s']:+.4f}/s "
                f"({', '.join(s['name'] for s in f['states'][:2])})") if f else ""
        print(f"  {e['link_class']:>16}: stable to {e['stable_to_s'] * 1e3:g} ms, "
              f"unstable from {e['onset_s'] * 1e3:g} ms{what}")
    return 0
