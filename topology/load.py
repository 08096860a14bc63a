"""Read and validate a case TOML (and an optional scenario TOML) into a :class:`Case`.

Every error is a :class:`TopologyError` whose message is one line naming the file, the
entry and what is wrong (expected vs received). Unknown keys are rejected, not ignored.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from topology.case import (
    Areas,
    Buses,
    Case,
    Event,
    Fault,
    Generators,
    Lines,
    ResProfile,
    Scenario,
)
from topology.elements import build_exciters, build_loads, build_res
from topology.errors import TopologyError
from topology.periods import control_mode
from topology.schema import REQUIRED, TABLES, Field
from topology.units import resolve_units

CASES_DIR = Path(__file__).parent / "cases"

_TOP_KEYS = {"case", "area", "bus", "generator", "line", "load", "res", "exciter", "control",
             "scenario"}
_LIST_TABLES = {"area", "bus", "generator", "line", "load", "res", "exciter"}


def shipped_cases() -> list[str]:
    """Names of the cases shipped with the package."""
    return sorted(p.stem for p in CASES_DIR.glob("*.toml"))


def resolve_case_path(case: str) -> Path:
    """A shipped case name, a ``.toml`` path or a MATPOWER ``.m`` path."""
    p = Path(case)
    if p.suffix in (".toml", ".m"):
        if not p.is_file():
            raise TopologyError(f"{case}: no such case file")
        return p
    shipped = CASES_DIR / f"{case}.toml"
    if shipped.is_file():
        return shipped
    raise TopologyError(
        f"unknown case '{case}': expected one of {', '.join(shipped_cases())} or a .toml/.m path"
    )


SCENARIOS_DIR = Path(__file__).parent / "scenarios"


def resolve_scenario(scenario: str) -> str:
    """A scenario TOML path, or the name of a shipped scenario (topology/scenarios/NAME.toml)."""
    p = Path(scenario)
    if p.suffix == ".toml":
        if not p.is_file():
            raise TopologyError(f"{scenario}: no such scenario file")
        return str(p)
    shipped = SCENARIOS_DIR / f"{scenario}.toml"
    if shipped.is_file():
        return str(shipped)
    names = ", ".join(sorted(q.stem for q in SCENARIOS_DIR.glob("*.toml")))
    raise TopologyError(f"unknown scenario '{scenario}': expected one of {names} or a .toml path")


LARGE_CASE_BYTES = 5_000_000  # a case file this big takes seconds to parse: say so
MAX_CASE_BYTES = 200_000_000  # beyond any power system this prototype can simulate


def announce_large_case(case: str, who: str) -> None:
    """A line on stderr before a large case file is parsed (every process of a run parses
    it again); a TopologyError for one beyond MAX_CASE_BYTES."""
    import sys

    try:
        path = resolve_case_path(case)
        size = path.stat().st_size
    except (TopologyError, OSError):
        return  # load_case names the problem
    if size > MAX_CASE_BYTES:
        raise TopologyError(f"{path}: {size / 1e6:.0f} MB is more than the "
                            f"{MAX_CASE_BYTES / 1e6:.0f} MB a case file may have")
    if size > LARGE_CASE_BYTES:
        print(f"{who}: loading {path.name} ({size / 1e6:.0f} MB; every process of a run "
              "parses it)...", file=sys.stderr, flush=True)


def load_case(case: str, scenario: str | None = None, control: str | None = None) -> Case:
    """Load a case by shipped name or path; ``scenario`` is an optional TOML overriding
    [scenario]; ``control`` (a control mode) gives the case as that controller runs it."""
    path = resolve_case_path(case)
    if path.suffix == ".m":
        from topology.matpower import matpower_to_dict

        raw = matpower_to_dict(path)
    else:
        raw = _read_toml(path)
    if scenario is not None:
        sc = _read_toml(Path(resolve_scenario(scenario)))
        unknown = set(sc) - {"scenario", "control"}
        if unknown:
            raise TopologyError(f"{scenario}: unknown table '{sorted(unknown)[0]}' "
                                "(a scenario file holds [scenario] and [control])")
        raw = dict(raw)
        if "scenario" in sc:
            raw["scenario"] = _paths_from(Path(resolve_scenario(scenario)).parent,
                                          sc["scenario"])
        if "control" in sc:
            merged = dict(raw.get("control", {}))
            for k, v in sc["control"].items():
                if isinstance(v, dict):
                    merged[k] = {**merged.get(k, {}), **v}
                else:
                    merged[k] = v
            raw["control"] = merged
        try:
            built = build_case(raw, source=str(path))
        except TopologyError as exc:  # what the scenario file brought: named after it
            rest = str(exc).partition(": ")[2]
            ours = ("[scenario", "scenario") + (("[control",) if "control" in sc else ())
            if rest.startswith(ours):
                raise TopologyError(f"{scenario}: {rest}") from None
            raise
    else:
        built = build_case(raw, source=str(path))
    say_defaults(built)
    return built if control is None else with_control_mode(built, control)


def _paths_from(folder: Path, scenario: Any) -> Any:
    """A scenario table with its relative csv profile paths made relative to ``folder``
    (the scenario file's; a case's own scenario resolves from the case file)."""
    if not isinstance(scenario, dict) or not isinstance(scenario.get("res_profile"), list):
        return scenario
    profiles = []
    for pr in scenario["res_profile"]:
        if isinstance(pr, dict) and pr.get("kind") == "csv" and isinstance(pr.get("path"), str) \
                and not Path(pr["path"]).is_absolute():
            pr = {**pr, "path": str(folder / pr["path"])}
        profiles.append(pr)
    return {**scenario, "res_profile": profiles}


def state_weight_for_rate(rate: float, r_weights: np.ndarray) -> float:
    """Q_r whose area LQR closes the area's loop dz_r/dt = -sum(K_r) z_r at ``rate`` (1/s):
    sum(K_r) = sqrt(Q_r sum(1/R_i)) (agents.lqr, eq. 12), so Q_r = rate^2 / sum(1/R_i)."""
    return rate**2 / float(np.sum(1.0 / np.asarray(r_weights, float)))


def _q_areas(src: str, eagc: dict, areas: list[dict], q_default: float, r_gen: np.ndarray,
             gen_area: np.ndarray) -> np.ndarray:
    """Q_r per area: [control.eagc] Q_area_per_area when given; else area_rate_per_s when
    given (each area's Q_r for that rate, whatever its number of units); else each area's
    own eagc_Q_area or the default Q_area."""
    per = eagc.get("Q_area_per_area")
    if per is None:
        rate = eagc.get("area_rate_per_s")
        if rate is not None:
            return np.array([state_weight_for_rate(rate, r_gen[gen_area == a])
                             for a in range(len(areas))], float)
        return np.array([q_default if a["eagc_Q_area"] is None else a["eagc_Q_area"]
                         for a in areas], float)
    if (len(per) != len(areas) or any(isinstance(q, bool) or not isinstance(q, (int, float))
                                      or not q > 0 for q in per)):
        raise TopologyError(f"{src}: [control.eagc] Q_area_per_area must be {len(areas)} "
                            f"positive numbers, one per area (got {per!r})")
    return np.array(per, float)


def with_control_mode(case: Case, control: str) -> Case:
    """The case as control mode ``control`` runs it (topology.periods.CONTROL_MODES).

    ``eagc_agc_rate``: E-AGC's area layer runs at the AGC's cycle (the system layer at the
    next whole multiple of it) and each area's Q_r is set so that its total LQR gain
    sum K_r = sqrt(Q_r sum 1/R_i) equals the AGC's integral gain k_i. ``eagc_system``:
    [control.eagc] coordination = "system" with Q_s raised to the case's Q_r (the system
    layer then carries the steady state; docs/formulation.md). Other modes: the case as is.
    """
    try:
        mode = control_mode(control)
    except ValueError as exc:
        raise TopologyError(str(exc)) from None
    if not (mode.agc_rate or mode.system_coordinated or mode.utility):
        return case
    raw = copy.deepcopy(case.raw)
    ctl = raw.setdefault("control", {})
    if mode.utility:
        return build_case(with_utility_agc(case, raw), case.source)
    if mode.system_coordinated:
        eg = ctl.setdefault("eagc", {})
        eg["coordination"] = "system"
        eg["Q_system"] = max(float(case.control["eagc"]["Q_system"]),
                             float(case.control["eagc"]["Q_area"]))
        return build_case(raw, case.source)
    cycle = float(case.control["agc_period_s"])
    ctl["area_period_s"] = cycle
    ctl["system_period_s"] = cycle * max(1, math.ceil(case.control["system_period_s"] / cycle
                                                      - 1e-9))
    eg = ctl.setdefault("eagc", {})
    eg.pop("Q_area_per_area", None)  # every area's Q_r from AGC's rate k_i instead
    eg["area_rate_per_s"] = float(case.control["agc"]["ki"])
    return build_case(raw, case.source)


def with_utility_agc(case: Case, raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` (a copy of the case's) with [control.agc] and the AGC cycle set from
    [control.agc_utility]: what control mode ``agc_utility`` runs. Economic participation
    needs a cost for every unit; a case without costs shares by rating."""
    ut = case.control["agc_utility"]
    ctl = raw.setdefault("control", {})
    agc = ctl.setdefault("agc", {})
    for key in ("ki", "kp", "ace_filter_s", "deadband_pct", "assist_pct", "assist_gain"):
        agc[key] = ut[key]
    costed = all(c1 > 0 or c2 > 0 or pwl is not None for c1, c2, pwl in zip(
        case.gens.cost_c1, case.gens.cost_c2, case.gens.cost_pwl, strict=True))
    agc["participation"] = ut["participation"] if costed else "rating"
    ctl["agc_period_s"] = ut["period_s"]
    return raw


NOTICE_ENV = "EAGC_DEFAULTS_SAID"  # set once the notice is out: processes a run spawns inherit it


def say_defaults(case: Case) -> None:
    """The one-line notice on stderr of what the case's source did not give (``[case]
    defaulted``), once per command (not again in the processes it starts)."""
    import os
    import sys

    if case.defaulted and os.environ.get(NOTICE_ENV) != case.source:
        print(f"eagc: notice: {Path(case.source).name}: {case.defaulted}", file=sys.stderr)
        os.environ[NOTICE_ENV] = case.source


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise TopologyError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise TopologyError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise TopologyError(f"{path}: not UTF-8 text (byte {exc.start}: "
                            f"{exc.object[exc.start:exc.start + 1]!r})") from None
    except OSError as exc:
        raise TopologyError(f"{path}: cannot read: {exc.strerror}") from None


def _check_entry(src: str, where: str, table: str, entry: Any) -> dict[str, Any]:
    """Apply the declared fields of ``table`` to one entry: types, defaults, constraints."""
    if not isinstance(entry, dict):
        raise TopologyError(f"{src}: {where}: expected a table, got {type(entry).__name__}")
    fields: dict[str, Field] = {f.name: f for f in TABLES[table]}
    unknown = set(entry) - set(fields)
    if unknown:
        name = sorted(unknown)[0]
        raise TopologyError(f"{src}: {where}: unknown parameter '{name}' "
                            f"(expected one of {', '.join(fields)})")
    out: dict[str, Any] = {}
    for f in fields.values():
        if f.name not in entry:
            if f.default is REQUIRED:
                raise TopologyError(f"{src}: {where}: missing parameter '{f.name}' ({f.info})")
            out[f.name] = f.default
            continue
        val = entry[f.name]
        if val is None and f.default is None:  # an optional value left unset (a recording's
            out[f.name] = None  # control table holds it as null)
            continue
        kinds = f.kind if isinstance(f.kind, tuple) else (f.kind,)
        if isinstance(val, bool) and bool not in kinds:
            raise TopologyError(f"{src}: {where}: '{f.name}' must be a number, got {val!r}")
        if not isinstance(val, kinds):
            want = "/".join(k.__name__ for k in kinds)
            raise TopologyError(f"{src}: {where}: '{f.name}' must be {want}, got {val!r}")
        if isinstance(val, float) and not math.isfinite(val):
            raise TopologyError(f"{src}: {where}: '{f.name}' must be finite, got {val!r}")
        if isinstance(val, (int, float)) and not isinstance(val, bool):
            lo, dots, hi = f.check.partition("..")
            bad = (
                (f.check == ">0" and not val > 0)
                or (f.check == ">=0" and not val >= 0)
                or (bool(dots) and not float(lo) <= val <= float(hi))
                or (f.check == ">=1" and not val >= 1)
            )
            if bad:
                unit = f" {f.unit}" if f.unit and f.unit != "-" else ""
                want = f"within {lo}..{hi}" if dots else f.check
                raise TopologyError(f"{src}: {where}: '{f.name}' must be {want}{unit} "
                                    f"(got {val})")
        if f.check == "nonempty" and not val:
            raise TopologyError(f"{src}: {where}: '{f.name}' must not be empty")
        out[f.name] = val
    return out


def _entries(src: str, raw: dict[str, Any], table: str) -> list[dict[str, Any]]:
    items = raw.get(table, [])
    if not isinstance(items, list):
        raise TopologyError(f"{src}: [{table}] must be an array of tables ([[{table}]])")
    out, seen = [], set()
    for k, e in enumerate(items):
        where = f"{table}[{k}]"
        if isinstance(e, dict) and "id" in e:
            where = f"{table} '{e['id']}'"
        ent = _check_entry(src, where, table, e)
        if ent["id"] in seen:
            raise TopologyError(f"{src}: {where}: duplicate id")
        seen.add(ent["id"])
        out.append(ent)
    return out


def _index(src: str, where: str, key: str, value: Any, ids: dict[Any, int], what: str) -> int:
    if value not in ids:
        raise TopologyError(f"{src}: {where}: '{key}' names unknown {what} {value!r}")
    return ids[value]


_KEY_ID = re.compile(r"^[A-Za-z0-9_.-]+$")  # as wire.protocol.check_id


def build_case(raw: dict[str, Any], source: str = "<dict>") -> Case:
    """Validate a parsed case mapping and build the :class:`Case` (system-base arrays)."""
    src = Path(source).name
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise TopologyError(f"{src}: unknown table '{sorted(unknown)[0]}' "
                            f"(expected {', '.join(sorted(_TOP_KEYS))})")
    if "case" not in raw:
        raise TopologyError(f"{src}: missing [case] table")
    head = _check_entry(src, "[case]", "case", raw["case"])
    s_base = float(head["s_base_mva"])

    areas = _entries(src, raw, "area")
    buses = _entries(src, raw, "bus")
    gens = _entries(src, raw, "generator")
    lines = _entries(src, raw, "line")
    loads = _entries(src, raw, "load")
    res = _entries(src, raw, "res")
    if not buses:
        raise TopologyError(f"{src}: no [[bus]] entries")
    if not gens:
        raise TopologyError(f"{src}: no [[generator]] entries")
    if not areas:
        raise TopologyError(f"{src}: no [[area]] entries")
    for table, ents in (("generator", gens), ("area", areas)):  # they name message keys
        for ent in ents:
            if not _KEY_ID.match(str(ent["id"])):
                raise TopologyError(f"{src}: [[{table}]] id {str(ent['id'])!r}: use letters, "
                                    "digits, '_', '.' or '-' (it is part of message keys)")

    area_ix = {a["id"]: k for k, a in enumerate(areas)}
    bus_ix = {b["id"]: k for k, b in enumerate(buses)}
    bus_area = np.array([_index(src, f"bus '{b['id']}'", "area", b["area"], area_ix, "area")
                         for b in buses])

    gen_bus = np.array([_index(src, f"generator '{g['id']}'", "bus", g["bus"], bus_ix, "bus")
                        for g in gens])
    gen_area = bus_area[gen_bus]
    for a, ent in enumerate(areas):
        if not np.any(gen_area == a):
            raise TopologyError(f"{src}: area '{ent['id']}' has no generator")
    slack = [k for k, g in enumerate(gens) if g["slack"]]
    if not slack:
        raise TopologyError(f"{src}: one generator must have slack = true (found none)")
    if len({g["bus"] for g in gens if g["slack"]}) != len(slack):
        raise TopologyError(f"{src}: two slack generators at one bus (one angle reference per "
                            "bus)")

    lf, lt = [], []
    for ln in lines:
        where = f"line '{ln['id']}'"
        f_ = _index(src, where, "from", ln["from"], bus_ix, "bus")
        t_ = _index(src, where, "to", ln["to"], bus_ix, "bus")
        if f_ == t_:
            raise TopologyError(f"{src}: {where}: 'from' and 'to' are the same bus {ln['from']!r}")
        if ln["r"] == 0 and ln["x"] == 0:
            raise TopologyError(f"{src}: {where}: r = x = 0 (a zero impedance)")
        lf.append(f_)
        lt.append(t_)
    lf_a, lt_a = np.array(lf, dtype=int), np.array(lt, dtype=int)
    _check_connected(src, [b["id"] for b in buses], lf_a, lt_a,
                     {bus_ix[g["bus"]] for g in gens if g["slack"]})

    load_bus = np.array([_index(src, f"load '{ld['id']}'", "bus", ld["bus"], bus_ix, "bus")
                         for ld in loads], dtype=int)
    res_bus = np.array([_index(src, f"res '{r_['id']}'", "bus", r_["bus"], bus_ix, "bus")
                        for r_ in res], dtype=int)

    mva = np.array([g["mva"] for g in gens], float)
    base = mva / s_base  # machine base -> system base for power-like quantities

    def garr(key: str) -> np.ndarray:
        return np.array([g[key] for g in gens], float)

    def garr_or(key: str, default: np.ndarray) -> np.ndarray:
        """Per-generator value of ``key``, ``default`` where the entry leaves it unset."""
        return np.array([d if g[key] is None else g[key] for g, d in zip(gens, default,
                                                                          strict=True)], float)

    p_max = garr_or("p_max_mw", mva)
    p_min = garr("p_min_mw")
    for k, g in enumerate(gens):
        if not p_min[k] < p_max[k]:
            raise TopologyError(f"{src}: generator '{g['id']}': p_min_mw {p_min[k]:g} must be "
                                f"below p_max_mw {p_max[k]:g}")
    # turbine-governor fields from the unit classes; %/min of rating -> pu on S_b per s
    try:
        units, ramp_up, ramp_down = resolve_units(src, gens, float(head["f_base_hz"]))
    except ValueError as exc:
        raise TopologyError(str(exc)) from None
    ramp_scale = mva / s_base / 100.0 / 60.0

    def ramp(pct: list[float | None]) -> np.ndarray:
        return np.array([np.inf if v is None else v for v in pct], float) * ramp_scale

    costs = [_unit_cost(src, g) for g in gens]
    control = _build_control(src, raw.get("control", {}))
    default_part = (economic_participation(src, gens, costs)
                    if control["agc"]["participation"] == "economic" else mva)
    part = np.array([np.nan if g["agc_participation"] is None else g["agc_participation"]
                     for g in gens])
    for a in range(len(areas)):
        m = gen_area == a
        if np.all(np.isnan(part[m])):
            part[m] = default_part[m]
        elif np.any(np.isnan(part[m])):
            raise TopologyError(f"{src}: area '{areas[a]['id']}': give agc_participation for "
                                "every generator of the area or for none")
        tot = part[m].sum()
        if not tot > 0:
            raise TopologyError(f"{src}: area '{areas[a]['id']}': agc_participation sums to 0")
        part[m] = part[m] / tot

    r_gen, r_system = garr("eagc_R"), np.array([a["eagc_R_system"] for a in areas], float)
    if control["eagc"]["weights"] == "cost":
        r_gen, r_system = cost_weights(src, gens, gen_area, len(areas))
    agc_default = control["agc"]["limit_mw"]
    q_default = control["eagc"]["Q_area"]

    bus_shunt = np.array([b["shunt_g"] + 1j * b["shunt_b"] for b in buses], complex)
    # a bus needs capacitance for its voltage state: line charging + shunt
    charging = np.zeros(len(buses))
    for k, ln in enumerate(lines):
        charging[lf[k]] += ln["b"] / 2 / ln["tap"] ** 2  # as the model places it
        charging[lt[k]] += ln["b"] / 2
    # capacitance the bus would have below min_bus_shunt_b is topped up for the dynamic
    # model only (plant_sim.model compensates it at nominal frequency): the power flow
    # solves the case's own shunts, reactors included
    total_b = charging + bus_shunt.imag
    min_b = float(head["min_bus_shunt_b"])
    cap_added = np.where(total_b < min_b, min_b - total_b, 0.0)

    case = Case(
        name=head["name"],
        source=source,
        s_base_mva=s_base,
        f_base_hz=float(head["f_base_hz"]),
        areas=Areas(
            ids=[a["id"] for a in areas],
            names=[a["name"] or str(a["id"]) for a in areas],
            bias=[_bias(src, a) for a in areas],
            R_system=r_system,
            Q_area=_q_areas(src, control["eagc"], areas, q_default, r_gen, gen_area),
            agc_limit=np.array([agc_default if a["agc_limit_mw"] is None else a["agc_limit_mw"]
                                for a in areas], float) / s_base,
        ),
        buses=Buses(ids=[b["id"] for b in buses], area=bus_area, shunt=bus_shunt,
                    cap_added=cap_added,
                    va_ref=np.radians([b["va_deg"] for b in buses]),
                    vm_start=np.array([b["vm_pu"] for b in buses], float)),
        gens=Generators(
            ids=[g["id"] for g in gens],
            bus=gen_bus,
            area=gen_area,
            mva=mva,
            p=garr("p_mw") / s_base,
            v_set=garr("v_set"),
            slack=slack[0],
            angle_ref=np.array(slack, int),
            M=2.0 * garr("H") * base,
            D=garr("D") * base,
            K_t=garr("K_t") * base,
            T_u=garr("T_u"),
            T_g=garr("T_g"),
            r=garr("r"),
            x_d=garr("x_d") / base,
            r_a=garr("r_a") / base,
            participation=part,
            R=r_gen,
            p_max=p_max / s_base,
            p_min=p_min / s_base,
            ramp_up=ramp(ramp_up),
            ramp_down=ramp(ramp_down),
            units=units,
            cost_c2=garr("cost_c2"),
            cost_c1=garr("cost_c1"),
            cost_c0=garr("cost_c0"),
            cost_pwl=tuple(costs),
        ),
        lines=Lines(
            ids=[ln["id"] for ln in lines],
            f=lf_a,
            t=lt_a,
            r=np.array([ln["r"] for ln in lines], float),
            x=np.array([ln["x"] for ln in lines], float),
            b=np.array([ln["b"] for ln in lines], float),
            tap=np.array([ln["tap"] for ln in lines], float),
            tie=bus_area[lf_a] != bus_area[lt_a] if lines else np.zeros(0, bool),
            shift=np.radians([ln["shift_deg"] for ln in lines]),
        ),
        loads=build_loads(src, loads, load_bus, s_base),
        res=build_res(src, res, res_bus, s_base, float(head["f_base_hz"])),
        exciters=build_exciters(src, raw.get("exciter"), {g["id"]: k for k, g in enumerate(gens)}),
        control=control,
        scenario=Scenario(duration_s=60.0),
        raw=raw,
        defaulted=head["defaulted"],
    )
    return replace(case, scenario=build_scenario(src, raw.get("scenario", {}), case))


def cost_weights(src: str, gens: list[dict[str, Any]], gen_area: np.ndarray, n_areas: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """E-AGC weights from quadratic costs: R_i ∝ c2_i inside an area, R_s,a ∝ 1/sum_i 1/c2_i,
    so the LQR splits (∝ 1/R) are the equal-incremental-cost splits of a change; scaled so
    sum 1/R_i over an area is its unit count and sum 1/R_s over areas the area count (the
    gains of R = 1 everywhere)."""
    c2 = np.array([g["cost_c2"] for g in gens], float)
    if np.any(c2 <= 0):
        bad = gens[int(np.argmax(c2 <= 0))]["id"]
        raise TopologyError(f"{src}: [control.eagc] weights = 'cost' needs cost_c2 > 0 for every "
                            f"generator (generator '{bad}' has {c2[c2 <= 0][0]:g})")
    inv = np.bincount(gen_area, weights=1.0 / c2, minlength=n_areas)  # sum 1/c2 per area
    count = np.bincount(gen_area, minlength=n_areas)
    r_gen = c2 * inv[gen_area] / count[gen_area]
    r_system = inv.sum() / n_areas / inv
    return r_gen, r_system


def economic_participation(src: str, gens: list[dict[str, Any]],
                           costs: list[tuple[np.ndarray, np.ndarray] | None]) -> np.ndarray:
    """AGC participation from the units' costs: the split of a small change that keeps equal
    incremental cost, 1/(2 c2) for a quadratic cost; a unit with a linear cost (c2 = 0, or
    a piecewise-linear curve: its slope at the dispatch) by 1/marginal cost."""
    out = []
    for g, pwl in zip(gens, costs, strict=True):
        if pwl is not None:
            x, y = pwl
            k = min(max(int(np.searchsorted(x, g["p_mw"], side="right")) - 1, 0), len(x) - 2)
            marginal = (y[k + 1] - y[k]) / (x[k + 1] - x[k])
        elif g["cost_c2"] > 0:
            out.append(1.0 / (2.0 * g["cost_c2"]))
            continue
        else:
            marginal = g["cost_c1"]
        if not marginal > 0:
            raise TopologyError(f"{src}: generator '{g['id']}': economic AGC participation needs "
                                "a positive marginal cost (cost_c2 > 0 or cost_c1 > 0)")
        out.append(1.0 / marginal)
    return np.array(out, float)


def _unit_cost(src: str, g: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """A generator's piecewise-linear cost points (MW increasing, $/h), None if it has none."""
    mw, usd = g["cost_pwl_mw"], g["cost_pwl_usd_h"]
    if mw is None and usd is None:
        return None
    where = f"generator '{g['id']}'"
    if mw is None or usd is None:
        raise TopologyError(f"{src}: {where}: give both cost_pwl_mw and cost_pwl_usd_h")
    ok = (len(mw) == len(usd) >= 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                           and math.isfinite(v) for v in [*mw, *usd]))
    if not ok:
        raise TopologyError(f"{src}: {where}: cost_pwl_mw and cost_pwl_usd_h must be lists of "
                            "at least 2 finite numbers, of the same length")
    x = np.array(mw, float)
    if np.any(np.diff(x) <= 0):
        raise TopologyError(f"{src}: {where}: cost_pwl_mw must increase")
    return x, np.array(usd, float)


def _bias(src: str, area: dict[str, Any]) -> Any:
    """The area's frequency bias setting: 'natural' or B in MW/0.1 Hz (NERC: negative)."""
    b = area["agc_bias"]
    if isinstance(b, str):
        if b != "natural":
            raise TopologyError(f"{src}: area '{area['id']}': agc_bias must be a negative number "
                                f"(MW/0.1 Hz) or 'natural', got {b!r}")
        return b
    if not b < 0:
        raise TopologyError(f"{src}: area '{area['id']}': agc_bias must be < 0 MW/0.1 Hz "
                            f"(NERC's sign; got {b})")
    return float(b)


def _build_control(src: str, raw: Any) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise TopologyError(f"{src}: [control] must be a table")
    top = {k: v for k, v in raw.items() if not isinstance(v, dict)}
    sub = {k: v for k, v in raw.items() if isinstance(v, dict)}
    unknown = set(sub) - {"agc", "agc_utility", "eagc", "nerc"}
    if unknown:
        raise TopologyError(f"{src}: unknown table [control.{sorted(unknown)[0]}] "
                            "(expected [control.agc], [control.agc_utility], [control.eagc] "
                            "or [control.nerc])")
    out = _check_entry(src, "[control]", "control", top)
    out["agc"] = _check_entry(src, "[control.agc]", "control.agc", sub.get("agc", {}))
    out["agc_utility"] = _check_entry(src, "[control.agc_utility]", "control.agc_utility",
                                      sub.get("agc_utility", {}))
    out["eagc"] = _check_entry(src, "[control.eagc]", "control.eagc", sub.get("eagc", {}))
    out["nerc"] = _check_entry(src, "[control.nerc]", "control.nerc", sub.get("nerc", {}))
    for key, allowed in (("coordination", ("tie", "system")), ("weights", ("given", "cost"))):
        if out["eagc"][key] not in allowed:
            raise TopologyError(f"{src}: [control.eagc]: '{key}' must be "
                                f"{' or '.join(map(repr, allowed))} (got {out['eagc'][key]!r})")
    if out["network"] not in ("dynamic", "phasor"):
        raise TopologyError(f"{src}: [control]: 'network' must be 'dynamic' or 'phasor' "
                            f"(got {out['network']!r})")
    for key in ("plant_integrator", "phasor_integrator"):
        if out[key] not in ("radau", "bdf2"):
            raise TopologyError(f"{src}: [control]: '{key}' must be 'radau' or 'bdf2' "
                                f"(got {out[key]!r})")
    for table in ("agc", "agc_utility"):
        if out[table]["participation"] not in ("rating", "economic"):
            raise TopologyError(f"{src}: [control.{table}]: 'participation' must be 'rating' "
                                f"or 'economic' (got {out[table]['participation']!r})")
    bs = out["nerc"]["interconnection_bias_mw_per_01hz"]
    if not (bs == "sum" or (not isinstance(bs, str) and bs < 0)):
        raise TopologyError(f"{src}: [control.nerc]: 'interconnection_bias_mw_per_01hz' must be "
                            f"'sum' or a negative number (got {bs!r})")
    base = out["component_period_s"]
    for key in ("area_period_s", "system_period_s", "agc_period_s"):
        ratio = out[key] / base
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise TopologyError(f"{src}: [control]: '{key}' = {out[key]} must be a whole "
                                f"multiple of component_period_s = {base}")
    ratio = out["system_period_s"] / out["area_period_s"]
    if abs(ratio - round(ratio)) > 1e-9:
        raise TopologyError(f"{src}: [control]: 'system_period_s' = {out['system_period_s']} must "
                            f"be a whole multiple of area_period_s = {out['area_period_s']}")
    return out


_EVENT_KEYS = {
    "load_step": {"kind", "t", "loads", "scale"},
    "load_ramp": {"kind", "t", "t_end", "loads", "scale"},
    "line_trip": {"kind", "t", "line"},
}
_PROFILE_KEYS = {
    "constant": set(),
    "step": {"t", "value"},
    "ramp": {"t", "t_end", "value"},
    "stochastic": {"seed", "sigma", "tau_s", "dt_s", "t"},
    "multiscale": {"seed", "sigmas", "taus_s", "dt_s", "t"},
    "csv": {"path"},
}


def build_scenario(src: str, raw: Any, case: Case) -> Scenario:
    """Validate the [scenario] table: duration, disturbance events and RES profiles."""
    if not isinstance(raw, dict):
        raise TopologyError(f"{src}: [scenario] must be a table")
    unknown = set(raw) - {"duration_s", "event", "res_profile", "impairment", "impairment_seed",
                          "fault"}
    if unknown:
        raise TopologyError(f"{src}: [scenario]: unknown key '{sorted(unknown)[0]}' "
                            "(expected duration_s, event, res_profile, impairment, "
                            "impairment_seed, fault)")
    seed = raw.get("impairment_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise TopologyError(f"{src}: [scenario]: impairment_seed must be an integer >= 0")
    imp = raw.get("impairment", [])
    if not isinstance(imp, list):
        raise TopologyError(f"{src}: [scenario]: impairment must be an array of tables")
    duration = raw.get("duration_s", 60.0)
    if not isinstance(duration, (int, float)) or isinstance(duration, bool) or not duration > 0:
        raise TopologyError(f"{src}: [scenario]: duration_s must be > 0 (got {duration!r})")
    load_ix = {ld: k for k, ld in enumerate(case.loads.ids)}
    line_ix = {ln: k for k, ln in enumerate(case.lines.ids)}
    res_ix = {r: k for k, r in enumerate(case.res.ids)}
    events = []
    for k, ev in enumerate(raw.get("event", [])):
        where = f"scenario event[{k}]"
        if not isinstance(ev, dict) or ev.get("kind") not in _EVENT_KEYS:
            got = ev.get("kind") if isinstance(ev, dict) else ev
            raise TopologyError(f"{src}: {where}: 'kind' must be one of "
                                f"{', '.join(_EVENT_KEYS)} (got {got!r})")
        kind = ev["kind"]
        extra = set(ev) - _EVENT_KEYS[kind]
        missing = _EVENT_KEYS[kind] - set(ev) - {"loads"}
        if extra:
            raise TopologyError(f"{src}: {where} ({kind}): unknown key '{sorted(extra)[0]}'")
        if missing:
            raise TopologyError(f"{src}: {where} ({kind}): missing key '{sorted(missing)[0]}'")
        t = _num(src, where, "t", ev["t"], lo=0.0)
        t_end = _num(src, where, "t_end", ev.get("t_end", t), lo=t)
        if kind == "line_trip":
            targets = np.array([_index(src, where, "line", ev["line"], line_ix, "line")])
            value = 0.0
        else:
            sel = ev.get("loads", "all")
            if sel == "all":
                targets = np.arange(case.loads.n)
            elif isinstance(sel, list):
                targets = np.array([_index(src, where, "loads", s, load_ix, "load") for s in sel])
            else:
                raise TopologyError(f"{src}: {where}: 'loads' must be \"all\" or a list of ids")
            if len(targets) == 0:
                raise TopologyError(f"{src}: {where}: selects no load")
            value = _num(src, where, "scale", ev["scale"], lo=0.0, strict=True)
        events.append(Event(kind, t, t_end, targets.astype(int), value))
    profiles = []
    for k, pr in enumerate(raw.get("res_profile", [])):
        where = f"scenario res_profile[{k}]"
        if not isinstance(pr, dict) or pr.get("kind") not in _PROFILE_KEYS:
            raise TopologyError(f"{src}: {where}: 'kind' must be one of {', '.join(_PROFILE_KEYS)}")
        kind = pr["kind"]
        if "res" not in pr:
            raise TopologyError(f"{src}: {where}: missing key 'res'")
        ix = _index(src, where, "res", pr["res"], res_ix, "res")
        params = {k2: v for k2, v in pr.items() if k2 not in ("kind", "res")}
        extra = set(params) - _PROFILE_KEYS[kind]
        if extra:
            raise TopologyError(f"{src}: {where} ({kind}): unknown key '{sorted(extra)[0]}'")
        need = {"step": {"t", "value"}, "ramp": {"t", "t_end", "value"},
                "stochastic": {"seed", "sigma"}, "multiscale": {"seed", "sigmas", "taus_s"},
                "csv": {"path"}}.get(kind, set())
        if need - set(params):
            raise TopologyError(f"{src}: {where} ({kind}): missing key "
                                f"'{sorted(need - set(params))[0]}'")
        if kind == "multiscale":
            _check_multiscale(src, where, params)
        if kind == "csv":
            p = Path(params["path"])
            if not p.is_absolute():
                p = Path(case.source).parent / p
            params["path"] = str(p)
        profiles.append(ResProfile(ix, kind, params))
    faults = _faults(src, raw.get("fault", []), case, float(duration))
    return Scenario(float(duration), events, profiles, tuple(imp), seed, faults)


def _check_multiscale(src: str, where: str, params: dict[str, Any]) -> None:
    """sigmas and taus_s: lists of the same length, sigmas >= 0, taus_s > 0."""
    sig, tau = params["sigmas"], params["taus_s"]
    numbers = (isinstance(sig, list) and isinstance(tau, list) and len(sig) == len(tau) >= 1
               and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in [*sig, *tau]))
    if not numbers or min(sig) < 0 or min(tau) <= 0:
        raise TopologyError(f"{src}: {where} (multiscale): 'sigmas' (>= 0) and 'taus_s' (> 0, s) "
                            "must be lists of numbers of the same length")


def _faults(src: str, raw: Any, case: Case, duration: float) -> tuple[Fault, ...]:
    """Validate ``[[scenario.fault]]``: which process, when it is killed, when restarted."""
    if not isinstance(raw, list):
        raise TopologyError(f"{src}: [scenario]: fault must be an array of tables")
    names = ([f"gen/{g}" for g in case.gens.ids] + [f"area/{a}" for a in case.areas.ids]
             + ["coordinator"])
    out: list[Fault] = []
    for k, f in enumerate(raw):
        where = f"scenario fault[{k}]"
        if not isinstance(f, dict):
            raise TopologyError(f"{src}: {where}: expected a table")
        extra = set(f) - {"process", "kill_at", "restart_at"}
        if extra:
            raise TopologyError(f"{src}: {where}: unknown key '{sorted(extra)[0]}' "
                                "(expected process, kill_at, restart_at)")
        proc = f.get("process")
        if proc not in names:
            raise TopologyError(f"{src}: {where}: 'process' must be one of {', '.join(names)} "
                                f"(got {proc!r}; the plant is the physical system and cannot "
                                "be faulted)")
        if "kill_at" not in f:
            raise TopologyError(f"{src}: {where}: missing key 'kill_at'")
        kill = _num(src, where, "kill_at", f["kill_at"], lo=0.0, strict=True)
        restart = None
        if "restart_at" in f:
            restart = _num(src, where, "restart_at", f["restart_at"], lo=kill, strict=True)
        if kill >= duration:
            raise TopologyError(f"{src}: {where}: kill_at = {kill:g} s is not before the end of "
                                f"the run ({duration:g} s)")
        if any(o.process == proc for o in out):
            raise TopologyError(f"{src}: {where}: a second fault of {proc} (one per process)")
        out.append(Fault(proc, kill, restart))
    return tuple(out)


def _num(src: str, where: str, key: str, v: Any, lo: float, strict: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TopologyError(f"{src}: {where}: '{key}' must be a finite number (got {v!r})")
    if v < lo or (strict and v == lo):
        op = ">" if strict else ">="
        raise TopologyError(f"{src}: {where}: '{key}' must be {op} {lo} (got {v})")
    return float(v)


def _check_connected(src: str, ids: list[Any], f: np.ndarray, t: np.ndarray,
                     slack_buses: set[int]) -> None:
    """Reject an island without a slack generator (an angle reference), naming a bus of it;
    islands that each hold one are solved together (MATPOWER's multi-reference cases)."""
    n = len(ids)
    adj: list[list[int]] = [[] for _ in range(n)]
    for a, b in zip(f, t, strict=False):
        adj[a].append(b)
        adj[b].append(a)
    label = -np.ones(n, int)
    for root in range(n):
        if label[root] >= 0:
            continue
        label[root] = root
        todo = deque([root])
        while todo:
            k = todo.popleft()
            for j in adj[k]:
                if label[j] < 0:
                    label[j] = root
                    todo.append(j)
    roots, sizes = np.unique(label, return_counts=True)
    held = {label[b] for b in slack_buses}
    if len(roots) > 1 and not set(roots) <= held:
        main = next(r for r in roots[np.argsort(-sizes)] if r in held)
        lost = [ids[k] for k in range(n) if label[k] not in held]
        raise TopologyError(f"{src}: network is islanded: bus {lost[0]!r} is not connected to "
                            f"bus {ids[main]!r} ({len(roots)} islands, {len(lost)} bus(es) in "
                            "islands without a slack generator)")
