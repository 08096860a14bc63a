"""``eagc modes CASE --control …``: eigenvalues of the linearised closed loop."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from eagc.errors import UsageError
from topology import load_case
from topology.periods import CONTROL_MODES


def real_text(x: float) -> str:
    """A real part with its sign, in exponent form when it is small (a +1e-13 is not 0)."""
    return f"{x:+.2e}" if x != 0 and abs(x) < 1e-3 else f"{x:+.4f}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("case", help="shipped case name or a .toml / .m path")
    p.add_argument("--control", choices=CONTROL_MODES, default="eagc")
    p.add_argument("--json", action="store_true", help="every eigenvalue as JSON")
    p.add_argument("--all", action="store_true",
                   help="list every mode (default: modes below --max-hz, no fast network modes)")
    p.add_argument("--max-hz", type=float, default=10.0,
                   help="list modes up to this frequency (Hz); a closed loop of more than "
                        "3 000 states is searched over 0 to this band only (at most 100)")
    p.add_argument("--top", type=int, default=3, help="participating states shown per mode")
    p.add_argument("--network", choices=("dynamic", "phasor"), default=None,
                   help="network model, overriding the case's [control] network "
                        "(phasor: quasi-static, algebraic network)")


def main(args: argparse.Namespace) -> int:
    if not (np.isfinite(args.max_hz) and args.max_hz > 0):
        raise UsageError(f"--max-hz must be a positive number of Hz (got {args.max_hz})")
    case = load_case(args.case)
    if args.network:
        from plant_sim.phasor import with_network

        case = with_network(case, args.network)
    from eagc.modes import BAND_SHIFT_HZ, UNDAMPED_DAMPING, ZERO_TOL, BandError, modes

    def progress(i: int, n: int, f_hz: float, found: int) -> None:  # a large closed loop's
        print(f"eagc modes: shift {i}/{n} ({f_hz:g} Hz): {found} modes so far",
              file=sys.stderr, flush=True)

    try:
        m = modes(case, args.control, max_hz=args.max_hz, progress=progress)
    except BandError as exc:
        raise UsageError(f"--max-hz {args.max_hz:g}: {exc}") from None
    ev = m.eigenvalues
    rows = []
    for k in range(len(ev)):
        if ev[k].imag < 0:
            continue  # one line per conjugate pair
        rows.append({
            "real": float(ev[k].real), "imag": float(ev[k].imag),
            "freq_hz": float(m.freq_hz[k]), "damping": float(m.damping[k]),
            "zero": bool(abs(ev[k]) < ZERO_TOL),
            "undamped": bool(abs(ev[k]) >= ZERO_TOL and abs(m.damping[k]) < UNDAMPED_DAMPING),
            "states": [{"name": n, "participation": round(p, 4)} for n, p in m.top_states(k, args.top)],
        })
    if args.json:
        print(json.dumps({"case": case.name, "control": args.control,
                          "zero_eigenvalues": m.zero_count(), "n_states": len(m.state_names),
                          "every_mode": m.complete, "modes_found": len(ev),
                          "max_real_nonzero": float(np.max(ev.real[np.abs(ev) >= ZERO_TOL])),
                          "modes": rows}, indent=1))
        return 0
    shown = [r for r in rows if args.all or (r["freq_hz"] <= args.max_hz and abs(r["real"]) < 50)]
    undamped = [r for r in rows if r["undamped"]]
    print(f"{case.name}, {args.control}: {len(m.state_names)} states, {m.zero_count()} zero "
          f"eigenvalue(s), slowest nonzero real part "
          f"{real_text(np.max(ev.real[np.abs(ev) >= ZERO_TOL]))} 1/s")
    if not m.complete:
        reach = m.reaches[np.isfinite(m.reaches)]
        within = (f"{reach.min():.2f}-{reach.max():.2f} 1/s" if len(reach) else "any distance")
        print(f"a large closed loop: the {len(ev)} modes within {within} of shifts every "
              f"{BAND_SHIFT_HZ:g} Hz over 0-{args.max_hz:g} Hz (shift-invert Arnoldi on the "
              "sparse system), not every mode")
    if undamped:
        freqs = ", ".join(f"{r['freq_hz']:.3f}" for r in undamped[:5])
        hidden = sum(r not in shown for r in undamped)
        print(f"{len(undamped)} undamped mode(s) (|damping| < {UNDAMPED_DAMPING:g}) at {freqs} Hz: "
              "a loop of lossless branches (docs/formulation.md)"
              + (f"; {hidden} not in the list below (--all shows them)" if hidden else ""))
    print(f"{'real (1/s)':>11} {'imag (rad/s)':>12} {'freq (Hz)':>9} {'damping':>8}  states")
    for r in shown:
        states = ", ".join(f"{s['name']} {s['participation']:.2f}" for s in r["states"])
        damping = "       —" if r["zero"] else f"{100 * r['damping']:7.2f}%"
        tag = " (zero)" if r["zero"] else " (undamped)" if r["undamped"] else ""
        print(f"{real_text(r['real']):>11} {r['imag']:12.4f} {r['freq_hz']:9.3f} {damping}  {states}{tag}")
    if len(shown) < len(rows):
        print(f"({len(rows) - len(shown)} faster modes not shown; --all lists them)")
    return 0
