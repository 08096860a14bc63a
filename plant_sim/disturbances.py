"""Exogenous inputs d_ext: load-factor events, RES power profiles and line trips (pure functions).

A disturbance is a function of time only, evaluated at the integrator's stage times.
Steps take effect strictly after their time, so a step that ends at an event time sees
the old value and the next one the new value (the integrator splits steps there).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

from topology.case import Case, Event, ResProfile
from topology.errors import TopologyError


@dataclass(frozen=True)
class Disturbances:
    """Everything that drives the plant from outside, ready to evaluate."""

    n_load: int
    load_events: tuple[Event, ...]
    res_tables: tuple[tuple[np.ndarray, np.ndarray], ...]  # per RES: (t, multiplier), linear
    line_trips: tuple[tuple[float, int], ...]  # (t, line index), sorted
    res_kinks: tuple[float, ...] = ()  # times where a RES profile steps or changes slope
    # per load event: it scales every load, each once (derived)
    load_event_every: tuple[bool, ...] = field(init=False)

    def __post_init__(self) -> None:
        every = tuple(len(ev.targets) == self.n_load
                      and np.array_equal(np.sort(ev.targets), np.arange(self.n_load))
                      for ev in self.load_events)
        object.__setattr__(self, "load_event_every", every)

    def load_scale(self, ts: np.ndarray) -> np.ndarray:
        """Factor on each load's admittance at times ts: shape (n_load, len(ts)).

        The factors of an event at the (few) stage times are Python floats, the same IEEE
        operations as elementwise numpy on them: this runs on every integrator step."""
        ts = np.atleast_1d(ts)
        times = ts.tolist()
        if all(self.load_event_every):  # every event scales every load: one row, broadcast
            row = [1.0] * len(times)
            for ev in self.load_events:
                row = [r * f for r, f in zip(row, self._factors(ev, times), strict=True)]
            out = np.empty((self.n_load, len(times)))
            out[:] = row
            return out
        out = np.ones((self.n_load, len(ts)))
        for ev, every in zip(self.load_events, self.load_event_every, strict=True):
            f = self._factors(ev, times)
            if every:  # the event scales every load: no gather
                out *= f
            else:
                out[ev.targets] *= f
        return out

    @staticmethod
    def _factors(ev: Event, times: list[float]) -> list[float]:
        """A load event's factor at each time (floats: numpy's elementwise operations)."""
        if ev.kind == "load_step":
            return [ev.value if t > ev.t else 1.0 for t in times]
        span = max(ev.t_end - ev.t, 1e-12)  # load_ramp: 1 at t, value at t_end
        return [1.0 + min(max((t - ev.t) / span, 0.0), 1.0) * (ev.value - 1.0) for t in times]

    def res_scale(self, ts: np.ndarray) -> np.ndarray:
        """Multiplier on each RES's operating-point active power: (n_res, len(ts))."""
        ts = np.atleast_1d(ts)
        out = np.ones((len(self.res_tables), len(ts)))
        for k, (tt, mm) in enumerate(self.res_tables):
            out[k] = np.interp(ts, tt, mm)
        return out

    def breakpoints(self) -> np.ndarray:
        """Times where some input is not smooth: the integrator places a step boundary there."""
        pts = [ev.t for ev in self.load_events] + [ev.t_end for ev in self.load_events]
        pts += [t for t, _ in self.line_trips]
        pts += list(self.res_kinks)
        pts = np.unique(np.array(pts, float))
        return pts[pts > 0.0]


def build_disturbances(case: Case) -> Disturbances:
    """Turn the validated scenario of ``case`` into evaluable disturbances."""
    sc = case.scenario
    load_events = tuple(ev for ev in sc.events if ev.kind in ("load_step", "load_ramp"))
    trips = tuple(sorted((ev.t, int(ev.targets[0])) for ev in sc.events if ev.kind == "line_trip"))
    tables: list[tuple[np.ndarray, np.ndarray]] = []
    kinks: list[float] = []
    by_res = {pr.res: pr for pr in sc.res_profiles}
    for k in range(case.res.n):
        pr = by_res.get(k)
        tables.append(_profile_table(case, pr, sc.duration_s) if pr else
                      (np.array([0.0]), np.array([1.0])))
        if pr is not None and pr.kind in ("step", "ramp"):
            kinks += [float(pr.params["t"]), float(pr.params.get("t_end", pr.params["t"]))]
    return Disturbances(case.loads.n, load_events, tuple(tables), trips, tuple(kinks))


def _profile_table(case: Case, pr: ResProfile, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, multiplier) samples of one RES profile, interpolated linearly between them."""
    prm = pr.params
    eps = 1e-9
    if pr.kind == "constant":
        return np.array([0.0]), np.array([1.0])
    if pr.kind == "step":
        t, v = float(prm["t"]), float(prm["value"])
        return np.array([0.0, t, t + eps]), np.array([1.0, 1.0, v])
    if pr.kind == "ramp":
        t0, t1, v = float(prm["t"]), float(prm["t_end"]), float(prm["value"])
        return np.array([0.0, t0, max(t1, t0 + eps)]), np.array([1.0, 1.0, v])
    if pr.kind == "stochastic":
        return stochastic_profile(int(prm["seed"]), float(prm["sigma"]),
                                  float(prm.get("tau_s", 1.0)), float(prm.get("dt_s", 0.05)),
                                  float(prm.get("t", 0.0)), duration)
    if pr.kind == "multiscale":
        return multiscale_profile(int(prm["seed"]), [float(s) for s in prm["sigmas"]],
                                  [float(x) for x in prm["taus_s"]],
                                  float(prm.get("dt_s", 0.05)), float(prm.get("t", 0.0)),
                                  duration)
    # csv: columns t_s, p_mw (absolute power); the multiplier is p / p_operating_point
    p0 = case.res.p[pr.res] * case.s_base_mva
    if p0 <= 0:
        raise TopologyError(f"res '{case.res.ids[pr.res]}': a csv profile needs p_mw > 0")
    try:
        with open(prm["path"], newline="") as fh:
            rows = list(csv.DictReader(fh))
        t = np.array([float(r["t_s"]) for r in rows])
        p = np.array([float(r["p_mw"]) for r in rows])
    except (OSError, KeyError, ValueError) as exc:
        raise TopologyError(f"res profile csv {prm['path']}: needs columns t_s,p_mw ({exc})") from None
    if len(t) < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(p)) or np.any(p < 0):
        raise TopologyError(f"res profile csv {prm['path']}: t_s must increase and p_mw be >= 0")
    return t, p / p0


def stochastic_profile(seed: int, sigma: float, tau_s: float, dt_s: float, t_start: float,
                       duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Seeded Ornstein-Uhlenbeck fluctuation: multiplier 1 + sigma*y, y ~ OU(tau_s), clipped at 0.

    Sampled exactly (AR(1) with rho = exp(-dt/tau)) every dt_s from t_start; stationary
    standard deviation of the multiplier is sigma.
    """
    return multiscale_profile(seed, [sigma], [tau_s], dt_s, t_start, duration)


def multiscale_profile(seed: int, sigmas: list[float], taus_s: list[float], dt_s: float,
                       t_start: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Seeded fluctuation with content at several time scales (seconds to an hour): the
    multiplier 1 + sum_j sigma_j y_j with independent unit OU processes y_j of correlation
    times tau_j (each exact AR(1), started at 0), clipped at 0."""
    rng = np.random.default_rng(seed)
    n = int(np.ceil(max(duration - t_start, 0.0) / dt_s)) + 2
    total = np.zeros(n)
    for sigma, tau_s in zip(sigmas, taus_s, strict=True):
        rho = np.exp(-dt_s / tau_s)
        y = np.zeros(n)
        noise = rng.standard_normal(n) * np.sqrt(1 - rho**2)
        for k in range(1, n):
            y[k] = rho * y[k - 1] + noise[k]
        total += sigma * y
    t = t_start + dt_s * np.arange(n)
    m = np.maximum(1.0 + total, 0.0)
    return np.concatenate([[0.0], t]) if t_start > 0 else t, (
        np.concatenate([[1.0], m]) if t_start > 0 else m)
