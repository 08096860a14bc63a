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
from wire.protocol import GRID_AREA_FIELDS, Message, decode_or_none, grid_area_field


def trajectories(case: Case, messages: Iterable[tuple[str, bytes | Message | None]]
                 ) -> dict[str, np.ndarray]:
    """Per-tick arrays from (key, payload) pairs of one run (payloads may come decoded;
    None stands for one that did not decode)."""
    builder = TrajectoryBuilder(case)
    for key, data in messages:
        builder.add(key, decode_or_none(data))
    return builder.arrays()


# the values each kind contributes, by the key's kind chunk (layer "system" for us)
_TAKE = {"meas": ("omega", "p_e", "p_m"), "zc": ("z_c",), "u": ("u",),
         "tie": ("tie_export", "freq"), "zr": ("z_r",), "us": ("z_s",)}


class TrajectoryBuilder:
    """The arrays of ``trajectories``, built one message at a time (the recorder feeds it
    as messages arrive); it keeps only the values the arrays need, per key and tick (the
    last message of a key and tick wins)."""

    def __init__(self, case: Case):
        self.case = case
        self.gens = [str(g) for g in case.gens.ids]
        self.areas = [str(a) for a in case.areas.ids]
        # the grid's three values, then each area's tie export, then each area's frequency
        self._grid_fields = ("load_p", "res_p", "energy_residual",
                             *(grid_area_field(f, a) for f in GRID_AREA_FIELDS
                               for a in self.areas))
        self._rows: dict[str, dict[int, tuple[float, ...]]] = {}
        self._grid: dict[int, tuple[float, ...]] = {}
        self._parts: dict[str, tuple[str, str, str]] = {}

    def add(self, key: str, msg: Message | None) -> None:
        if msg is None:
            return
        parts = self._parts.get(key)
        if parts is None:
            chunks = key.split("/")
            parts = self._parts[key] = ((chunks[2], chunks[3], chunks[4]) if len(chunks) > 4
                                        else ("", "", ""))
        layer, _, kind = parts
        if kind == "grid" and layer == "plant":
            self._grid[msg.tick] = tuple(msg.val.get(f, np.nan) for f in self._grid_fields)
        elif kind in _TAKE and (kind != "us" or layer == "system"):
            row = self._rows.get(key)
            if row is None:
                row = self._rows[key] = {}
            row[msg.tick] = tuple(msg.val[f] for f in _TAKE[kind])

    def arrays(self) -> dict[str, np.ndarray]:
        case, gens, areas, grid = self.case, self.gens, self.areas, self._grid
        gi = {g: i for i, g in enumerate(gens)}
        ai = {a: i for i, a in enumerate(areas)}
        n = max(grid) + 1 if grid else 0
        ng, na = len(gens), len(areas)
        tick = float(case.control["component_period_s"])
        out = {name: np.full((n, ng), np.nan)
               for name in ("omega", "p_e", "p_m", "u", "v_cmd", "z_c")}
        out.update({name: np.full((n, na), np.nan)
                    for name in ("z_r", "tie_export", "area_freq", "ace")})
        missing = (np.nan,) * (3 + 2 * na)  # a tick without its grid message
        g = np.array([grid.get(k, missing) for k in range(n)]) if n else np.zeros((0, 3 + 2 * na))
        out["load_p"], out["res_p"], out["energy_residual"] = g[:, 0], g[:, 1], g[:, 2]
        out["tie_export"][:], out["area_freq"][:] = g[:, 3:3 + na], g[:, 3 + na:3 + 2 * na]
        out["t"] = tick * np.arange(n)
        zr_at: dict[int, dict[int, float]] = {a: {} for a in range(na)}
        zc_at: dict[int, dict[int, float]] = {i: {} for i in range(ng)}
        zs_at: dict[int, float] = {}
        for key, per_tick in self._rows.items():
            _, ident, kind = self._parts[key]
            for k, v in per_tick.items():
                if k >= n:
                    continue
                if kind == "meas" and ident in gi:
                    i = gi[ident]
                    out["omega"][k, i], out["p_e"][k, i], out["p_m"][k, i] = v
                elif kind == "zc" and ident in gi:
                    zc_at[gi[ident]][k] = v[0]
                elif kind == "u" and ident in gi:
                    out["u"][k, gi[ident]] = v[0]
                elif kind == "tie" and ident in ai and np.isnan(out["tie_export"][k, ai[ident]]):
                    out["tie_export"][k, ai[ident]], out["area_freq"][k, ai[ident]] = v
                elif kind == "zr" and ident in ai:
                    zr_at[ai[ident]][k] = v[0]
                elif kind == "us":
                    zs_at[k] = v[0]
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
