"""Case-file validation: every broken file gives a one-line TopologyError naming the entry."""

from __future__ import annotations

import copy
import subprocess
import sys

import numpy as np
import pytest

from plant_sim.model import build_plant
from plant_sim.powerflow import solve_power_flow
from topology import TopologyError, load_case, shipped_cases
from topology.load import build_case


@pytest.fixture(scope="module")
def raw():
    return load_case("five_bus").raw


def broken(raw, edit):
    r = copy.deepcopy(raw)
    edit(r)
    return r


def _set(table, idx, key, value):
    def edit(r):
        r[table][idx][key] = value
    return edit


def _del(table, idx, key):
    def edit(r):
        del r[table][idx][key]
    return edit


def _islanded(r):
    # remove every line touching bus 1 -> bus 1 alone
    r["line"] = [ln for ln in r["line"] if 1 not in (ln["from"], ln["to"])]


def _area_without_generator(r):
    r["area"].append({"id": 3, "name": "Area 3"})


CASES = [
    ("unknown bus", _set("line", 0, "to", 99), "line 'L1-2': 'to' names unknown bus 99"),
    ("unknown gen bus", _set("generator", 0, "bus", 42), "generator 'G1': 'bus' names unknown bus 42"),
    ("islanded", _islanded, "network is islanded: bus 1"),
    ("zero impedance", lambda r: (_set("line", 1, "x", 0.0)(r), _set("line", 1, "r", 0.0)(r)),
     "line 'L1-3': r = x = 0"),
    ("area without generator", _area_without_generator, "area '3' has no generator"),
    ("missing parameter", _del("generator", 1, "H"), "generator 'G2': missing parameter 'H'"),
    ("non-physical inertia", _set("generator", 2, "H", -3.0), "generator 'G4': 'H' must be >0"),
    ("non-physical droop", _set("generator", 3, "r", 0.0), "generator 'G5': 'r' must be >0"),
    ("wrong type", _set("load", 0, "p_mw", "three"), "load 'LD2': 'p_mw' must be int/float"),
    ("unknown key", _set("bus", 0, "colour", "red"), "bus '1': unknown parameter 'colour'"),
    ("nan", _set("generator", 0, "D", float("nan")), "generator 'G1': 'D' must be finite"),
]


@pytest.mark.parametrize("label,edit,expect", CASES, ids=[c[0] for c in CASES])
def test_broken_case_is_rejected_with_named_entry(raw, label, edit, expect):
    with pytest.raises(TopologyError) as exc:
        build_case(broken(raw, edit), "five_bus.toml")
    msg = str(exc.value)
    assert expect in msg
    assert "\n" not in msg


def test_period_must_be_multiple_of_base(raw):
    r = broken(raw, lambda r: r["control"].__setitem__("area_period_s", 0.03))
    with pytest.raises(TopologyError, match="area_period_s"):
        build_case(r, "x.toml")


def test_slacks(raw):
    """Several slack generators at different buses are angle references of the power flow
    (the first is the dynamic model's); none, or two at one bus, is refused."""
    r = broken(raw, _set("generator", 0, "slack", True))
    case = build_case(r, "x.toml")
    assert case.gens.slack == 0 and len(case.gens.angle_ref) == 2
    op = solve_power_flow(case)
    ref_bus = case.gens.bus[case.gens.angle_ref]
    assert np.angle(op.v[ref_bus]) == pytest.approx(case.buses.va_ref[ref_bus], abs=1e-15)
    r = broken(raw, lambda r: [g.__setitem__("slack", False) for g in r["generator"]])
    with pytest.raises(TopologyError, match="one generator must have slack"):
        build_case(r, "x.toml")


def test_series_capacitor_is_power_flow_only(raw):
    """x < 0 (series compensation) solves in the power flow; the dynamic plant, whose lines
    are RL branches, refuses it with one line naming the line."""
    r = broken(raw, _set("line", 1, "x", -0.01))
    case = build_case(r, "x.toml")
    solve_power_flow(case)
    with pytest.raises(TopologyError, match=r"line 'L1-3' has x = -0\.01 pu"):
        build_plant(case)


def test_scenario_event_validation(raw):
    def edit(r):
        r["scenario"]["event"][0]["loads"] = ["LD2", "nope"]
    with pytest.raises(TopologyError, match="'loads' names unknown load 'nope'"):
        build_case(broken(raw, edit), "x.toml")


def test_shipped_cases_load():
    assert "five_bus" in shipped_cases()
    case = load_case("five_bus")
    assert case.gens.n == 4 and case.n_areas == 2 and case.res.n == 1
    assert case.lines.tie.sum() == 2  # two tie lines between the areas


def test_machine_base_conversion():
    case = load_case("five_bus")
    # G1: H = 3 s on 3.5 MVA, S_b = 25 MVA -> M = 2*3*3.5/25
    assert case.gens.M[0] == pytest.approx(2 * 3.0 * 3.5 / 25.0)
    assert case.gens.x_d[0] == pytest.approx(0.25 * 25.0 / 3.5)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "eagc.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def test_cli_broken_file_exit_2_one_line(tmp_path, raw):
    bad = tmp_path / "bad.toml"
    text = (load_case("five_bus").source and open(load_case("five_bus").source).read())
    bad.write_text(text.replace('to = 2\nr = 0.04', 'to = 77\nr = 0.04', 1))
    res = _cli("simulate", str(bad), "--duration", "1", "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown bus 77" in lines[0]
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()


def test_cli_garbage_toml_and_unknown_case(tmp_path):
    bad = tmp_path / "garbage.toml"
    bad.write_text("this is = = not toml [[[")
    res = _cli("modes", str(bad))
    assert res.returncode == 2 and "not valid TOML" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = _cli("simulate", "no_such_case")
    assert res.returncode == 2 and "unknown case 'no_such_case'" in res.stderr


def test_cli_unknown_option_exit_2_one_line():
    res = _cli("simulate", "five_bus", "--control", "pid")
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "invalid choice" in res.stderr
    res = _cli("simulate", "five_bus", "--frobnicate")
    assert res.returncode == 2 and "unrecognized arguments" in res.stderr


def test_docs_table_is_generated_from_schema():
    from pathlib import Path

    from topology.docs import schema_markdown

    page = Path(__file__).parents[1] / "docs" / "topology.md"
    assert page.read_text() == schema_markdown(), "regenerate: python -m topology.docs > docs/topology.md"


def _with_eagc(raw, **values):
    r = copy.deepcopy(raw)
    r.setdefault("control", {}).setdefault("eagc", {}).update(values)
    return r


@pytest.mark.parametrize("weights", ["given", "cost"])
def test_area_rate_sets_every_areas_loop_rate(weights):
    """[control.eagc] area_rate_per_s: each area's Q_r gives sum(K_r) = the rate, whatever
    its number of units (ieee39: 3, 2 and 5) and its R_i; Q_area_per_area overrides it."""
    from agents.lqr import integrator_lqr_gain

    raw = load_case("ieee39").raw
    case = build_case(_with_eagc(raw, area_rate_per_s=2.5, weights=weights), "ieee39.toml")
    sizes = [len(case.area_gens(a)) for a in range(case.n_areas)]
    assert len(set(sizes)) == 3
    rates = [integrator_lqr_gain(case.areas.Q_area[a], case.gens.R[case.area_gens(a)]).sum()
             for a in range(case.n_areas)]
    assert np.allclose(rates, 2.5, rtol=1e-12)
    assert len(set(np.round(case.areas.Q_area, 12))) == 3  # a weight per area size
    per = build_case(_with_eagc(raw, area_rate_per_s=2.5, Q_area_per_area=[1.0, 2.0, 3.0]),
                     "ieee39.toml")
    assert per.areas.Q_area.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("value,expect", [(0.0, "'area_rate_per_s' must be >0"),
                                          ("fast", "'area_rate_per_s' must be int/float")])
def test_a_bad_area_rate_is_one_line(raw, value, expect):
    with pytest.raises(TopologyError) as exc:
        build_case(_with_eagc(raw, area_rate_per_s=value), "five_bus.toml")
    assert expect in str(exc.value) and "\n" not in str(exc.value)


def test_eagc_at_agcs_rate_gives_every_area_agcs_integral_gain():
    """Control mode eagc_agc_rate: sum(K_r) = k_i in every area, over a case's own
    Q_area_per_area."""
    from agents.lqr import integrator_lqr_gain
    from topology.load import with_control_mode

    raw = load_case("ieee39").raw
    case = build_case(_with_eagc(raw, Q_area_per_area=[1.0, 2.0, 3.0]), "ieee39.toml")
    run = with_control_mode(case, "eagc_agc_rate")
    ki = float(case.control["agc"]["ki"])
    for a in range(run.n_areas):
        units = run.area_gens(a)
        assert integrator_lqr_gain(run.areas.Q_area[a], run.gens.R[units]).sum() == \
            pytest.approx(ki, rel=1e-12)

