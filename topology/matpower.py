"""Read a MATPOWER case file (``.m``, case format version 2) into the raw case mapping.

:func:`matpower_to_dict` returns the same mapping a parsed case TOML gives (tables
``case``, ``area``, ``bus``, ``generator``, ``line``, ``load``), so
:func:`topology.load.build_case` validates it like any other case; ``load_case("x.m")``
does both. Only ``mpc.baseMVA``, ``mpc.bus``, ``mpc.gen`` and ``mpc.branch`` are read;
every other assignment (``mpc.gencost``, ``mpc.version``, ``mpc.bus_name``, ...) is
skipped. A MATPOWER file has no dynamic data, so every generator gets
:data:`DEFAULT_DYNAMICS`, and no frequency, so ``f_base_hz`` is :data:`DEFAULT_F_BASE_HZ`.

Mapping (MATPOWER column numbers are 1-based, as in its CASEFORMAT):

* areas: one ``[[area]]`` per distinct value of bus column 7 (BUS_AREA). Every area
  must hold an in-service generator (checked by ``build_case``).
* buses: ``id`` = BUS_I, ``v_kv`` = BASE_KV (when > 0), ``shunt_g`` = GS / baseMVA and
  ``shunt_b`` = BS / baseMVA (MATPOWER gives them in MW / Mvar at V = 1 pu). Isolated
  buses (type 4) are left out with their branches and generators.
* loads: one ``[[load]]`` ``"L<bus>"`` per bus with PD > 0: ``p_mw`` = PD and
  ``q_mvar`` = max(QD, 0). An RL load cannot draw negative reactive power, so a
  negative QD is folded into the bus shunt as a capacitor; a bus with PD <= 0 (and PD or
  QD nonzero) cannot hold an RL load at all, so its whole demand is folded into the bus
  shunt, ``shunt_g += PD / (baseMVA Vm^2)``, ``shunt_b -= QD / (baseMVA Vm^2)``. Vm is the
  bus voltage magnitude stored in column 8 (1 pu in an unsolved case), so the shunt draws
  exactly the demanded power at the stored operating point. The case format requires
  ``shunt_g >= 0``: a negative PD that is not covered by the bus's GS is rejected with a
  TopologyError (an injection has no representation as a passive shunt).
* generators: one ``[[generator]]`` ``"G<bus>"`` (``"G<bus>_<k>"`` for the k-th unit of a
  bus with several) per in-service gen row (GEN_STATUS > 0): ``p_mw`` = PG,
  ``v_set`` = VG, ``mva`` = max(MBASE, PMAX): MATPOWER files often carry a placeholder
  MBASE = 100 for larger units, which with default machine-base H gives them far too little
  inertia. The slack is the first
  in-service generator of the reference bus (type 3). The power flow of
  :mod:`plant_sim.powerflow` treats every generator bus as PV and ignores Q limits.
  Many MATPOWER files carry the placeholder MBASE = 100 for units of several hundred MW
  (case39 does); the defaults then describe a unit loaded far beyond its rating (large
  rotor angles behind x_d, little inertia), and such a case can be small-signal unstable
  under primary control (docs/cases.md). Give real ratings in the file, or write a TOML.
* lines: one ``[[line]]`` ``"L<f>-<t>"`` (``"L<f>-<t>_<k>"`` for the k-th parallel branch)
  per in-service branch (BR_STATUS > 0): r, x, b as given (pu on baseMVA), ``tap`` =
  TAP, with 0 meaning 1 (MATPOWER's convention, from-side ratio, as in the case format).
  A nonzero phase-shift angle SHIFT is rejected: the network model has no phase shifter.

Every problem is a :class:`topology.errors.TopologyError` with a one-line message that
names the file and what is wrong.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from topology.errors import TopologyError

# Dynamic data given to every generator of a MATPOWER case (the file has none). The
# machine-base quantities are on the generator's ``mva`` = max(MBASE, PMAX).
DEFAULT_DYNAMICS: dict[str, float] = {
    "H": 4.0,  # inertia constant, s (machine base): a mid-size steam unit
    "D": 2.0,  # damping of eq. (1), pu (machine base): stands for the damper windings
    "K_t": 1.0,  # turbine gain of eq. (1), pu (machine base)
    "T_u": 0.3,  # turbine time constant, s (non-reheat steam)
    "T_g": 0.1,  # governor / valve time constant, s
    "r": 0.05,  # permanent droop, pu (5 %)
    "x_d": 0.25,  # transient reactance X'd the EMF sits behind, pu (machine base)
    "r_a": 0.0025,  # armature resistance, pu (machine base)
}

# MATPOWER has no nominal frequency; the format's default
DEFAULT_F_BASE_HZ = 60.0

# minimum column counts of the MATPOWER case format (CASEFORMAT: bus 13, gen 10, branch 11)
_MIN_COLS = {"bus": 13, "gen": 10, "branch": 11}

# 0-based column indices (MATPOWER idx_bus, idx_gen, idx_brch)
BUS_I, BUS_TYPE, PD, QD, GS, BS, BUS_AREA, VM, VA, BASE_KV = range(10)
GEN_BUS, PG, QG, QMAX, QMIN, VG, MBASE, GEN_STATUS, PMAX, PMIN = range(10)
F_BUS, T_BUS, BR_R, BR_X, BR_B, RATE_A, RATE_B, RATE_C, TAP, SHIFT, BR_STATUS = range(11)
REF, ISOLATED = 3, 4

_ASSIGN = re.compile(r"\bmpc\s*\.\s*([A-Za-z_]\w*)\s*=\s*")


def matpower_to_dict(path: Path) -> dict[str, Any]:
    """Parse the MATPOWER case file ``path`` into the raw mapping of the case TOML schema."""
    path = Path(path)
    src = path.name
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise TopologyError(f"{src}: no such file") from None
    except OSError as exc:
        raise TopologyError(f"{src}: cannot read: {exc.strerror}") from None
    fields = parse_matpower(text, src)
    return _to_case(fields, src, path.stem)


# --- parsing -------------------------------------------------------------------------


def _strip_comments(text: str) -> str:
    """Remove ``%`` comments (outside single-quoted strings); join ``...`` continuations."""
    out = []
    for line in text.splitlines():
        in_str = False
        cut = len(line)
        joiner = "\n"
        k = 0
        while k < len(line):
            ch = line[k]
            if ch == "'":
                # a quote right after a word, ')' or ']' is MATLAB's transpose, not a string
                prev = line[k - 1] if k else " "
                if in_str or not (prev.isalnum() or prev in ")]}_."):
                    in_str = not in_str
            elif not in_str and ch == "%":
                cut = k
                break
            elif not in_str and line.startswith("...", k):
                cut, joiner = k, " "  # the statement (or matrix row) goes on
                break
            k += 1
        out.append(line[:cut] + joiner)
    return "".join(out)


def parse_matpower(text: str, src: str = "<string>") -> dict[str, Any]:
    """The ``mpc.<name> = value`` assignments of a MATPOWER file.

    Matrices ``[ ... ]`` become lists of float rows (rows separated by ``;`` or newlines,
    entries by blanks or commas); a scalar becomes a float; anything else (strings, cell
    arrays ``{ ... }``, expressions) is kept as its source text.
    """
    body = _strip_comments(text)
    fields: dict[str, Any] = {}
    pos = 0
    while True:
        m = _ASSIGN.search(body, pos)
        if m is None:
            break
        name = m.group(1)
        k = m.end()
        if k < len(body) and body[k] in "[{":
            close = "]" if body[k] == "[" else "}"
            end = _matching(body, k, close)
            if end < 0:
                raise TopologyError(f"{src}: mpc.{name}: '{body[k]}' is never closed by "
                                    f"'{close}'")
            inner = body[k + 1:end]
            fields[name] = _matrix(inner, src, name) if close == "]" else inner
            pos = end + 1
        else:
            end = k
            while end < len(body) and body[end] not in ";\n":
                end += 1
            value = body[k:end].strip()
            try:
                fields[name] = float(value)
            except ValueError:
                fields[name] = value
            pos = end
    return fields


def _matching(body: str, start: int, close: str) -> int:
    """Index of the bracket closing the one at ``start`` (-1 if none; strings skipped)."""
    opener = body[start]
    depth = 0
    in_str = False
    for k in range(start, len(body)):
        ch = body[k]
        if ch == "'":
            in_str = not in_str
        elif in_str:
            continue
        elif ch == opener:
            depth += 1
        elif ch == close:
            depth -= 1
            if depth == 0:
                return k
    return -1


def _matrix(inner: str, src: str, name: str) -> list[list[float]]:
    rows: list[list[float]] = []
    for chunk in re.split(r"[;\n]", inner):
        tokens = [t for t in re.split(r"[\s,]+", chunk.strip()) if t]
        if not tokens:
            continue
        row = []
        for tok in tokens:
            try:
                row.append(float(tok))
            except ValueError:
                raise TopologyError(f"{src}: mpc.{name} row {len(rows) + 1}: '{tok}' is not a "
                                    "number") from None
        if rows and len(row) != len(rows[0]):
            raise TopologyError(f"{src}: mpc.{name}: rows have different numbers of columns "
                                f"(row 1: {len(rows[0])}, row {len(rows) + 1}: {len(row)})")
        rows.append(row)
    return rows


# --- conversion ----------------------------------------------------------------------


def _table(fields: dict[str, Any], src: str, name: str) -> list[list[float]]:
    if name not in fields:
        raise TopologyError(f"{src}: no 'mpc.{name} = [ ... ];' matrix (MATPOWER case format "
                            "version 2 expected)")
    rows = fields[name]
    if not isinstance(rows, list):
        raise TopologyError(f"{src}: mpc.{name} must be a numeric matrix [ ... ]")
    if not rows:
        raise TopologyError(f"{src}: mpc.{name} is empty")
    need = _MIN_COLS[name]
    if len(rows[0]) < need:
        raise TopologyError(f"{src}: mpc.{name} has {len(rows[0])} columns, the MATPOWER case "
                            f"format needs at least {need}")
    for k, row in enumerate(rows):
        for j, v in enumerate(row[:need]):
            if math.isnan(v):
                raise TopologyError(f"{src}: mpc.{name} row {k + 1} column {j + 1} is NaN")
    return rows


def _int_id(v: float, src: str, what: str) -> int:
    if not math.isfinite(v) or v != int(v):
        raise TopologyError(f"{src}: {what} must be an integer, got {v}")
    return int(v)


def _to_case(fields: dict[str, Any], src: str, stem: str) -> dict[str, Any]:
    base = fields.get("baseMVA")
    if isinstance(base, list) and len(base) == 1 and len(base[0]) == 1:
        base = base[0][0]  # mpc.baseMVA = [100];
    if base is None:
        raise TopologyError(f"{src}: no 'mpc.baseMVA = ...;' (MATPOWER case format version 2 "
                            "expected)")
    if not isinstance(base, float) or not math.isfinite(base) or not base > 0:
        raise TopologyError(f"{src}: mpc.baseMVA must be a positive number, got {base!r}")
    bus_rows = _table(fields, src, "bus")
    gen_rows = _table(fields, src, "gen")
    br_rows = _table(fields, src, "branch")

    # buses
    buses: list[dict[str, Any]] = []
    loads: list[dict[str, Any]] = []
    areas: list[int] = []
    live: set[int] = set()  # buses in service
    all_bus: set[int] = set()
    ref_buses: list[int] = []
    for k, row in enumerate(bus_rows):
        bid = _int_id(row[BUS_I], src, f"mpc.bus row {k + 1}: bus number")
        if bid in all_bus:
            raise TopologyError(f"{src}: mpc.bus row {k + 1}: duplicate bus number {bid}")
        all_bus.add(bid)
        btype = _int_id(row[BUS_TYPE], src, f"mpc.bus row {k + 1} (bus {bid}): bus type")
        if btype not in (1, 2, 3, 4):
            raise TopologyError(f"{src}: bus {bid}: bus type must be 1, 2, 3 or 4, got {btype}")
        if btype == ISOLATED:
            continue
        if btype == REF:
            ref_buses.append(bid)
        area = _int_id(row[BUS_AREA], src, f"bus {bid}: area")
        if area not in areas:
            areas.append(area)
        vm = row[VM] if math.isfinite(row[VM]) and row[VM] > 0 else 1.0
        pd, qd = row[PD], row[QD]
        g_sh, b_sh = row[GS] / base, row[BS] / base
        if pd > 0:
            loads.append({"id": f"L{bid}", "bus": bid, "p_mw": float(pd),
                          "q_mvar": float(max(qd, 0.0))})
            if qd < 0:
                b_sh += -qd / (base * vm**2)
        elif pd != 0 or qd != 0:
            g_sh += pd / (base * vm**2)
            b_sh += -qd / (base * vm**2)
        if g_sh < 0:
            raise TopologyError(f"{src}: bus {bid}: PD = {pd:g} MW with GS = {row[GS]:g} MW "
                                "gives a negative shunt conductance; the case format has no "
                                "negative load (shunt_g must be >= 0)")
        bus: dict[str, Any] = {"id": bid, "area": area}
        if math.isfinite(row[BASE_KV]) and row[BASE_KV] > 0:
            bus["v_kv"] = float(row[BASE_KV])
        if g_sh != 0:
            bus["shunt_g"] = g_sh
        if b_sh != 0:
            bus["shunt_b"] = b_sh
        buses.append(bus)
        live.add(bid)
    if not buses:
        raise TopologyError(f"{src}: mpc.bus has no bus in service")
    if len(ref_buses) != 1:
        raise TopologyError(f"{src}: expected exactly one reference bus (type 3), found "
                            f"{len(ref_buses)}")
    ref = ref_buses[0]

    # generators
    gens: list[dict[str, Any]] = []
    per_bus: dict[int, int] = {}
    for k, row in enumerate(gen_rows):
        gb = _int_id(row[GEN_BUS], src, f"mpc.gen row {k + 1}: bus number")
        if gb not in all_bus:
            raise TopologyError(f"{src}: mpc.gen row {k + 1}: unknown bus {gb}")
        if not row[GEN_STATUS] > 0 or gb not in live:
            continue
        mva = max(row[MBASE], row[PMAX])
        if not (math.isfinite(mva) and mva > 0):
            raise TopologyError(f"{src}: mpc.gen row {k + 1} (bus {gb}): MBASE is 0 and PMAX = "
                                f"{row[PMAX]:g} is no usable rating")
        n = per_bus.get(gb, 0) + 1
        per_bus[gb] = n
        gen: dict[str, Any] = {
            "id": f"G{gb}" if n == 1 else f"G{gb}_{n}",
            "bus": gb,
            "mva": float(mva),
            "p_mw": float(row[PG]),
            "v_set": float(row[VG]),
        }
        if gb == ref and n == 1:
            gen["slack"] = True
        gen.update(DEFAULT_DYNAMICS)
        gens.append(gen)
    if not any(g.get("slack") for g in gens):
        raise TopologyError(f"{src}: the reference bus {ref} has no generator in service")

    # branches
    lines: list[dict[str, Any]] = []
    per_pair: dict[tuple[int, int], int] = {}
    for k, row in enumerate(br_rows):
        f = _int_id(row[F_BUS], src, f"mpc.branch row {k + 1}: from bus")
        t = _int_id(row[T_BUS], src, f"mpc.branch row {k + 1}: to bus")
        for b in (f, t):
            if b not in all_bus:
                raise TopologyError(f"{src}: mpc.branch row {k + 1} ({f}-{t}): unknown bus {b}")
        if not row[BR_STATUS] > 0 or f not in live or t not in live:
            continue
        if row[SHIFT] != 0:
            raise TopologyError(f"{src}: branch {f}-{t} (mpc.branch row {k + 1}) is a phase "
                                f"shifter (angle {row[SHIFT]:g} deg); phase shifters are not "
                                "supported")
        n = per_pair.get((f, t), 0) + 1
        per_pair[(f, t)] = n
        line: dict[str, Any] = {
            "id": f"L{f}-{t}" if n == 1 else f"L{f}-{t}_{n}",
            "from": f,
            "to": t,
            "r": float(row[BR_R]),
            "x": float(row[BR_X]),
            "b": float(row[BR_B]),
        }
        if row[TAP] != 0 and row[TAP] != 1:
            line["tap"] = float(row[TAP])
        lines.append(line)

    return {
        "case": {
            "name": stem,
            "description": f"MATPOWER case {stem} (topology.matpower, default dynamic data)",
            "s_base_mva": base,
            "f_base_hz": DEFAULT_F_BASE_HZ,
        },
        "area": [{"id": a, "name": f"Area {a}"} for a in sorted(areas)],
        "bus": buses,
        "generator": gens,
        "line": lines,
        "load": loads,
    }
