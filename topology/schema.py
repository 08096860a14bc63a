"""Parameter declarations of the topology TOML format.

Every table of a case file is declared here once, as data: each field with its type,
unit, default, constraint and description (ANDES ``NumParam`` style). Validation in
:mod:`topology.load` and the table in ``docs/topology.md`` are both generated from it.

Per-unit conventions: network quantities (``r``, ``x``, ``b``, ``g``) are on the case's
system base ``s_base_mva`` and the bus's nominal voltage; generator quantities whose
unit says "machine base" are on the generator's own rating ``mva`` and are converted to
the system base when the case is loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

REQUIRED = object()


@dataclass(frozen=True)
class Field:
    """One declared parameter of a topology table."""

    name: str
    kind: type | tuple[type, ...]
    unit: str
    default: Any
    check: str  # "", ">0", ">=0", "LO..HI" (bounds included), "nonempty"
    info: str


def _f(name, kind, unit, default, check, info) -> Field:
    return Field(name, kind, unit, default, check, info)


NUM = (int, float)
ID = (int, str)

TABLES: dict[str, tuple[Field, ...]] = {
    "case": (
        _f("name", str, "", REQUIRED, "nonempty", "case name"),
        _f("description", str, "", "", "", "free text"),
        _f("defaulted", str, "", "", "",
           "what the source did not give and the reader assumed (said in a notice on load)"),
        _f("s_base_mva", NUM, "MVA", REQUIRED, ">0", "system power base S_b"),
        _f("f_base_hz", NUM, "Hz", 60.0, ">0", "nominal frequency f_0; omega_0 = 2*pi*f_0"),
        _f("min_bus_shunt_b", NUM, "pu", 1e-3, ">0",
           "smallest capacitance of a bus voltage state in the dynamic model; a bus whose "
           "lines and shunts give it less gets the difference, compensated at nominal "
           "frequency so the operating point does not move"),
    ),
    "area": (
        _f("id", ID, "", REQUIRED, "", "area identifier"),
        _f("name", str, "", "", "", "display name"),
        _f("agc_bias", (*NUM, str), "MW/0.1 Hz", "natural", "",
           "frequency bias setting B of the AGC's ACE, NERC's sign (negative), or "
           "'natural' for the area's natural response -sum(K_t/r + D) S_b/(10 f_0) "
           "(BAL-003: a setting no smaller in magnitude than the natural response)"),
        _f("eagc_R_system", NUM, "-", 1.0, ">0",
           "E-AGC system-level cost weight of this area (diagonal of R_s)"),
        _f("eagc_Q_area", NUM, "1/s^2", None, ">0",
           "E-AGC area-level state weight Q_r (defaults to [control.eagc] Q_area)"),
        _f("agc_limit_mw", NUM, "MW", None, ">0",
           "conventional AGC output limit of this area (defaults to [control.agc])"),
    ),
    "bus": (
        _f("id", ID, "", REQUIRED, "", "bus identifier"),
        _f("area", ID, "", REQUIRED, "", "area the bus belongs to"),
        _f("v_kv", NUM, "kV", 1.0, ">0", "nominal voltage (voltage base), information only"),
        _f("shunt_g", NUM, "pu", 0.0, "", "bus shunt conductance on S_b (< 0: an injection)"),
        _f("shunt_b", NUM, "pu", 0.0, "", "bus shunt susceptance on S_b (capacitive > 0)"),
        _f("va_deg", NUM, "deg", 0.0, "",
           "voltage angle: held at a slack generator's bus (angle reference), the power "
           "flow's starting guess elsewhere"),
        _f("vm_pu", NUM, "pu", 1.0, ">0",
           "voltage magnitude the power flow starts from at a bus without a generator"),
    ),
    "generator": (
        _f("id", ID, "", REQUIRED, "", "generator identifier"),
        _f("bus", ID, "", REQUIRED, "", "bus it is connected to"),
        _f("mva", NUM, "MVA", REQUIRED, ">0", "rating; machine base of H, D, x_d, r_a, K_t"),
        _f("p_mw", NUM, "MW", REQUIRED, "", "dispatch in the power flow (ignored for slack)"),
        _f("v_set", NUM, "pu", 1.0, ">0", "terminal voltage set point in the power flow"),
        _f("slack", bool, "", False, "",
           "angle reference and balancing unit of the power flow; several (at different "
           "buses) hold their buses' va_deg, the first is the dynamic model's reference"),
        _f("H", NUM, "s (machine base)", REQUIRED, ">0", "inertia constant; M = 2H*mva/S_b"),
        _f("D", NUM, "pu (machine base)", REQUIRED, ">=0", "damping D of eq. (1)"),
        _f("K_t", NUM, "pu (machine base)", 1.0, ">0", "turbine gain K_t of eq. (1)"),
        _f("T_u", NUM, "s", REQUIRED, ">0", "turbine time constant T_u of eq. (1)"),
        _f("T_g", NUM, "s", REQUIRED, ">0", "governor/valve time constant T_g of eq. (1)"),
        _f("r", NUM, "pu", REQUIRED, ">0", "permanent droop r of eq. (1)"),
        _f("x_d", NUM, "pu (machine base)", REQUIRED, ">0",
           "internal (transient) reactance the EMF sits behind"),
        _f("r_a", NUM, "pu (machine base)", 0.0, ">=0", "armature resistance of that branch"),
        _f("p_max_mw", NUM, "MW", None, ">0",
           "maximum mechanical power P_max (defaults to the rating mva); also the valve's "
           "fully open position"),
        _f("p_min_mw", NUM, "MW", 0.0, ">=0",
           "minimum mechanical power P_min; also the valve's closed position"),
        _f("ramp_up_pct_min", (*NUM, str), "%/min of mva", None, ">0",
           "generation-rate constraint upward on P_m, in % of rating per minute (defaults to "
           "the unit class's; \"none\": no constraint)"),
        _f("ramp_down_pct_min", (*NUM, str), "%/min of mva", None, ">0",
           "generation-rate constraint downward on P_m, in % of rating per minute (defaults "
           "to the unit class's; \"none\": no constraint)"),
        _f("unit_class", str, "", "non_reheat", "",
           "unit class whose defaults fill the turbine-governor fields below that are unset: "
           "non_reheat (eq. (1) alone), gas_engine, steam_reheat, hydro (docs/cases.md)"),
        _f("turbine", str, "", None, "",
           "turbine model: non_reheat (eq. (1)), reheat (steam, TGOV1/IEEEG1 class) or "
           "hydro (linear penstock, HYGOV class); defaults to the class's"),
        _f("hp_fraction", NUM, "-", None, "0..1",
           "reheat: fraction F_HP of the power from the high-pressure stage (T_u is the "
           "steam-chest time constant)"),
        _f("T_rh", NUM, "s", None, ">0", "reheat: reheater time constant T_RH"),
        _f("T_w", NUM, "s", None, ">0",
           "hydro: water starting time T_w of the penstock, P_m/a = K_t(1 - T_w s)/"
           "(1 + T_w s/2) (replaces T_u)"),
        _f("droop_transient", NUM, "pu", None, ">0",
           "hydro: temporary droop R_T of the governor's transient-droop compensation"),
        _f("T_r", NUM, "s", None, ">0", "hydro: reset time T_R of the transient droop"),
        _f("deadband_mhz", NUM, "mHz", None, ">=0",
           "intentional governor deadband on the speed input, half-width (+-)"),
        _f("deadband_form", str, "", None, "",
           "no_step (output = input minus the band) or step (output jumps to the input at "
           "the band's edge)"),
        _f("valve_open_rate", NUM, "pu/s (machine base)", None, ">0",
           "valve (gate) opening rate limit, in valve stroke per s (none if unset)"),
        _f("valve_close_rate", NUM, "pu/s (machine base)", None, ">0",
           "valve (gate) closing rate limit, a positive rate (none if unset)"),
        _f("agc_participation", NUM, "-", None, ">=0",
           "conventional AGC participation factor (defaults to mva share within the area)"),
        _f("eagc_R", NUM, "-", 1.0, ">0", "E-AGC area-level cost weight (diagonal of R_r)"),
        _f("cost_c2", NUM, "$/MW^2h", 0.0, "", "quadratic coefficient of the production cost"),
        _f("cost_c1", NUM, "$/MWh", 0.0, "", "linear coefficient of the production cost"),
        _f("cost_c0", NUM, "$/h", 0.0, "", "constant term of the production cost"),
        _f("cost_pwl_mw", list, "MW", None, "",
           "piecewise-linear production cost: output points, increasing (replaces c0..c2)"),
        _f("cost_pwl_usd_h", list, "$/h", None, "",
           "piecewise-linear production cost: the cost at each of cost_pwl_mw"),
    ),
    "line": (
        _f("id", ID, "", REQUIRED, "", "line identifier"),
        _f("from", ID, "", REQUIRED, "", "from bus"),
        _f("to", ID, "", REQUIRED, "", "to bus"),
        _f("r", NUM, "pu", REQUIRED, "",
           "series resistance R_TL on S_b (< 0 only in network equivalents)"),
        _f("x", NUM, "pu", REQUIRED, "",
           "series reactance omega_0*L_TL on S_b (<= 0, series compensation: power flow only)"),
        _f("b", NUM, "pu", 0.0, "", "total line charging of the pi model (b/2 at each end)"),
        _f("tap", NUM, "-", 1.0, ">0", "off-nominal turns ratio at the from side"),
        _f("shift_deg", NUM, "deg", 0.0, "",
           "phase shift of the from-side ratio (phase-shifting transformer)"),
    ),
    "load": (
        _f("id", ID, "", REQUIRED, "", "load identifier"),
        _f("bus", ID, "", REQUIRED, "", "bus it is connected to"),
        _f("p_mw", NUM, "MW", REQUIRED, "",
           "active power at the operating point (negative: net embedded generation, "
           "constant power)"),
        _f("q_mvar", NUM, "Mvar", 0.0, "",
           "reactive power at the operating point (negative: capacitive)"),
        _f("p_const_z", NUM, "-", None, "0..1",
           "fraction of p_mw drawn as constant impedance (defaults to what p_const_i and "
           "p_const_p leave; 0 for a negative load)"),
        _f("p_const_i", NUM, "-", 0.0, "0..1", "fraction of p_mw drawn as constant current"),
        _f("p_const_p", NUM, "-", None, "0..1",
           "fraction of p_mw drawn as constant power (defaults to 0; 1 for a negative load)"),
        _f("q_const_z", NUM, "-", None, "0..1",
           "fraction of q_mvar drawn as constant impedance (defaults to the remainder)"),
        _f("q_const_i", NUM, "-", 0.0, "0..1", "fraction of q_mvar drawn as constant current"),
        _f("q_const_p", NUM, "-", None, "0..1",
           "fraction of q_mvar drawn as constant power (defaults to 0; 1 for a negative load)"),
        _f("p_freq", NUM, "pu/pu", 0.0, "",
           "frequency dependence of P: P = P_zip(V) (1 + p_freq * df/f_0), df of the area"),
        _f("q_freq", NUM, "pu/pu", 0.0, "", "frequency dependence of Q, as p_freq"),
        _f("tau_c", NUM, "s", 0.01, ">0",
           "lag of the constant-current/constant-power part's current behind its reference "
           "(a voltage filter)"),
    ),
    "res": (
        _f("id", ID, "", REQUIRED, "", "renewable source identifier"),
        _f("bus", ID, "", REQUIRED, "", "bus it is connected to"),
        _f("p_mw", NUM, "MW", REQUIRED, ">=0", "active power at the operating point"),
        _f("q_mvar", NUM, "Mvar", 0.0, "", "reactive power at the operating point"),
        _f("tau_i", NUM, "s", 0.01, ">0", "inverter current-loop time constant"),
        _f("tau_v", NUM, "s", 0.01, ">0", "voltage-measurement filter time constant"),
        _f("mva", NUM, "MVA", None, ">0",
           "inverter rating, base of i_max and of the frequency-watt droop (defaults to the "
           "operating-point |S|)"),
        _f("i_max", NUM, "pu (rating)", None, ">0",
           "current limit |i| <= i_max, pu of rated current at 1 pu voltage (none if unset)"),
        _f("current_priority", str, "", "p", "",
           "which current is kept when |i| would exceed i_max: 'p' (active) or 'q' (reactive)"),
        _f("freq_watt", bool, "", False, "",
           "frequency-watt response (IEEE 1547-2018 frequency droop) on"),
        _f("fw_db_hz", NUM, "Hz", 0.036, ">=0",
           "frequency-watt deadband dbOF = dbUF (IEEE 1547-2018 default 0.036 Hz)"),
        _f("fw_k", NUM, "pu/pu", 0.05, ">0",
           "frequency-watt droop kOF = kUF: P = P0 - (f - f0 - db)/(f0 k) (1547 default 0.05)"),
        _f("fw_response_s", NUM, "s", 5.0, ">0",
           "frequency-watt open-loop response time to 90 % (1547 default 5 s)"),
    ),
    "exciter": (
        _f("generator", ID, "", REQUIRED, "", "generator whose EMF magnitude it drives"),
        _f("K", NUM, "pu/pu", 100.0, ">0", "regulator gain (SEXS K)"),
        _f("T_A", NUM, "s", 1.0, ">=0", "lead time constant of the transient gain reduction"),
        _f("T_B", NUM, "s", 10.0, ">0", "lag time constant of the transient gain reduction"),
        _f("T_E", NUM, "s", 0.05, ">0", "exciter time constant (lag of the EMF magnitude)"),
        _f("T_R", NUM, "s", 0.01, ">0", "terminal-voltage transducer time constant"),
        _f("E_min", NUM, "pu", 0.0, ">=0", "lower limit of the EMF magnitude |E|"),
        _f("E_max", NUM, "pu", 5.0, ">0", "upper limit of the EMF magnitude |E|"),
    ),
    "control": (
        _f("component_period_s", NUM, "s", 0.02, "0.001..1",
           "plant tick and generator-agent period (base period)"),
        _f("area_period_s", NUM, "s", 0.1, "0.001..3600", "E-AGC area-agent period"),
        _f("system_period_s", NUM, "s", 1.0, "0.001..3600", "E-AGC coordinator period"),
        _f("agc_period_s", NUM, "s", 2.0, "0.001..3600", "conventional AGC cycle"),
        _f("plant_substeps", int, "-", 4, "1..1000",
           "integrator steps per base period with the dynamic network"),
        _f("phasor_substeps", int, "-", 1, "1..1000",
           "integrator steps per base period with the phasor network (no 190-1860 Hz network "
           "modes to follow: on ACTIVSg2000 one step per 20 ms gives the nadir and settled "
           "frequency of four to 1e-6 mHz; tests/test_scaling.py)"),
        _f("plant_integrator", str, "", "radau", "",
           "integrator of the dynamic network: 'radau' (3-stage Radau IIA, order 5) or "
           "'bdf2' (two-step BDF, order 2, L-stable: one real factorisation a step; with "
           "plant_substeps = 1 the plant about 8 x faster on ACTIVSg2000, the system "
           "frequency within 0.6 mHz, but it damps the local electromechanical modes and, like Radau at "
           "these steps, the network's own; docs/formulation.md)"),
        _f("phasor_integrator", str, "", "radau", "",
           "integrator of the phasor network: 'radau' (3-stage Radau IIA, order 5, the "
           "dynamic network's) or 'bdf2' (two-step BDF, order 2, L-stable, one real "
           "factorisation a step: the plant about 5 x faster on ACTIVSg2000; it damps local "
           "electromechanical modes numerically; docs/benchmarks.md)"),
        _f("network", str, "", "dynamic", "",
           "network model: 'dynamic' (RL line, load and generator-branch currents and bus "
           "voltages as states, eqs. 2-3) or 'phasor' (quasi-static: the same elements as "
           "the algebraic current balance at nominal frequency; machines, turbines, exciters, "
           "ZIP-load and inverter lags and controllers unchanged; plant_sim.phasor)"),
        _f("u_max", NUM, "pu speed", 0.1, ">0",
           "governor's own bound on the composite u_AGC; the unit's range "
           "p_min_mw..p_max_mw and its ramp rates bound the power command first"),
        _f("anti_windup", bool, "", True, "",
           "areas and AGC re-share to units with headroom and stop integrating what no "
           "unit can follow (false: only the units' own limits act, for comparison)"),
        _f("stale_periods", int, "-", 10, "1..1000",
           "time to live of every message, in periods of the layer that uses it"),
        _f("stale_decay_s", NUM, "s", 1.0, ">0",
           "time constant with which a stale command decays to zero"),
        _f("delay_budget_s", NUM, "s", 0.0, ">=0",
           "one-way delay budget a deployment declares: every message lives at least this "
           "plus two periods of the layer that uses it (0: the largest delay the configured "
           "impairments give); a configured delay beyond the lifetimes is reported as degraded"),
    ),
    "control.agc": (
        _f("kp", NUM, "pu/pu", 0.0, ">=0", "proportional gain on ACE"),
        _f("ki", NUM, "1/s", 0.2, ">=0", "integral gain on ACE"),
        _f("limit_mw", NUM, "MW", 1e9, ">0", "output limit of each area's AGC"),
        _f("participation", str, "", "rating", "",
           "default participation factors where a unit gives no agc_participation: 'rating' "
           "(by mva) or 'economic' (from the units' costs: 1/(2 c2), or 1/marginal cost)"),
        _f("ace_filter_s", NUM, "s", 0.0, ">=0",
           "time constant of the first-order ACE filter (0: unfiltered)"),
        _f("deadband_pct", NUM, "% of area rating", 0.0, ">=0",
           "control zones: |filtered ACE| up to this gives no correction (deadband)"),
        _f("assist_pct", NUM, "% of area rating", 2.0, ">=0",
           "control zones: beyond this |filtered ACE| the assist zone's gain applies"),
        _f("assist_gain", NUM, "-", 1.0, ">=1", "gain factor of the assist zone (1: none)"),
    ),
    # the settings control mode 'agc_utility' runs the AGC with (docs/formulation.md,
    # "Utility-grade AGC": the source of each value)
    "control.agc_utility": (
        _f("ki", NUM, "1/s", 0.05, ">=0",
           "integral gain on ACE: a 20 s restoration time constant (AGC acts over tens of "
           "seconds to minutes, IEEE AGC Task Force 1992)"),
        _f("kp", NUM, "pu/pu", 0.0, ">=0", "proportional gain on ACE"),
        _f("period_s", NUM, "s", 4.0, "0.001..3600",
           "AGC cycle (2-4 s in utility practice; ANDES samples ACE every 4 s)"),
        _f("ace_filter_s", NUM, "s", 8.0, ">=0",
           "time constant of the first-order ACE filter (GridDyn AGControl's input filter)"),
        _f("deadband_pct", NUM, "% of area rating", 0.05, ">=0",
           "control zones: |filtered ACE| up to this gives no correction"),
        _f("assist_pct", NUM, "% of area rating", 5.0, ">=0",
           "control zones: beyond this |filtered ACE| the assist gain applies"),
        _f("assist_gain", NUM, "-", 1.5, ">=1", "gain factor of the assist zone"),
        _f("participation", str, "", "economic", "",
           "'economic' (from the units' costs, where every unit has one; else by rating) "
           "or 'rating'"),
    ),
    "control.nerc": (
        _f("epsilon1_hz", NUM, "Hz", 0.018, ">0",
           "CPS1/BAAL bound epsilon_1 of the interconnection (BAL-001-2: Eastern 0.018, "
           "Western 0.0228, ERCOT 0.030, Quebec 0.021)"),
        _f("epsilon10_hz", NUM, "Hz", 0.0057, ">0",
           "CPS2 bound epsilon_10 (BAL-001-0, retired; value unconfirmed, see docs/formulation.md)"),
        _f("interconnection_bias_mw_per_01hz", (*NUM, str), "MW/0.1 Hz", "sum", "",
           "B_s of CPS2's L10: 'sum' of the areas' bias settings, or a negative number"),
        _f("fr_min_change_hz", NUM, "Hz", 0.001, ">=0",
           "BAL-003 frequency response: a point B (mean of 20-52 s after the event) within "
           "this of point A leaves the measure undefined (null, restored_by_B), as when "
           "secondary control has restored the frequency by then; chosen: 1 mHz, the "
           "resolution event frequency data is commonly given at"),
    ),
    "control.eagc": (
        _f("washout_s", NUM, "s", 5.0, ">0",
           "washout T_w on the component-level law (removes its d.c. gain)"),
        _f("component_gain", NUM, "-", 1.0, ">=0", "gain on the paper's u_AGC,c"),
        _f("Q_area", NUM, "1/s^2", 1.0, ">0", "area-level LQR state weight Q_r"),
        _f("Q_system", NUM, "1/s^2", 0.01, ">0", "system-level LQR state weight Q_s"),
        _f("coordination", str, "", "tie", "",
           "how areas share an imbalance: 'tie' (z_r carries the tie-line deviation, each "
           "area restores its scheduled interchange) or 'system' (the paper's: no scheduled "
           "interchange, z_r = sum z_c, the area term washed out, R_s sets the split)"),
        _f("area_washout_s", NUM, "s", 5.0, ">0",
           "'system' coordination: washout of the area LQR term, so at steady state only the "
           "system command remains and R_s alone pins the split between areas"),
        _f("weights", str, "", "given", "",
           "'given' (eagc_R, eagc_R_system as the case states them) or 'cost': R_i ∝ c2_i "
           "within an area and R_s,a ∝ 1/sum(1/c2_i), so the LQR splits follow equal "
           "incremental cost"),
        _f("area_rate_per_s", NUM, "1/s", None, ">0",
           "each area's Q_r set so that its loop dz_r/dt = -sum(K_r) z_r closes at this rate, "
           "whatever its number of units: Q_r = rate^2 / sum(1/R_i) (with Q_r = 1, "
           "sum(K_r) = sqrt(sum(1/R_i)) grows with the area's size); overrides each area's "
           "eagc_Q_area and Q_area"),
        _f("Q_area_per_area", list, "1/s^2", None, "",
           "Q_r of every area in the case's area order (what eagc tune writes); overrides "
           "area_rate_per_s, each area's eagc_Q_area and Q_area"),
    ),
}


def field_map(table: str) -> dict[str, Field]:
    """The declared fields of ``table`` keyed by name."""
    return {f.name: f for f in TABLES[table]}
