"""Rebuild a run's sampled trajectories from its messages (the recording alone suffices).

The arrays have the layout of ``eagc.simulate.Trajectory`` (docs/outputs.md). Values a
layer sends only on its own ticks are held between them: z_r and z_s as the monolithic loop
holds them; z_c, which generators send at the area period, is exact at area ticks. The
tie-line values of every tick come from ``grid`` (schema 2; ``tie`` only goes out when
the areas act), or from ``tie`` in recordings of schema 1, which sent it every tick.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from agents.params import natural_bias
from topology.case import Case
from wire.protocol import Message, decode_or_none


def trajectories(case: Case, messages: Iterable[tuple[str, bytes | Message | None]]
                 ) -> dict[str, np.ndarray]:
    """Per-tick arrays from (key, payload) pairs of one run (payloads may come decoded;
    None stands for one that did not decode)."""
    gens = [str(g) for g in case.gens.ids]
    areas = [str(a) for a in case.areas.ids]
    gi = {g: i for i, g in enumerate(gens)}
    ai = {a: i for i, a in enumerate(areas)}
    rows: dict[str, dict[int, Message]] = {}
    for key, data in messages:
        msg = decode_or_none(data)
        if msg is None:
            continue
        rows.setdefault(key, {})[msg.tick] = msg
    grid = rows.get(next((k for k in rows if k.endswith("/plant/grid/grid")), ""), {})
    n = max(grid) + 1 if grid else 0
    ng, na = len(gens), len(areas)
    tick = float(case.control["component_period_s"])
    out = {name: np.full((n, ng), np.nan) for name in ("omega", "p_e", "p_m", "u", "v_cmd", "z_c")}
    out.update({name: np.full((n, na), np.nan) for name in ("z_r", "tie_export", "area_freq",
                                                           "ace")})
    out["z_s"] = np.full(n, np.nan)
    for name in ("load_p", "res_p", "energy_residual"):
        out[name] = np.array([grid[k].val[name] for k in range(n)]) if n else np.zeros(0)
    for a, j in ai.items():
        for field, name in (("tie_export", "tie_export"), ("freq", "area_freq")):
            col = [grid[k].val.get(f"{field}:{a}", np.nan) for k in range(n)]
            out[name][:, j] = col
    out["t"] = tick * np.arange(n)
    zr_at: dict[int, dict[int, float]] = {a: {} for a in range(na)}
    zc_at: dict[int, dict[int, float]] = {i: {} for i in range(ng)}
    zs_at: dict[int, float] = {}
    for key, per_tick in rows.items():
        parts = key.split("/")
        layer, ident, kind = parts[2], parts[3], parts[4]
        for k, m in per_tick.items():
            if k >= n:
                continue
            if kind == "meas" and ident in gi:
                i = gi[ident]
                out["omega"][k, i], out["p_e"][k, i], out["p_m"][k, i] = (
                    m.val["omega"], m.val["p_e"], m.val["p_m"])
            elif kind == "zc" and ident in gi:
                zc_at[gi[ident]][k] = m.val["z_c"]
            elif kind == "u" and ident in gi:
                out["u"][k, gi[ident]] = m.val["u"]
            elif kind == "tie" and ident in ai and np.isnan(out["tie_export"][k, ai[ident]]):
                out["tie_export"][k, ai[ident]] = m.val["tie_export"]
                out["area_freq"][k, ai[ident]] = m.val["freq"]
            elif kind == "zr" and ident in ai:
                zr_at[ai[ident]][k] = m.val["z_r"]
            elif kind == "us" and layer == "system":
                zs_at[k] = m.val["z_s"]
    for a in range(na):
        out["z_r"][:, a] = _hold(zr_at[a], n)
    for i in range(ng):
        out["z_c"][:, i] = _hold(zc_at[i], n)
    # the power command a generator applied: u = (r/K_t) v, so v = (K_t/r) u
    out["v_cmd"] = case.gens.K_t / case.gens.r * out["u"]
    out["z_s"] = _hold(zs_at, n)
    out["ace"] = ace_metric(out, natural_bias(case)) if n else out["ace"]
    return out


def ace_metric(traj: dict[str, np.ndarray], natural_bias: np.ndarray) -> np.ndarray:
    """ACE with the natural bias from the tie and frequency samples (tie schedule = tick 0)."""
    return (traj["tie_export"] - traj["tie_export"][0]) + natural_bias * (traj["area_freq"] - 1.0)


def _hold(values: dict[int, float], n: int) -> np.ndarray:
    """Zero-order hold of values given at some ticks over ticks 0..n-1 (0 before the first)."""
    out = np.zeros(n)
    last = 0.0
    for k in range(n):
        last = values.get(k, last)
        out[k] = last
    return out
