"""Monolithic closed loop: plant and all controller layers in one process.

The discrete-time semantics are those of the distributed runtime. At every base tick t_k:
  1. the plant's measurements y_k are taken from x(t_k);
  2. every generator agent runs ``component_step`` on its own y_k and the latest command
     of its area, giving z_c(t_k) and u_k;
  3. on area ticks every area agent runs on the z_c(t_k) of its generators and its tie
     measurement; its new commands reach the generators from tick k+1;
  4. on system ticks the coordinator runs on the z_r(t_k); areas use its command from
     their next tick;
  5. the plant integrates [t_k, t_k+1] with u_k held (zero-order hold).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agents.area import AgcState, AreaState, agc_step, area_step
from agents.component import component_step, initial_component_state
from coordinator.system import system_step
from eagc.controllers import CONTROL_MODES, ControllerSet, build_controllers
from plant_sim.energy import energy_balance
from plant_sim.measure import area_measurements, generator_measurements
from plant_sim.phasor import is_phasor
from plant_sim.simulator import PlantSimulator
from plant_sim.turbine import limit_status
from topology.case import Case
from topology.load import with_control_mode

Progress = Callable[[float, float], None]


@dataclass
class Trajectory:
    """Sampled closed-loop signals, one row per base tick (documented in docs/outputs.md)."""

    t: list[float] = field(default_factory=list)
    omega: list[np.ndarray] = field(default_factory=list)
    p_e: list[np.ndarray] = field(default_factory=list)
    p_m: list[np.ndarray] = field(default_factory=list)
    p_m_limit: list[np.ndarray] = field(default_factory=list)  # +1/-1 P_m held at P_max/P_min
    ramp_limit: list[np.ndarray] = field(default_factory=list)  # +1/-1 P_m's rate at its GRC
    u: list[np.ndarray] = field(default_factory=list)
    v_cmd: list[np.ndarray] = field(default_factory=list)
    z_c: list[np.ndarray] = field(default_factory=list)
    z_r: list[np.ndarray] = field(default_factory=list)
    z_s: list[float] = field(default_factory=list)
    tie_export: list[np.ndarray] = field(default_factory=list)
    area_freq: list[np.ndarray] = field(default_factory=list)
    ace: list[np.ndarray] = field(default_factory=list)
    load_p: list[float] = field(default_factory=list)
    res_p: list[float] = field(default_factory=list)
    energy_residual: list[float] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class SimulationResult:
    case: Case
    control: str
    duration_s: float
    controllers: ControllerSet
    traj: dict[str, np.ndarray]
    wall_s: float
    plant_stats: dict[str, int]
    x_final: np.ndarray


def stderr_progress(label: str) -> Progress:
    """A progress callback printing 'label: t/T s (p %)' to stderr at most every 0.5 s."""
    last = [0.0]
    tty = sys.stderr.isatty()

    def show(t: float, total: float) -> None:
        now = time.monotonic()
        if t < total and now - last[0] < 0.5:
            return
        last[0] = now
        msg = f"{label}: {t:6.1f}/{total:.1f} s ({100 * t / total:3.0f} %)"
        # one write: a Ctrl-C between print's pieces left the line open (measured)
        sys.stderr.write(("\r" + msg if tty else msg) + ("" if tty and t < total else "\n"))
        sys.stderr.flush()

    return show


def simulate(case: Case, control: str, duration: float | None = None,
             progress: Progress | None = None,
             initial_z_c: np.ndarray | None = None) -> SimulationResult:
    """Run the closed loop of ``case`` under ``control`` for ``duration`` s (scenario default).

    ``initial_z_c`` starts the generators' interaction variables away from zero (z_c(t_0)
    of eq. 7), e.g. to show that the final state does not depend on it.
    """
    if control not in CONTROL_MODES:
        raise ValueError(f"unknown control '{control}' (expected one of {', '.join(CONTROL_MODES)})")
    wall0 = time.perf_counter()
    mode = CONTROL_MODES[control]
    case = with_control_mode(case, control)
    duration = float(duration if duration is not None else case.scenario.duration_s)
    sim = PlantSimulator(case)
    ctl = build_controllers(case, sim.plant, sim.x)
    per = ctl.periods
    n_ticks = round(duration / per.tick)
    na, ng = case.n_areas, case.gens.n

    comp = initial_component_state(ng)
    if initial_z_c is not None:
        comp = comp._replace(z_c=np.asarray(initial_z_c, float).copy())
    v_up = np.zeros(ng)
    areas = [AreaState(0.0, 0.0) for _ in range(na)]
    agcs = [AgcState(0.0, 0.0) for _ in range(na)]
    v_s = np.zeros(na)
    z_r = np.zeros(na)
    z_s = 0.0
    tr = Trajectory()
    eagc, agc = mode.base == "eagc", mode.base == "agc"

    for k in range(n_ticks + 1):
        x = sim.x
        gm = generator_measurements(sim.plant, x)
        am = area_measurements(sim.plant, x)
        comp, u = component_step(ctl.component, comp, gm.p_e, v_up, local_control=mode.local)
        if k % per.area == 0:
            new_v = np.zeros(ng)
            for a in range(na):
                gi = ctl.area_gens[a]
                areas[a], cmd = area_step(ctl.area[a], areas[a], comp.z_c[gi],
                                          float(am.tie_export[a]), float(v_s[a]),
                                          comp.limited[gi])
                new_v[gi] = cmd
                z_r[a] = areas[a].z_r
            if eagc:
                v_up = new_v
        if k % per.system == 0:
            z_s, cmd_s = system_step(ctl.system, z_r)
            if eagc:
                v_s = cmd_s
        if agc and k % per.agc == 0:
            for a in range(na):
                agcs[a], cmd = agc_step(ctl.agc[a], agcs[a], float(am.tie_export[a]),
                                        float(am.freq[a]), comp.limited[ctl.area_gens[a]])
                v_up[ctl.area_gens[a]] = cmd
        # the ACE metric (natural bias), whatever the controller
        ace = (am.tie_export - ctl.tie_schedule) + ctl.natural_bias * (am.freq - 1.0)
        _record(tr, sim, k * per.tick, gm, am, u, comp.v_applied, comp.z_c, z_r, z_s, ace)
        if k == n_ticks:
            break
        sim.advance(u, per.tick)
        if progress:
            progress((k + 1) * per.tick, duration)
    return SimulationResult(case, control, duration, ctl, tr.arrays(),
                            time.perf_counter() - wall0, dict(sim.stepper.stats), sim.x.copy())


def _record(tr: Trajectory, sim: PlantSimulator, t, gm, am, u, v, z_c, z_r, z_s, ace) -> None:
    tr.t.append(t)
    tr.omega.append(gm.omega)
    tr.p_e.append(gm.p_e)
    tr.p_m.append(gm.p_m)
    tr.u.append(u.copy())
    tr.v_cmd.append(v.copy())
    tr.z_c.append(z_c.copy())
    tr.z_r.append(z_r.copy())
    tr.z_s.append(z_s)
    tr.tie_export.append(am.tie_export)
    tr.area_freq.append(am.freq)
    tr.ace.append(ace.copy())
    # the grid message's values as the plant process computes them (plant_sim.logic): the
    # network's rows of dx/dt at t_k, the loads' and the RES's power from the balance
    net = None if is_phasor(sim.case) else sim.network_derivative(u)
    eb = energy_balance(sim.plant, sim.x, net, gm.p_e)
    tr.load_p.append(eb.loads)
    tr.res_p.append(eb.res)
    tr.energy_residual.append(eb.residual)
    # derivative at t_k with the inputs held from t_k: which governor limit holds
    held = limit_status(sim.plant.gov, sim.plant.lay, sim.x, sim.derivative(u))
    tr.p_m_limit.append(held["p_m_limit"])
    tr.ramp_limit.append(held["ramp_limit"])
