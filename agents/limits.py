"""What a unit can deliver, as every control layer sees it: clipping, re-sharing, and when an
integrator must stop (anti-windup; the bounded-input condition of Lemma 1 and the theorem).

Pure functions. A power command v (pu on S_b) moves a unit's load reference away from its
operating point P_m^ref; the unit can deliver  P_min - P_m^ref <= v <= P_max - P_m^ref,
and its reference moves no faster than its generation-rate constraint.
"""

from __future__ import annotations

import numpy as np

PerGen = np.ndarray | float

UP, FREE, DOWN = 1.0, 0.0, -1.0  # a unit's limit flag: blocked upward, free, blocked downward


def clip(x: PerGen, lo: PerGen, hi: PerGen) -> PerGen:
    """x clipped to [lo, hi] elementwise; floats stay floats (an agent's hot path)."""
    if type(x) is float:
        return min(max(x, lo), hi)
    return np.minimum(np.maximum(x, lo), hi)


def limit_flag(x: PerGen, lo: PerGen, hi: PerGen) -> PerGen:
    """UP where x asked for more than hi, DOWN where less than lo, FREE elsewhere."""
    if type(x) is float:
        return UP if x > hi else (DOWN if x < lo else FREE)
    return np.where(x > hi, UP, np.where(x < lo, DOWN, FREE))


def command_range(p_ref: np.ndarray, p_min: np.ndarray, p_max: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(v_min, v_max) of each unit's power command: its mechanical-power range around the
    operating point P_m^ref, widened to contain the operating point itself (a unit the
    power flow dispatched beyond a limit can hold what it produces, not more)."""
    return np.minimum(p_min - p_ref, 0.0), np.maximum(p_max - p_ref, 0.0)


def water_fill(total: float, weights: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Split ``total`` as v_i = clip(w_i * lam, lo_i, hi_i) with sum(v) = total.

    The LQR's own split (w_i ∝ 1/R_i) while no unit is at a bound; what a unit at its bound
    cannot take goes to the units with headroom, in the same proportions. Beyond the
    combined range every unit sits at its bound. Units with weight 0 (not live) get 0.
    """
    w = np.asarray(weights, float)
    act = w > 0
    out = np.zeros_like(w)
    if not act.any():
        return out
    lo_a, hi_a, w_a = lo[act], hi[act], w[act]
    if total >= hi_a.sum():
        out[act] = hi_a
        return out
    if total <= lo_a.sum():
        out[act] = lo_a
        return out
    # g(lam) = sum clip(w lam, lo, hi) is piecewise linear and nondecreasing; solve g = total
    # on the piece that holds it
    marks = np.concatenate([lo_a / w_a, hi_a / w_a])
    marks = np.unique(marks[np.isfinite(marks)])
    points = np.concatenate([[marks[0] - 1.0] if marks.size else [-1.0], marks,
                             [marks[-1] + 1.0] if marks.size else [1.0]])

    # the first piece [points[i], points[i + 1]] with g(points[i]) <= total <= g(points[i + 1]):
    # i + 1 is the first point where g reaches total (g nondecreasing), found by bisection
    # (g at ~log2(2n) points, not all 2n + 2)
    def g(lam: float) -> float:
        return float(np.clip(w_a * lam, lo_a, hi_a).sum())

    below, above = 0, len(points) - 1  # g(points[0]) = sum(lo) < total < sum(hi) = g(last)
    while above - below > 1:
        mid_i = (below + above) // 2
        if g(float(points[mid_i])) >= total:
            above = mid_i
        else:
            below = mid_i
    a, b = float(points[below]), float(points[above])
    mid = 0.5 * (a + b)
    free = (w_a * mid > lo_a) & (w_a * mid < hi_a)
    slope = float(np.sum(w_a[free]))
    lam = a + (total - g(a)) / slope if slope > 0 else a
    out[act] = np.clip(w_a * lam, lo_a, hi_a)
    return out


def blocked(direction: float, flags: np.ndarray | None, weights: np.ndarray,
            v: np.ndarray | None = None, lo: np.ndarray | None = None,
            hi: np.ndarray | None = None) -> bool:
    """Whether no live unit (weight > 0) can move its output further in ``direction``
    (UP or DOWN): each reports itself limited that way (its generation-rate constraint or
    range acting at the unit: ``flags``), or its command ``v`` sits at its bound."""
    act = np.asarray(weights) > 0
    if not act.any():
        return True
    stuck = np.zeros(act.shape, bool)
    if flags is not None:
        stuck |= np.asarray(flags) == direction
    if v is not None:
        tol = 1e-12
        stuck |= (v >= hi - tol) if direction > 0 else (v <= lo + tol)
    return bool(stuck[act].all())
