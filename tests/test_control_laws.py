"""The pure control laws of each layer."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.area import (
    AgcParams,
    AgcState,
    AreaState,
    agc_step,
    area_control_error,
    area_interaction,
    area_params,
    area_step,
)
from agents.component import (
    ComponentParams,
    ComponentState,
    component_step,
    initial_component_state,
)
from agents.lqr import integrator_lqr_gain
from coordinator.system import system_params, system_step

weights = st.lists(st.floats(0.05, 20.0), min_size=1, max_size=6)


@given(q=st.floats(1e-3, 1e3), r=weights)
def test_lqr_gain_solves_the_riccati_equation(q, r):
    """The closed form equals scipy's continuous ARE solution K = R^-1 B^T P (A = 0, B = 1^T)."""
    from scipy.linalg import solve_continuous_are

    r = np.array(r)
    k = integrator_lqr_gain(q, r)
    P = solve_continuous_are(np.zeros((1, 1)), np.ones((1, len(r))), np.array([[q]]),
                             np.diag(r))
    assert np.allclose(k, (np.diag(1.0 / r) @ np.ones((len(r), 1)) @ P).ravel(), rtol=1e-6)
    p = np.sqrt(q / np.sum(1 / r))
    # the Riccati equation holds and the closed loop dz/dt = -sum(K) z is stable
    assert np.isclose(p * p * np.sum(1 / r), q, rtol=1e-6)
    assert np.sum(k) > 0


def test_lqr_cheaper_unit_takes_more():
    k = integrator_lqr_gain(1.0, np.array([1.0, 0.5, 1.0]))
    assert k[1] == pytest.approx(2 * k[0])


def test_lqr_rejects_non_positive_weights():
    with pytest.raises(ValueError, match="positive"):
        integrator_lqr_gain(1.0, np.array([1.0, 0.0]))


def _comp(n=2, **kw):
    base = dict(p_ref=np.full(n, 0.2), K_t=np.full(n, 0.14), r=np.full(n, 0.05), period=0.02,
                washout=2.0, gain=1.0, u_max=0.1)
    base.update(kw)
    return ComponentParams(**base)


def test_component_law_has_no_dc_gain():
    """A constant P_e offset: the washout makes u_c decay to zero, z_c keeps the imbalance."""
    prm = _comp()
    st_ = initial_component_state(2)
    p_e = prm.p_ref + np.array([0.01, -0.02])
    u0 = None
    for k in range(3000):  # 60 s
        st_, u = component_step(prm, st_, p_e, np.zeros(2))
        if k == 0:
            u0 = u.copy()
    # first sample: the paper's law (r/K_t)(P_e - P_ref) exactly
    assert np.allclose(u0, prm.r / prm.K_t * (p_e - prm.p_ref))
    assert np.all(np.abs(u) < 1e-6 * np.abs(u0))
    # eq. (5): dz_c/dt = P_ref + v_applied - P_e; v_applied -> 0, so z_c ~ -(dP_e) t
    assert st_.z_c == pytest.approx(-(p_e - prm.p_ref) * 60.0 * (1 - 0.034), rel=0.05)


def test_component_saturation_and_commanded_power():
    prm = _comp(u_max=0.01)
    st_, u = component_step(prm, initial_component_state(2), prm.p_ref, np.array([1.0, -1.0]))
    assert np.allclose(u, [0.01, -0.01])
    # what z_c will integrate is the applied (saturated) command, not the requested one
    assert np.allclose(st_.v_applied, prm.K_t / prm.r * u)


def test_component_without_local_control_passes_command():
    prm = _comp()
    p_e = prm.p_ref + 0.05
    _, u = component_step(prm, initial_component_state(2), p_e, np.array([0.001, 0.002]),
                          local_control=False)
    assert np.allclose(u, prm.r / prm.K_t * np.array([0.001, 0.002]))


@given(st.lists(st.floats(-10, 10), min_size=1, max_size=8), st.randoms())
def test_area_interaction_independent_of_arrival_order(zc, rnd):
    shuffled = list(zc)
    rnd.shuffle(shuffled)
    assert area_interaction(np.array(zc), 0.3) == area_interaction(np.array(shuffled), 0.3)


def test_area_step_splits_by_cost_and_shares_system_command():
    prm = area_params(0.1, tie_schedule=0.08, q_area=1.0, r_weights=np.array([1.0, 0.5]))
    st_, v = area_step(prm, AreaState(0.0, 0.0), np.array([0.1, 0.2]), tie_export=0.09, v_s=0.03)
    assert st_.tie_integral == pytest.approx(0.1 * 0.01)
    assert st_.z_r == pytest.approx(0.3 + 0.001)
    assert np.allclose(prm.share, [1 / 3, 2 / 3])
    assert np.allclose(v, -prm.gain * st_.z_r + prm.share * 0.03)
    assert v[1] < v[0]  # the cheaper unit (R = 0.5) moves more


def test_system_step():
    prm = system_params(1.0, 0.01, np.array([1.0, 2.0]))
    z_s, v_s = system_step(prm, np.array([0.2, -0.05]))
    assert z_s == pytest.approx(0.15)
    assert np.allclose(v_s, -prm.gain * 0.15) and abs(v_s[0]) > abs(v_s[1])


def test_ace_sign_convention():
    # importing more than scheduled and running slow: both terms negative
    assert area_control_error(0.05, 0.08, 0.999, 16.0) == pytest.approx(-0.03 - 0.016)


def test_agc_pi_limit_and_anti_windup():
    prm = AgcParams(period=2.0, tie_schedule=0.0, bias=10.0, kp=0.0, ki=0.5, limit=0.05,
                    participation=np.array([0.25, 0.75]))
    st_ = AgcState(0.0, 0.0)
    outs = []
    for _ in range(20):  # a large persistent ACE saturates the output
        st_, v = agc_step(prm, st_, tie_export=-0.1, freq=1.0)
        outs.append(v.sum())
    assert np.isclose(max(outs), 0.05) and np.allclose(v, [0.0125, 0.0375])
    held = st_.integral
    assert abs(prm.ki * held) <= 0.05 + 1e-12  # integrator did not wind up past the limit
    st_, v = agc_step(prm, st_, tie_export=0.1, freq=1.0)  # reverse: leaves the limit at once
    assert v.sum() < 0.05


@given(st.lists(st.tuples(st.floats(-0.5, 0.5), st.floats(-0.2, 0.2)), min_size=1, max_size=40),
       st.booleans())
def test_component_law_on_one_units_floats_equals_its_array_entry(steps, local):
    """A generator agent runs the law on its own unit's floats, ``eagc simulate`` on arrays
    over all units: the same numbers, bit for bit, saturated or not (u_max = 0.1 is hit)."""
    prm = _comp(n=3, p_ref=np.array([0.2, 0.5, 0.8]), K_t=np.array([0.14, 0.2, 0.1]),
                r=np.array([0.05, 0.04, 0.06]))
    arrays = initial_component_state(3)
    own = [(ComponentParams(float(prm.p_ref[i]), float(prm.K_t[i]), float(prm.r[i]),
                            prm.period, prm.washout, prm.gain, prm.u_max),
            ComponentState(0.0, 0.0, 0.0)) for i in range(3)]
    for dp, v_up in steps:
        p_e = prm.p_ref + dp * np.array([1.0, -0.5, 2.0])
        arrays, u = component_step(prm, arrays, p_e, np.full(3, v_up), local_control=local)
        for i, (p, s) in enumerate(own):
            s, u_i = component_step(p, s, float(p_e[i]), v_up, local_control=local)
            own[i] = (p, s)
            assert type(u_i) is float
            assert u_i == u[i]
            assert (s.z_c, s.p_e_lowpass, s.v_applied) == (
                arrays.z_c[i], arrays.p_e_lowpass[i], arrays.v_applied[i])
