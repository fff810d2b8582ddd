"""The discrete law step (companion/ibvs/law.py; docs/derivation.md sections 5-6): along an
ideal closed loop at 50 Hz the filter's estimates follow the true W and F, T follows the
thrust really applied, rho^ and a^ integrate the law's own rates (29), (39); parameter
projection keeps rho^ and a^ in their configured intervals."""

from __future__ import annotations

import numpy as np
import pytest

from companion.frames import E3, euler_to_R_WB, exp_so3
from companion.ibvs.features import image_length_scale
from companion.ibvs.law import LawInput, init_state, step
from companion.ibvs.observer import FilterState
from tests.ibvs_fixtures import PAPER_MARKS_W_M, PAPER_XI0_W_M
from tests.test_ibvs_backstepping import feats, params

DT = 0.02


def _state(rho_dot: float, a_dot: float):
    p = params(k=0.3)
    R = euler_to_R_WB(0.01, -0.02, 0.0)
    s = init_state(LawInput(0.0, feats(PAPER_XI0_W_M, R), R, np.zeros(3)), p, 49.05, 5.0, 0.2)
    return p, R, s.updated(rho_dot=rho_dot, a_dot=a_dot)


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_estimates_stay_inside_their_intervals(sign):
    """Adaptation rates of +-1e6 per second over one 20 ms step would move rho^ and a^
    by 2e4: they stop exactly at the interval's end."""
    p, R, s = _state(sign * 1e6, sign * 1e6)
    out = step(s, LawInput(DT, feats(PAPER_XI0_W_M, R), R, np.zeros(3)), p)
    pr = p.projection
    assert out.state.rho_hat == (pr.rho_max if sign > 0 else pr.rho_min)
    assert out.state.a_hat == (pr.a_max if sign > 0 else pr.a_min)


def test_estimates_inside_are_integrated():
    """a^ is explicit Euler (eq. 39): 0.2 + 0.02 x 0.5 = 0.21 exactly as integrated."""
    p, R, s = _state(0.0, 0.5)
    out = step(s, LawInput(DT, feats(PAPER_XI0_W_M, R), R, np.zeros(3)), p)
    assert out.state.a_hat == pytest.approx(0.2 + DT * 0.5, rel=1e-12)
    assert out.state.rho_hat == pytest.approx(5.0, rel=1e-12)  # frozen rate stays frozen


def test_discrete_step_tracks_the_true_state_along_the_closed_loop():
    """Paper gains, ideal plant (eq. 1, ideal rate loop), the law at 50 Hz from the
    paper's start with exact initial estimates, 12 s. Bounds: |W^ - W| and |F^ - F| below
    8e-3 of their maxima (the discrete filter's 50 Hz requirement,
    tests/test_ibvs_observer.py); the mean of the law's thrust ramp over each tick within
    1e-6 of the thrust sent (the setpoint is the ramp's midpoint); rho^ and a^ move by the
    integral of the law's rho_dot and a_dot (trapezoid vs. rectangle: within 3 %).
    Measured: 2.7e-3, 2.4e-5, 7e-15 N, 0.7 % and 0.005 %."""
    p = params(k=0.3, kappa_rho=0.2, kappa_a=0.05)
    m, G = p.mass_kg, p.gravity_m_s2
    l = image_length_scale(PAPER_MARKS_W_M)
    a = 1.0 / (m * l)
    xi, V, R = PAPER_XI0_W_M.copy(), np.zeros(3), np.eye(3)
    s = init_state(LawInput(0.0, feats(xi, R), R, np.zeros(3)), p, m * G, 1.3 / a, 0.7 * a)
    rho0, a0 = s.rho_hat, s.a_hat
    int_rho = int_a = 0.0
    eW, eF, nW, nF, eT = [], [], [], [], []
    T_sent = T_prev = m * G
    for k in range(600):
        out = step(s, LawInput(k * DT, feats(xi, R), R, np.zeros(3)), p)
        x = out.state.filt
        W = R.T @ V / l
        # the filter models the law's thrust ramp T(t); the vehicle got its mean (below)
        F = a * (-out.state.T_N * E3 + m * G * (R.T @ E3))
        eW.append(np.linalg.norm(x.W1 + a * x.W2 - W))
        eF.append(np.linalg.norm(x.F1 + a * x.F2 - F))
        nW.append(np.linalg.norm(W))
        nF.append(np.linalg.norm(F))
        if k > 0:  # the ramp's mean over the last tick = the thrust sent at its start
            eT.append(abs(0.5 * (T_prev + out.state.T_N) - T_sent))
        assert not out.saturated
        s = out.state
        int_rho += DT * out.terms.rho_dot
        int_a += DT * out.terms.a_dot
        om, T_sent, T_prev = out.setpoint.omega_B_rad_s, out.setpoint.thrust_N, s.T_N
        for _ in range(10):
            h = DT / 10
            acc = G * E3 - T_sent / m * (R @ E3)
            xi, V, R = xi + V * h + 0.5 * acc * h * h, V + acc * h, R @ exp_so3(om * h)
    assert max(eW) < 8e-3 * max(nW) and max(eF) < 8e-3 * max(nF)
    assert max(eT) < 1e-6 * m * G
    assert s.rho_hat - rho0 == pytest.approx(int_rho, rel=0.03) and abs(int_rho) > 1e-3
    assert s.a_hat - a0 == pytest.approx(int_a, rel=0.03) and abs(int_a) > 1e-4


def test_filter_integrates_the_applied_thrust_ramp_turning_with_the_body():
    """Over one step the filter's F2 integrates the input really applied (eq. 5): held
    rates Omega, the thrust ramping T(t) = T + t dT/dt, the body-fixed vector turning with
    the body, then re-expressed in the new body frame. Reference: Simpson quadrature of
    exp(sk(Omega) t) (-Omega2 T(t), Omega1 T(t), -dT/dt) over the step, from F2 = q2 = W2 =
    0 (the A3 q2 feedback then enters at O(dt^4)). Bound 1e-4 of |F2|: the held-input
    mean is O(dt^2 |Omega|^2 / 24) = 4e-6 here; a thrust taken at the ramp's start or end
    would be off by |Omega| dt |dT/dt| dt / 2 ~ 1 %, a fixed (not turning) input by
    |Omega| dt / 2 = 0.6 %."""
    p, R, s = _state(0.0, 0.0)
    om, T0, Tdot = np.array([0.4, -0.5, 0.2]), 49.05, 60.0
    x = s.filt.x.copy()
    x[1::2] = 0.0  # q2, W2, F2
    s = s.updated(filt=FilterState(x), omega_applied_B_rad_s=om, T_N=T0, T_dot_N_s=Tdot)
    R_new = R @ exp_so3(om * DT)
    out = step(s, LawInput(DT, feats(PAPER_XI0_W_M, R_new), R_new, om), p)
    t = np.linspace(0.0, DT, 401)
    T = T0 + t * Tdot
    u_B = np.stack([-om[1] * T, om[0] * T, np.full_like(t, -Tdot)], axis=1)
    u_start = np.einsum("kij,kj->ki", exp_so3(t[:, None] * om), u_B)
    w = np.full(t.size, 2.0)
    w[1::2], w[0], w[-1] = 4.0, 1.0, 1.0
    integral = (w[:, None] * u_start).sum(axis=0) * DT / (3.0 * (t.size - 1))
    expected = (R_new.T @ R) @ integral
    F2 = out.state.filt.F2
    assert np.linalg.norm(F2 - expected) < 1e-4 * np.linalg.norm(expected)
