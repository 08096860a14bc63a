"""Rebuild a run's sampled trajectories from its messages (the recording alone suffices).

The arrays have the layout of ``eagc.simulate.Trajectory`` (docs/outputs.md). Values a
layer sends only on its own ticks are held between them: z_r and z_s as the monolithic loop
holds them; z_c, which generators send at the area period, is exact at area ticks. The
tie-line values of every tick come from ``grid`` (schema 2; ``tie`` only goes out when
the areas act), or from ``tie`` in recordings of schema 1, which sent it every tick.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterable

import numpy as np

from agents.params import natural_bias
from topology.case import Case
from wire.protocol import Message, decode_or_none, grid_area_names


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


# batches of one set of keys held before they are booked into the keys' arrays (one Python
# float object each while held)
BOOK_EVERY = 64


class HeldBatches:
    """Batches of many keys held as they come (references to their columns) and booked into
    each key's arrays in bulk (``_book_held``): every BOOK_EVERY batches of one set of keys,
    before a single message on a held key, before a set of keys that overlaps a held one,
    and when read or pickled, so that every key's arrays keep the order its messages came
    in. TrajectoryBuilder's values and MessageAccounting's sequence numbers."""

    def _init_held(self) -> None:
        self._held: dict[tuple[str, ...], tuple] = {}  # per set of keys: (head, batches)
        self._held_keys: set[str] = set()

    def _hold(self, keys: tuple[str, ...], batch, head, fits=None) -> None:
        """Hold ``batch`` under ``keys``; ``head()`` makes what booking a new set of keys
        needs, ``fits(head)`` says whether a held set's head serves this batch too."""
        held = self._held.get(keys)
        if held is None or (fits is not None and not fits(held[0])):
            if not self._held_keys.isdisjoint(keys):  # keep each key's arrays in order
                self._book()
            held = self._held[keys] = (head(), [])
            self._held_keys.update(keys)
        held[1].append(batch)
        if len(held[1]) >= BOOK_EVERY:
            self._book()

    def _book_before(self, key: str) -> None:
        """Book what is held before a single message on ``key`` is added."""
        if key in self._held_keys:
            self._book()

    def _book(self) -> None:
        held, self._held, self._held_keys = self._held, {}, set()
        for head, batches in held.values():
            self._book_held(head, batches)

    def _book_held(self, head, batches: list) -> None:
        raise NotImplementedError

    def __getstate__(self) -> dict:
        self._book()
        return self.__dict__


class TrajectoryBuilder(HeldBatches):
    """The arrays of ``trajectories``, built one message at a time (the recorder feeds it
    as messages arrive); it keeps only the values the arrays need, per key: their ticks and
    values in flat typed arrays (8 bytes a value: an hour of five_bus holds 4 M of them),
    the last message of a key and tick winning when the arrays are made."""

    def __init__(self, case: Case):
        self.case = case
        self.gens = [str(g) for g in case.gens.ids]
        self.areas = [str(a) for a in case.areas.ids]
        # the grid's three values, then each area's tie export, then each area's frequency
        self._grid_fields = ("load_p", "res_p", "energy_residual",
                             *grid_area_names(self.areas))
        self._rows: dict[str, tuple[array, array]] = {}  # key -> (ticks, values flat)
        self._grid = (array("q"), array("d"))
        # key -> (layer, id, kind, the value names taken, or None: not taken)
        self._parts: dict[str, tuple[str, str, str, tuple[str, ...] | None]] = {}
        # add_columns' batches not yet booked into the rows (HeldBatches): per set of keys,
        # each key's (position, row), the fields and which of them are taken
        self._init_held()

    def add(self, key: str, msg: Message | None) -> None:
        if msg is None:
            return
        self._book_before(key)
        parts = self._parts.get(key)
        if parts is None:
            parts = self._parts[key] = self._parts_of(key)
        take = parts[3]
        if take is None:
            return
        val = msg.val
        if parts[2] == "grid":
            ticks, values = self._grid
            values.extend([val.get(f, np.nan) for f in take])
        else:
            row = self._rows.get(key)
            if row is None:
                row = self._rows[key] = (array("q"), array("d"))
            ticks, values = row
            values.extend([val[f] for f in take])
        ticks.append(msg.tick)

    def add_columns(self, kind: str, keys: tuple[str, ...], tick: int,
                    fields: tuple[str, ...], columns) -> None:
        """``add`` of each message of a batch of valid ``kind`` messages (one per key, all of
        tick ``tick``; ``columns``: per field, a value per key), without building them."""
        take = _TAKE.get(kind)
        if take is None:  # a kind the arrays take nothing of
            return
        self._hold(keys, (tick, columns),
                   lambda: (self._rows_of(keys), fields, [fields.index(f) for f in take]),
                   fits=lambda head: head[1] == fields)

    def _book_held(self, head, batches: list) -> None:
        """Held batches' ticks and values into each key's row, in order."""
        targets, _, taken = head
        tick_bytes = np.asarray([tick for tick, _ in batches], np.int64).tobytes()
        # (batch, value taken, key)
        values = np.array([[columns[i] for i in taken] for _, columns in batches], np.float64)
        for i, (row_ticks, row_values) in targets:
            row_ticks.frombytes(tick_bytes)
            row_values.frombytes(values[:, :, i].tobytes())

    def _rows_of(self, keys: tuple[str, ...]) -> list[tuple[int, tuple[array, array]]]:
        """(position, row) of each of ``keys`` whose values the arrays take."""
        out = []
        for i, key in enumerate(keys):
            if key not in self._parts:
                self._parts[key] = self._parts_of(key)
            if self._parts[key][3] is not None:
                row = self._rows.get(key)
                if row is None:
                    row = self._rows[key] = (array("q"), array("d"))
                out.append((i, row))
        return out

    def _parts_of(self, key: str) -> tuple[str, str, str, tuple[str, ...] | None]:
        chunks = key.split("/")
        layer, ident, kind = (chunks[2], chunks[3], chunks[4]) if len(chunks) > 4 else ("", "", "")
        if kind == "grid" and layer == "plant":
            take: tuple[str, ...] | None = self._grid_fields
        elif kind in _TAKE and (kind != "us" or layer == "system"):
            take = _TAKE[kind]
        else:
            take = None
        return layer, ident, kind, take

    def arrays(self) -> dict[str, np.ndarray]:
        self._book()
        case, gens, areas = self.case, self.gens, self.areas
        gi = {g: i for i, g in enumerate(gens)}
        ai = {a: i for i, a in enumerate(areas)}
        ng, na = len(gens), len(areas)
        grid_ticks, grid = _last_per_tick(*self._grid, 3 + 2 * na)
        n = int(grid_ticks[-1]) + 1 if len(grid_ticks) else 0
        tick = float(case.control["component_period_s"])
        out = {name: np.full((n, ng), np.nan)
               for name in ("omega", "p_e", "p_m", "u", "v_cmd", "z_c")}
        out.update({name: np.full((n, na), np.nan)
                    for name in ("z_r", "tie_export", "area_freq", "ace")})
        g = np.full((n, 3 + 2 * na), np.nan)  # a tick without its grid message: NaN
        g[grid_ticks] = grid
        out["load_p"], out["res_p"], out["energy_residual"] = g[:, 0], g[:, 1], g[:, 2]
        out["tie_export"][:], out["area_freq"][:] = g[:, 3:3 + na], g[:, 3 + na:3 + 2 * na]
        out["t"] = tick * np.arange(n)
        z_r, z_c, z_s = np.zeros((n, na)), np.zeros((n, ng)), np.zeros(n)
        for key, (tick_list, value_list) in self._rows.items():
            _, ident, kind, take = self._parts[key]
            ks, v = _last_per_tick(tick_list, value_list, len(take))
            inside = ks < n
            ks, v = ks[inside], v[inside]
            if kind == "meas" and ident in gi:
                i = gi[ident]
                out["omega"][ks, i], out["p_e"][ks, i], out["p_m"][ks, i] = v.T
            elif kind == "zc" and ident in gi:
                z_c[:, gi[ident]] = _hold(ks, v[:, 0], n)
            elif kind == "u" and ident in gi:
                out["u"][ks, gi[ident]] = v[:, 0]
            elif kind == "tie" and ident in ai:  # where grid did not carry the area's values
                a = ai[ident]
                empty = np.isnan(out["tie_export"][ks, a])
                out["tie_export"][ks[empty], a] = v[empty, 0]
                out["area_freq"][ks[empty], a] = v[empty, 1]
            elif kind == "zr" and ident in ai:
                z_r[:, ai[ident]] = _hold(ks, v[:, 0], n)
            elif kind == "us":
                z_s = _hold(ks, v[:, 0], n)
        out["z_r"], out["z_c"], out["z_s"] = z_r, z_c, z_s
        # the power command a generator applied: u = (r/K_t) v, so v = (K_t/r) u
        out["v_cmd"] = case.gens.K_t / case.gens.r * out["u"]
        out["ace"] = ace_metric(out, natural_bias(case)) if n else out["ace"]
        return out


def _last_per_tick(ticks: array, values: array, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(sorted distinct ticks, their values (m, width)): of several messages of one tick the
    last one recorded."""
    k = np.frombuffer(ticks, dtype=np.int64) if len(ticks) else np.zeros(0, np.int64)
    v = (np.frombuffer(values, dtype=np.float64) if len(values) else np.zeros(0)).reshape(-1, width)
    if len(k) and np.all(k[1:] > k[:-1]):  # the usual case: one message a tick, in order
        return k.copy(), v.copy()
    order = np.lexsort((np.arange(len(k)), k))  # by tick, then as recorded
    k, v = k[order], v[order]
    last = np.append(k[1:] != k[:-1], True) if len(k) else np.zeros(0, bool)
    return k[last], v[last]


def ace_metric(traj: dict[str, np.ndarray], natural_bias: np.ndarray) -> np.ndarray:
    """ACE with the natural bias from the tie and frequency samples (tie schedule = tick 0)."""
    return (traj["tie_export"] - traj["tie_export"][0]) + natural_bias * (traj["area_freq"] - 1.0)


def _hold(ticks: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Zero-order hold over ticks 0..n-1 of values given at sorted distinct ticks (0 before
    the first)."""
    at = np.searchsorted(ticks, np.arange(n), side="right") - 1
    return np.where(at >= 0, values[np.maximum(at, 0)] if len(values) else 0.0, 0.0)
