"""The plant as a co-simulation unit: advance by one control period with inputs held.

This thin shell owns the state, the disturbances and the integrator; the physics is in
:mod:`plant_sim.model`. The same object runs inside ``eagc simulate`` and inside the plant
process of the distributed runtime.
"""

from __future__ import annotations

import bisect

import numpy as np

from plant_sim.disturbances import Disturbances, build_disturbances
from plant_sim.integrate import Bdf2Stepper, Corotation, RadauStepper
from plant_sim.model import Plant, build_plant, dense_jacobian, jacobian, rhs, with_line_status
from plant_sim.operating_limits import say_moved_limits
from plant_sim.phasor import BranchEliminatedSolver, consistent_network, is_phasor, mass_diagonal
from topology.case import Case


class PlantSimulator:
    """Holds x(t); ``advance(u, period)`` integrates over [t, t + period] with u held (ZOH)."""

    def __init__(self, case: Case, substeps: int | None = None):
        self.case = case
        self.plant, self.x = build_plant(case)
        say_moved_limits(case, self.plant.p_ref)
        self.x0 = self.x.copy()
        self.t = 0.0
        self.dist: Disturbances = build_disturbances(case)
        # integrator steps per period: the phasor network has no fast modes to follow
        steps_key = "phasor_substeps" if is_phasor(case) else "plant_substeps"
        self.substeps = int(substeps or case.control[steps_key])
        self._u = np.zeros(case.gens.n)
        self._pending_trips = list(self.dist.line_trips)
        self._break_list = self.dist.breakpoints().tolist()  # sorted
        mass = mass_diagonal(self.plant)  # phasor network: M singular (plant_sim.phasor)
        # the integrator of this network (plant_integrator or phasor_integrator)
        integrator_key = "phasor_integrator" if is_phasor(case) else "plant_integrator"
        bdf2 = case.control.get(integrator_key, "radau") == "bdf2"
        self.stepper = (Bdf2Stepper if bdf2 else RadauStepper)(
            self._rhs, self._jac, self.plant.n, dense=self.plant.dense, mass=mass,
            sparse_solver=None if mass is None else BranchEliminatedSolver(self.plant.lay),
            # BDF2's one step a period lets the plant turn 10 mrad a step at 0.1 Hz off: its
            # factors are turned (fewer iterations and refreshes); Radau's 4 steps a period
            # already converge in 2 iterations, where the turn bought nothing (ACTIVSg2000
            # plant at parity, 18 against 36 factorisations) and the shipped results stay
            corotation=Corotation(*self.plant.lay.corotating_rows()) if bdf2 else None)
        self._scales_at = b""  # stage times of the disturbance factors held in _scales
        self._scales: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty(0))

    # integrator callbacks: the inputs held over the step are in self._u
    def _rhs(self, t: float, X: np.ndarray, ts: np.ndarray) -> np.ndarray:
        key = ts.tobytes()  # every Newton iteration of a step asks at the same stage times
        if key != self._scales_at:
            self._scales_at = key
            self._scales = self.dist.load_scale(ts), self.dist.res_scale(ts)
        return rhs(self.plant, X, self._u, *self._scales)

    def _jac(self, t: float, x: np.ndarray):
        tm = np.array([t + 1e-12])
        # a small plant's factors are dense: so is its Jacobian (the same numbers)
        jac = dense_jacobian if self.plant.dense else jacobian
        return jac(self.plant, x, self.dist.load_scale(tm)[:, 0], self.dist.res_scale(tm)[:, 0],
                   self._u)

    def ode_functions(self, u: np.ndarray):
        """``f(t, x)`` and ``jac(t, x)`` of the plant with inputs u held, for a general ODE solver
        (scipy's solve_ivp): the same model and disturbances as ``advance``."""
        u = np.asarray(u, float).copy()

        def f(t: float, x: np.ndarray) -> np.ndarray:
            tt = np.array([t])
            return rhs(self.plant, x, u, self.dist.load_scale(tt)[:, 0], self.dist.res_scale(tt)[:, 0])

        def jac(t: float, x: np.ndarray):
            tt = np.array([t])
            return jacobian(self.plant, x, self.dist.load_scale(tt)[:, 0],
                            self.dist.res_scale(tt)[:, 0], u)

        return f, jac

    def load_scale_now(self) -> np.ndarray:
        return self.dist.load_scale(np.array([self.t + 1e-12]))[:, 0]

    def advance(self, u: np.ndarray, period: float) -> np.ndarray:
        """Integrate from t to t + period with governor inputs u held; returns the new x."""
        self._u = np.asarray(u, float).copy()
        t_end = self.t + period
        h = period / self.substeps
        # the step ends (floats: t + h i, the last exactly t_end), and the input breakpoints
        # strictly inside the period, where a step must end too
        grid = [self.t + h * i for i in range(1, self.substeps)] + [t_end]
        lo = bisect.bisect_right(self._break_list, self.t + 1e-12)
        hi = bisect.bisect_left(self._break_list, t_end - 1e-12)
        inside = self._break_list[lo:hi]
        if inside:
            grid = sorted(set(grid) | set(inside))
            self.stepper.invalidate()
        for t_next in grid:
            self._apply_trips(self.t)
            hk = t_next - self.t
            if hk <= 1e-12:
                continue
            self.x = self.stepper.step(self.t, self.x, hk)
            self.t = float(t_next)
            if inside and any(abs(self.t - b) < 1e-12 for b in inside):
                self.stepper.invalidate()
        self.t = t_end
        self._apply_trips(self.t)
        return self.x

    def _apply_trips(self, t: float) -> None:
        while self._pending_trips and self._pending_trips[0][0] <= t + 1e-12:
            _, line = self._pending_trips.pop(0)
            on = self.plant.line_on.copy()
            on[line] = False
            self.plant = with_line_status(self.plant, on)
            lay = self.plant.lay
            self.x[lay.il_d.start + line] = 0.0
            self.x[lay.il_q.start + line] = 0.0
            if self.stepper.mass is not None:  # phasor: the network re-solved at once
                tm = np.array([t + 1e-12])
                self.x = consistent_network(self.plant, self.x, self._u,
                                            self.dist.load_scale(tm)[:, 0],
                                            self.dist.res_scale(tm)[:, 0])
            self.stepper.invalidate()

    def network_derivative(self, u: np.ndarray) -> np.ndarray:
        """dx/dt at the current state for the energy balance, whose stored-energy rate reads
        only the network's rows (i_G, line currents, bus voltages): functions of x alone, not
        of u, the load factors or the RES profile, so the last step's end slope
        (RadauStepper.end_derivative, to the Newton tolerance) is theirs at t and costs no
        rhs evaluation. Other rows may be one side of a step in u or a load factor. Without a
        step to read (the start, after a line trip) it is ``derivative(u)``."""
        dx = self.stepper.end_derivative()
        return self.derivative(u) if dx is None else dx

    def derivative(self, u: np.ndarray) -> np.ndarray:
        """dx/dt at the current state with governor inputs u (for energy accounting)."""
        tm = np.array([self.t + 1e-12])
        return rhs(self.plant, self.x, np.asarray(u, float), self.dist.load_scale(tm)[:, 0],
                   self.dist.res_scale(tm)[:, 0])


__all__ = ["Plant", "PlantSimulator"]
