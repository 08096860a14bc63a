"""System level of E-AGC: the system interaction variable z_s and its LQR (eqs. 9, 13)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.lqr import integrator_lqr_gain


@dataclass(frozen=True)
class SystemParams:
    period: float  # T_s, s
    gain: np.ndarray  # K_s per area, 1/s


def system_params(period: float, q_system: float, r_areas: np.ndarray) -> SystemParams:
    """System LQR (eq. 13): dz_s/dt = sum over areas of v_s,a; R_s = diag(r_areas)."""
    return SystemParams(period, integrator_lqr_gain(q_system, r_areas))


def system_interaction(z_r: np.ndarray) -> float:
    """z_s = sum of the areas' z_r (eq. 9), order-independent."""
    return math.fsum(np.asarray(z_r, float).tolist())


def system_step(prm: SystemParams, z_r: np.ndarray) -> tuple[float, np.ndarray]:
    """z_s and the system command v_s,a = -K_s,a z_s (pu power) for every area."""
    z_s = system_interaction(z_r)
    return z_s, -prm.gain * z_s
