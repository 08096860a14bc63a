"""LQR gains of the paper's area- and system-level problems (eqs. 12-13).

Both layers have the model  dz/dt = B v  with z a scalar interaction variable,
B = 1^(1 x N) (eqs. 8-9) and v the N control inputs (one per generator of the area, or one
per area). With a state weight Q > 0 and diagonal cost weights R, the optimal feedback is
v = -K z with K = R^-1 B^T P and P the stabilising solution of the Riccati equation
0 = A^T P + P A - P B R^-1 B^T P + Q (A = 0). Since B is a row of ones, K_i is
proportional to 1/R_i: the cheaper a unit, the larger its share.
"""

from __future__ import annotations

import numpy as np


def integrator_lqr_gain(q: float, r_weights: np.ndarray) -> np.ndarray:
    """Gains K (shape (N,)) of  min int(q z^2 + v^T R v) dt  s.t.  dz/dt = sum(v).

    The Riccati equation is scalar here, 0 = q - P^2 sum(1/R_i), so P = sqrt(q / sum(1/R_i))
    and K_i = P / R_i: solved in closed form (no scipy in the agent processes; tests check
    it against scipy.linalg.solve_continuous_are). The closed loop is dz/dt = -sum(K) z.
    """
    r_weights = np.asarray(r_weights, float)
    if q <= 0 or np.any(r_weights <= 0):
        raise ValueError(f"LQR weights must be positive (Q={q}, R={r_weights.tolist()})")
    p = np.sqrt(q / np.sum(1.0 / r_weights))
    return p / r_weights


class OverLive:
    """Parameters re-solved over the live members of a layer (a generator of an area, an
    area of the system), cached per live set: ``self(live)`` is ``full`` when every member
    is live, else ``solve(live)`` (computed once per mask). The degraded modes of
    docs/protocol.md; ``solve`` returns full-size values with zeros for the dead members."""

    def __init__(self, full, solve):
        self.full, self.solve = full, solve
        self._cache: dict[bytes, object] = {}

    def __call__(self, live: np.ndarray):
        if live.all():
            return self.full
        key = np.asarray(live, bool).tobytes()
        if key not in self._cache:
            self._cache[key] = self.solve(np.asarray(live, bool))
        return self._cache[key]
