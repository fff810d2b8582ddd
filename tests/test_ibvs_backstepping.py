"""Adaptive backstepping (paper sec. 3, appendix; ERRATA sec. 3): the identities (32) and
(37) checked by finite differences at states taken along a simulated closed-loop
trajectory, the storage-function cancellations, and the input mapping (5)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.frames import E3, exp_so3, sk
from companion.ibvs.backstepping import (
    ControlGains,
    law_terms,
    rates_thrust_from_u,
    u_from_rates_thrust,
)
from companion.ibvs.features import bearings_from_points, compute_features, image_length_scale
from companion.ibvs.law import (
    LawInput,
    LawParams,
    Limits,
    Projection,
    b_star_from_pose,
    init_state,
    step,
)
from companion.ibvs.observer import FilterState, ObserverGains, filter_derivative, gain_matrices
from tests.ibvs_fixtures import (
    PAPER_ETA_W,
    PAPER_MARKS_W_M,
    PAPER_MASS_KG,
    PAPER_XI0_W_M,
    PAPER_XI_STAR_W_M,
    central_diff,
)

G = 9.81
# 4th-order central differences, h = 1e-3 (truncation ~1e-12, rounding ~1e-13): the
# issue's 1e-6 relative is met with decades of margin.
FD_REL = 1e-6
H = 1e-3


def params(k=0.1, kappa_rho=0.01, kappa_a=0.01, kappa0=0.1, lam=0.015, design="paper",
           bw=0.0) -> LawParams:
    m = PAPER_MASS_KG
    return LawParams(
        observer=ObserverGains(k=1.0, gamma1=1.0, gamma2=1.0, lam=lam, design=design,
                               bandwidth_rad_s=bw),
        control=ControlGains(k1=k, k2=k, k3=k, kappa_rho=kappa_rho, kappa_a=kappa_a,
                             kappa0=kappa0),
        limits=Limits(rate_max_rad_s=5.0, yaw_rate_max_rad_s=1.0, thrust_min_N=0.1 * m * G,
                      thrust_max_N=3 * m * G, thrust_rate_max_N_s=1e3),
        projection=Projection(rho_min=1e-3, rho_max=1e3, a_min=1e-4, a_max=1e2),
        mass_kg=m, gravity_m_s2=G,
        b_star_W=b_star_from_pose(PAPER_MARKS_W_M, PAPER_ETA_W, PAPER_XI_STAR_W_M),
        eta_W=PAPER_ETA_W,
    )


def feats(xi, R):
    return compute_features(bearings_from_points(PAPER_MARKS_W_M, xi, R), R.T @ PAPER_ETA_W)


def closed_loop_snapshots(p: LawParams, n_snap=6, t_end=12.0, rho_err=1.3, a_err=0.7):
    """Ideal plant (eq. 1a-1c, ideal rate loop) with the law at 100 Hz; returns the
    full state at a few instants, with deliberately wrong rho^, a^."""
    m = p.mass_kg
    l = image_length_scale(PAPER_MARKS_W_M)
    a = 1 / (m * l)
    xi, V, R = PAPER_XI0_W_M.copy(), np.zeros(3), np.eye(3)
    s = init_state(LawInput(0.0, feats(xi, R), R, np.zeros(3)), p, m * G,
                   rho_err / a, a_err * a)
    dt, sub = 0.01, 10
    snaps = []
    t = 0.0
    every = int(t_end / dt / n_snap)
    for k in range(int(t_end / dt)):
        out = step(s, LawInput(t, feats(xi, R), R, np.zeros(3)), p)
        s = out.state
        om, T = out.setpoint.omega_B_rad_s, out.setpoint.thrust_N
        if k % every == every // 2:
            snaps.append((xi.copy(), V.copy(), R.copy(), s, om.copy(), T))
        h = dt / sub
        for _ in range(sub):
            acc = G * E3 - T / m * (R @ E3)
            xi, V, R = xi + V * h + 0.5 * acc * h * h, V + acc * h, R @ exp_so3(om * h)
            t += h
    return snaps, l


def _terms_at(p, xi, R, filt, rho, a_hat):
    f = feats(xi, R)
    A = gain_matrices(p.coeffs, f.Q)
    return law_terms(f, filt, R.T @ p.b_star_W, rho, a_hat, A, p.coeffs, p.control), f, A


@pytest.mark.parametrize("gains", [dict(k=0.1), dict(k=0.5, lam=0.15), dict(k=0.3, kappa_rho=0.2),
                                   dict(k=0.5, design="pole_placement", bw=1.0)])
def test_identities_32_and_37_along_closed_loop(gains):
    p = params(**gains)
    snaps, l = closed_loop_snapshots(p)
    assert len(snaps) >= 5
    for xi, V_W, R, s, om, T in snaps:
        filt = s.filt
        terms, f, A = _terms_at(p, xi, R, filt, s.rho_hat, s.a_hat)
        u = u_from_rates_thrust(om, T, 0.37)  # any input: the identities hold for all u
        dfilt = filter_derivative(filt, f.q, f.Q, A, u, om)

        def along(sig, xi=xi, R=R, V_W=V_W, filt=filt, dfilt=dfilt, s=s, terms=terms, om=om):
            fs = FilterState(filt.x + sig * dfilt.x)
            t_, _, _ = _terms_at(p, xi + sig * V_W, R @ exp_so3(sig * om), fs,
                                 s.rho_hat + sig * terms.rho_dot, s.a_hat)
            return np.concatenate([t_.delta2, t_.delta3])

        fd = central_diff(along, H)
        W = R.T @ V_W / l
        d2_model = -sk(om) @ terms.delta2 + terms.Delta2 + filt.F2  # (32)
        d3_model = -sk(om) @ terms.delta3 + terms.Delta3 + terms.M3 @ W + u  # (37)
        assert np.linalg.norm(fd[:3] - d2_model) <= FD_REL * np.linalg.norm(d2_model)
        assert np.linalg.norm(fd[3:] - d3_model) <= FD_REL * np.linalg.norm(d3_model)


@pytest.mark.parametrize("design,bw", [("paper", 0.0), ("pole_placement", 1.5)])
def test_M3_is_the_W_jacobian_of_delta3_rate(design, bw):
    """Varying only the velocity changes dd3/dt by exactly M3 dW (M3 = -DW)."""
    p = params(k=0.5, lam=0.15, design=design, bw=bw)
    snaps, l = closed_loop_snapshots(p, n_snap=2)
    xi, V_W, R, s, _om, _ = snaps[-1]
    terms, f, A = _terms_at(p, xi, R, s.filt, s.rho_hat, s.a_hat)
    dfilt = filter_derivative(s.filt, f.q, f.Q, A, np.zeros(3), np.zeros(3))

    def rate(V):
        def along(sig):
            fs = FilterState(s.filt.x + sig * dfilt.x)
            return _terms_at(p, xi + sig * V, R, fs, s.rho_hat + sig * terms.rho_dot,
                             s.a_hat)[0].delta3
        return central_diff(along, H)

    dV = np.array([0.3, -0.2, 0.1])
    diff = rate(V_W + dV) - rate(V_W)
    expected = terms.M3 @ (R.T @ dV / l)
    assert np.linalg.norm(diff - expected) <= 1e-6 * np.linalg.norm(expected)


@pytest.mark.parametrize("gains", [dict(k=0.3, kappa_rho=0.2, kappa_a=0.05, kappa0=0.3),
                                   dict(k=0.5, design="pole_placement", bw=1.0)])
def test_storage_function_rate_from_the_products_outputs(gains):
    """Theorem 2's cross terms cancel for the law as implemented: along the closed loop
    driven by the product's own u (38), rho_dot (29) and a_dot (39), the rate of
    S = S1 + S2 + S3 (ERRATA: S1 = |d1|^2/2 + a rho~^2/(2 kappa_rho), S2 = a |d2|^2/2,
    S3 = a (|d3|^2 + a~^2/kappa_a)/2), by finite differences of the product's
    delta1..3, equals -k1 d1'Q d1 - a k2 |d2|^2 - a k3 |d3|^2 - a kappa0 |M3'd3|^2
    plus the observer-error terms -d1'Q W~ + k1 d1'Q q~ + a d3'M3 W~ (true a, W)."""
    p = params(**gains)
    g = p.control
    snaps, l = closed_loop_snapshots(p)
    a = 1.0 / (p.mass_kg * l)
    for xi, V_W, R, s, om, _T in snaps:
        terms, f, A = _terms_at(p, xi, R, s.filt, s.rho_hat, s.a_hat)
        dfilt = filter_derivative(s.filt, f.q, f.Q, A, terms.u, om)

        def S(sig, xi=xi, R=R, V_W=V_W, s=s, terms=terms, dfilt=dfilt, om=om):
            rho_h = s.rho_hat + sig * terms.rho_dot
            a_h = s.a_hat + sig * terms.a_dot
            t_, _, _ = _terms_at(p, xi + sig * V_W, R @ exp_so3(sig * om),
                                 FilterState(s.filt.x + sig * dfilt.x), rho_h, a_h)
            return np.array([0.5 * t_.delta1 @ t_.delta1
                             + a * (1.0 / a - rho_h) ** 2 / (2.0 * g.kappa_rho)
                             + 0.5 * a * t_.delta2 @ t_.delta2
                             + 0.5 * a * (t_.delta3 @ t_.delta3 + (a - a_h) ** 2 / g.kappa_a)])

        dS = float(central_diff(S, H)[0])
        d1, d2, d3, M3 = terms.delta1, terms.delta2, terms.delta3, terms.M3
        x = s.filt
        W = R.T @ V_W / l
        W_t = W - (x.W1 + a * x.W2)
        q_t = f.q - (x.q1 + a * x.q2)
        parts = [-g.k1 * d1 @ f.Q @ d1, -a * g.k2 * d2 @ d2, -a * g.k3 * d3 @ d3,
                 -a * g.kappa0 * np.sum((M3.T @ d3) ** 2), -d1 @ f.Q @ W_t,
                 g.k1 * d1 @ f.Q @ q_t, a * d3 @ M3 @ W_t]
        scale = sum(abs(v) for v in parts)
        assert abs(dS - sum(parts)) <= FD_REL * scale, (dS, parts)
        # the k3 and kappa0 terms are exercised: each is far above the test's tolerance
        assert min(abs(parts[2]), abs(parts[3])) > 10.0 * FD_REL * scale


def test_input_mapping_round_trip():
    u = np.array([0.3, -1.2, 2.5])
    T = 49.05
    om1, om2, Tdot = rates_thrust_from_u(u, T)
    np.testing.assert_allclose(u_from_rates_thrust(np.array([om1, om2, 0.7]), T, Tdot), u,
                               rtol=1e-15)
    # u = df/dt + sk(Omega) f for f = -T e3 (+ gravity, which rotates away): eq. (5)
    om = np.array([om1, om2, 0.7])
    f = -T * E3
    fdot = -Tdot * E3
    np.testing.assert_allclose(fdot + np.cross(om, f), u, rtol=1e-12, atol=1e-12)
