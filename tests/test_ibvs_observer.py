"""Partial observer (paper sec. 2; ERRATA sec. 2): gains (11) make (16) collapse to (17),
conditions (12), exponential decay of the estimation errors, and the accuracy of the
discrete propagation from 20 Hz to 500 Hz and with jitter."""

from __future__ import annotations

import numpy as np
import pytest

from companion.frames import E3, euler_to_R_WB, exp_so3
from companion.ibvs.backstepping import u_from_rates_thrust
from companion.ibvs.features import bearings_from_points, compute_features, image_length_scale
from companion.ibvs.observer import (
    FilterState,
    ObserverGains,
    check_conditions_12,
    filter_derivative,
    gain_coefficients,
    gain_matrices,
    held_body_input,
    propagate_filter,
)
from tests.ibvs_fixtures import PAPER_ETA_W, PAPER_MARKS_W_M, PAPER_XI0_W_M

G, M = 9.81, 5.0


def lyapunov_P(g: ObserverGains) -> np.ndarray:
    """L0 = 1/2 e^T P e, e = (q~, W~, F~) (ERRATA eq. 15)."""
    eye = np.eye(3)
    return np.block([
        [eye, g.gamma1 / 2 * eye, 0 * eye],
        [g.gamma1 / 2 * eye, 2 * eye, -g.gamma2 / 2 * eye],
        [0 * eye, -g.gamma2 / 2 * eye, eye],
    ])


def random_spd(rng, lo=0.3, hi=2.0):
    Uq, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Uq @ np.diag(rng.uniform(lo, hi, 3)) @ Uq.T


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("gains", [(1.0, 1.0, 1.0, 0.015), (2.0, 1.5, 0.5, 0.05),
                                   (0.5, 0.3, 1.9, 0.01), (1.0, 1.0, 1.0, 0.15)])
def test_gains_11_make_16_equal_17(gains, seed):
    """With the corrected (11), e^T P E e equals (17) for every error e: the symmetric
    part of P E (E the error dynamics (14)) equals the matrix of (17) to rounding."""
    k, g1, g2, lam = gains
    g = ObserverGains(k=k, gamma1=g1, gamma2=g2, lam=lam)
    Q = random_spd(np.random.default_rng(seed))
    A1, A2, A3 = gain_matrices(gain_coefficients(g), Q)
    eye, Z = np.eye(3), np.zeros((3, 3))
    E = np.block([[A1, -Q, Z], [A2, Z, lam * eye], [A3 / lam, Z, Z]])  # (14)
    PE = lyapunov_P(g) @ E
    sym = 0.5 * (PE + PE.T)
    target = np.block([  # (17): -k|q~|^2 - g1/2 W~QW~ + 2 lam W~.F~ - g2 lam/2 |F~|^2
        [-k * eye, Z, Z],
        [Z, -g1 / 2 * Q, lam * eye],
        [Z, lam * eye, -g2 * lam / 2 * eye],
    ])
    np.testing.assert_allclose(sym, target, atol=1e-13)


def test_printed_11_does_not_collapse():
    """The printed (11) (k instead of 2k, '+ gamma2^2' in D) leaves cross terms: the
    ERRATA correction is necessary, not cosmetic."""
    k, g1, g2, lam = 1.0, 1.0, 1.0, 0.015
    Q = np.diag([0.4, 1.26, 1.26])
    D = 2 * (8 - g1**2 + g2**2)
    eye = np.eye(3)
    A1 = ((k * (g2**2 - 8) + lam * g2 * g1**2) * eye - 4 * g1 * Q) / D
    A2 = ((2 * k * g1 - 2 * lam * g1 * g2) * eye + 8 * Q) / D
    A3 = lam * ((lam * g1**3 + k * g1 * g2 - 8 * lam * g1) * eye + 4 * g2 * Q) / D
    Z = np.zeros((3, 3))
    E = np.block([[A1, -Q, Z], [A2, Z, lam * eye], [A3 / lam, Z, Z]])
    PE = lyapunov_P(ObserverGains(k, g1, g2, lam)) @ E
    sym = 0.5 * (PE + PE.T)
    assert np.abs(sym[0:3, 3:6]).max() > 1e-2  # q~/W~ cross term does not vanish


def test_L0_positive_definite_iff_gamma_condition():
    for g1, g2, pd in [(1.0, 1.0, True), (1.9, 1.9, True), (2.0, 2.0, False), (2.5, 1.6, False)]:
        eig = np.linalg.eigvalsh(lyapunov_P(ObserverGains(1, g1, g2, 0.01)))
        assert (eig[0] > 1e-12) == pd == (g1**2 + g2**2 < 8)


def test_conditions_12():
    assert check_conditions_12(ObserverGains(1.0, 1.0, 1.0, 0.015), sigma=0.3) == []
    bad = check_conditions_12(ObserverGains(1.0, 1.0, 1.0, 0.15), sigma=0.3)
    assert any("sigma/4" in b for b in bad) and any("16 lambda" in b for b in bad)
    assert any("gamma1" in b for b in check_conditions_12(ObserverGains(1, 2.0, 1, 0.01), 0.3))
    assert any("gamma2" in b for b in check_conditions_12(ObserverGains(1, 1, 0.0, 0.01), 0.3))
    # lambda < sigma/4 holds but 16 lambda < g1 g2 sigma fails
    only = check_conditions_12(ObserverGains(1.0, 0.5, 0.5, 0.02), sigma=0.3)
    assert len(only) == 1 and "16 lambda" in only[0]


def _excited_run(g: ObserverGains, dt_ctrl: float, t_end: float, jitter: float = 0.0,
                 seed: int = 0, init_err: float = 0.0):
    """Open-loop excited flight of the ideal plant, with the filter propagated at the
    given rate. Roll, pitch and thrust are cosines (roll phi0 cos w1 t, ...), so that
    accelerations, velocities and positions stay bounded: the vehicle oscillates by about
    +-1 m around its start. Returns times and L0 of the true errors."""
    rng = np.random.default_rng(seed)
    c = gain_coefficients(g)
    l = image_length_scale(PAPER_MARKS_W_M)
    a = 1 / (M * l)
    phi0, th0, w1, w2, eps, wT = 0.04, 0.03, 0.9, 0.7, 0.03, 0.5
    xi, V = PAPER_XI0_W_M + np.array([1.0, 1.0, 0.8]), np.zeros(3)
    R = euler_to_R_WB(phi0, th0, 0.0)

    def feats(xi, R):
        return compute_features(bearings_from_points(PAPER_MARKS_W_M, xi, R), R.T @ PAPER_ETA_W)

    def cmd(t):
        om = np.array([-phi0 * w1 * np.sin(w1 * t), -th0 * w2 * np.sin(w2 * t),
                       0.01 * np.sin(0.3 * t)])
        T = M * G * (1 + eps * np.cos(wT * t))
        Tdot = -M * G * eps * wT * np.sin(wT * t)
        return om, T, Tdot

    f = feats(xi, R)
    x = np.zeros((6, 3))
    x[0] = f.q + init_err * np.array([0.05, -0.03, 0.02])
    x[3] = M * (R.T @ V) + init_err * np.array([0.2, 0.1, -0.1])
    x[5] = -cmd(0.0)[1] * E3 + M * G * (R.T @ E3) + init_err * np.array([1.0, -0.5, 2.0])
    filt = FilterState(x)
    P = lyapunov_P(g)
    t, ts, L0s, errs = 0.0, [], [], []
    while t < t_end:
        h_ctrl = dt_ctrl * (1 + jitter * rng.uniform(-1, 1))
        om, T, Tdot = cmd(t)  # held over the interval, thrust ramps at Tdot (ZOH)
        u = u_from_rates_thrust(om, T + 0.5 * h_ctrl * Tdot, Tdot)
        u = held_body_input(u, om, h_ctrl)
        f = feats(xi, R)
        W, F = a * M * (R.T @ V), a * (-T * E3 + M * G * (R.T @ E3))
        qt = f.q - (filt.q1 + a * filt.q2)
        Wt = W - (filt.W1 + a * filt.W2)
        Ft = (F - (filt.F1 + a * filt.F2)) / g.lam
        e = np.concatenate([qt, Wt, Ft])
        ts.append(t)
        L0s.append(0.5 * e @ P @ e)
        F_err = np.linalg.norm(F - (filt.F1 + a * filt.F2))
        errs.append((np.linalg.norm(Wt), np.linalg.norm(W), F_err, np.linalg.norm(F)))
        A = gain_matrices(c, f.Q)
        # plant over the control interval (fine steps, exact thrust ramp and rates)
        R_prev = R
        n = max(1, round(h_ctrl / 1e-3))
        hp = h_ctrl / n
        filt_new = propagate_filter(filt, f.q, f.Q, A, u, h_ctrl)
        for i in range(n):
            T_i = T + (i + 0.5) * hp * Tdot
            acc = G * E3 - T_i / M * (R @ E3)
            xi, V, R = xi + V * hp + 0.5 * acc * hp * hp, V + acc * hp, R @ exp_so3(om * hp)
        filt = filt_new.rotated(R.T @ R_prev)
        t += h_ctrl
    _excited_run.errs = np.array(errs)
    return np.array(ts), np.array(L0s)


def test_observer_errors_decay_exponentially():
    """Inside (12) (sigma = 0.3): L0 of the true errors decays exponentially along an
    open-loop excited trajectory. Gains chosen for a short test: gamma = 1.9,
    lambda = 0.06 (< g1 g2 sigma / 16 = 0.068). L0 must fall by e^-4 in 60 s and
    decrease between any two samples 5 s apart over the first 40 s (after that it
    reaches the 100 Hz discretisation floor, ~2e-3 of its start)."""
    g = ObserverGains(k=1.0, gamma1=1.9, gamma2=1.9, lam=0.06)
    assert check_conditions_12(g, 0.3) == []
    t, L0 = _excited_run(g, 0.01, 60.0, init_err=1.0)
    assert L0[-1] < np.exp(-4.0) * L0[0]
    assert np.all(np.diff(L0[t < 40.0][::500]) < 0.0)
    # exponential: log L0 is close to a line of clearly negative slope over 0-40 s
    sel = t < 40.0
    slope = np.polyfit(t[sel], np.log(L0[sel]), 1)[0]
    assert slope < -0.1


@pytest.mark.parametrize("rate_hz,jitter,rel_tol", [(20, 0.0, 2e-2), (50, 0.0, 8e-3),
                                                    (200, 0.0, 2.5e-3), (500, 0.0, 1.2e-3),
                                                    (30, 0.5, 2e-2)])
def test_discrete_filter_accurate_across_rates(rate_hz, jitter, rel_tol):
    """Starting from exact estimates, the discrete filter (ZOH of q, Q and of the applied
    input, frame change from the attitude) keeps |W^ - W| and |F^ - F| below rel_tol of
    max |W|, max |F| over 10 s, at 20 to 500 Hz and with +-50 % jitter of dt. The error
    is first order in dt (the measured q and Q are sampled and held; Q's change over a
    step times the large W2 dominates), so the tolerance scales with 1/rate; measured:
    1.4 % at 20 Hz, 0.59 % at 50 Hz, 0.17 % at 200 Hz, 0.09 % at 500 Hz (W, the larger
    of the two); the tolerances leave a factor ~1.3-1.5."""
    g = ObserverGains(k=1.0, gamma1=1.0, gamma2=1.0, lam=0.15)
    _excited_run(g, 1.0 / rate_hz, 10.0, jitter=jitter, seed=rate_hz)
    e = _excited_run.errs
    assert e[:, 0].max() < rel_tol * e[:, 1].max()
    assert e[:, 2].max() < rel_tol * e[:, 3].max()


def test_discrete_filter_error_is_first_order_in_dt():
    """The error ratio between 20 Hz and 500 Hz is ~25 (= 500/20): first order, no
    instability or drift at either end."""
    g = ObserverGains(k=1.0, gamma1=1.0, gamma2=1.0, lam=0.15)
    _excited_run(g, 1 / 20, 10.0)
    e20 = _excited_run.errs[:, 2].max()
    _excited_run(g, 1 / 500, 10.0)
    e500 = _excited_run.errs[:, 2].max()
    assert 15.0 < e20 / e500 < 40.0


def test_filter_derivative_matches_propagation_for_small_dt():
    """propagate_filter is the non-rotational part of (10a-f): for dt -> 0 it matches
    the explicit derivative with Omega = 0 to O(dt^2)."""
    rng = np.random.default_rng(5)
    g = ObserverGains(1.0, 1.0, 1.0, 0.015)
    Q = random_spd(rng)
    A = gain_matrices(gain_coefficients(g), Q)
    st = FilterState(rng.normal(size=(6, 3)))
    q, u = rng.normal(size=3), rng.normal(size=3)
    dt = 1e-6
    fd = (propagate_filter(st, q, Q, A, u, dt).x - st.x) / dt
    exact = filter_derivative(st, q, Q, A, u, np.zeros(3)).x
    np.testing.assert_allclose(fd, exact, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_one_step_propagation_is_fourth_order(seed):
    """One call over a step with ``|M| h`` at its 0.25 sub-step limit matches the exact
    flow (the same call split into 64 steps, whose Taylor error is ~64^4 times smaller)
    to 1e-6 of the state's change: Taylor-4 of expm and of its integral leave terms of
    order 0.25^5/120 = 8e-6 (measured 0.5e-7..4.6e-7 here). A second-order input
    integral (Gamma) would leave ~0.25^2/6 = 1e-2 of the input's contribution."""
    rng = np.random.default_rng(10 + seed)
    g = ObserverGains(design="pole_placement", bandwidth_rad_s=1.0, k=0, gamma1=0,
                      gamma2=0, lam=0)
    Q = random_spd(rng, 0.4, 1.3)
    A = gain_matrices(gain_coefficients(g), Q)
    st = FilterState(rng.normal(size=(6, 3)))
    q, u = rng.normal(size=3), 10.0 * rng.normal(size=3)
    M_norm = max(np.abs(np.block([[A[0], -Q, 0 * Q], [A[1], 0 * Q, np.eye(3)],
                                  [A[2], 0 * Q, 0 * Q]])).sum(axis=1))
    dt = 0.25 / M_norm  # exactly one sub-step
    one = propagate_filter(st, q, Q, A, u, dt).x
    ref = st
    for _ in range(64):
        ref = propagate_filter(ref, q, Q, A, u, dt / 64)
    change = np.linalg.norm(ref.x - st.x)
    assert np.linalg.norm(one - ref.x) < 1e-6 * change


def test_held_body_input_is_the_mean_of_the_turning_input():
    """A body-fixed input held over a step turns with the body: in the step's start
    frame it is exp(sk(Omega) s) u. held_body_input must equal its mean over the step
    to O(dt^2 |Omega|^2) (the bound (1/6 - 1/8) dt^2 |Omega|^2 = 1.0e-4 here, with a
    factor 2); holding u fixed is off by ~|Omega| dt / 2 = 2.5e-2."""
    om = np.array([0.8, -0.5, 0.3])
    u = np.array([1.5, -0.7, 20.0])
    dt = 0.05
    s = np.linspace(0.0, dt, 2001)
    turning = np.einsum("kij,j->ki", exp_so3(s[:, None] * om), u)
    w = np.full(s.size, 2.0)
    w[1::2], w[0], w[-1] = 4.0, 1.0, 1.0  # Simpson
    mean = (w[:, None] * turning).sum(axis=0) / w.sum()
    bound = (1 / 6 - 1 / 8) * dt**2 * (om @ om) * np.linalg.norm(u)
    assert np.linalg.norm(held_body_input(u, om, dt) - mean) < 2.0 * bound
    assert np.linalg.norm(u - mean) > 50.0 * bound  # the test can tell the two apart
