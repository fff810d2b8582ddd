"""The nonlinear damping's low-passed M3 (companion/ibvs/law_kernels.py; docs/derivation.md
section 13): the filter's blend and its frame change, step by step, and what it is for:
the camera noise of M3 and of delta3 no longer meet in the damping's mean."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.frames import euler_to_R_WB, exp_so3
from companion.ibvs.features import bearings_from_points, compute_features
from companion.ibvs.law import LawInput, init_state, step
from sim_bridge.scenes import Scene, scenario_dict, set_point_W_m, target_marks
from sim_bridge.simulate import load_scenario
from tests.ibvs_fixtures import PAPER_XI0_W_M
from tests.test_ibvs_backstepping import feats, params

DT = 0.02
TAU_S = 0.3


def _two_steps(tau_s: float):
    p = replace(params(k=0.3), damping_filter_s=tau_s)
    R0 = euler_to_R_WB(0.01, -0.02, 0.0)
    s = init_state(LawInput(0.0, feats(PAPER_XI0_W_M, R0), R0, np.zeros(3)), p, 49.05, 5.0,
                   0.2)
    o1 = step(s, LawInput(DT, feats(PAPER_XI0_W_M, R0), R0, np.zeros(3)), p)
    # a large rotation and a move between the steps, so that the frame change matters
    R1 = exp_so3(np.array([0.05, -0.1, 0.2])) @ R0
    xi1 = PAPER_XI0_W_M + np.array([0.05, -0.03, 0.02])
    o2 = step(o1.state, LawInput(2 * DT, feats(xi1, R1), R1, np.zeros(3)), p)
    return p, R0, R1, o1, o2


def test_damping_m3_is_low_passed_in_the_body_frame():
    """First step: this step's M3 (no filter state yet). Second: ``(1 - w) Rrel M3f
    Rrel^T + w M3`` with ``w = dt / tau`` and ``Rrel = R1^T R0`` (the previous body frame's
    matrix in the new one), to rounding (1e-12 of entries of order 1e-2..1); the state
    keeps it for the next step, and (38)'s damping is ``-k0 M3d M3d^T delta3``: the step's
    u minus the same step's with this step's M3 (``damping_filter_s`` 0) is exactly the
    difference of the two dampings."""
    p, R0, R1, o1, o2 = _two_steps(TAU_S)
    np.testing.assert_array_equal(o1.terms.M3_damp, o1.terms.M3)
    np.testing.assert_array_equal(o1.state.M3_damp, o1.terms.M3)
    w = DT / TAU_S
    Rrel = R1.T @ R0
    want = (1.0 - w) * Rrel @ o1.state.M3_damp @ Rrel.T + w * o2.terms.M3
    np.testing.assert_allclose(o2.terms.M3_damp, want, rtol=0.0, atol=1e-12)
    np.testing.assert_array_equal(o2.state.M3_damp, o2.terms.M3_damp)
    assert np.max(np.abs(o2.terms.M3_damp - o2.terms.M3)) > 1e-3  # the filter did act

    xi1 = PAPER_XI0_W_M + np.array([0.05, -0.03, 0.02])
    raw = step(o1.state, LawInput(2 * DT, feats(xi1, R1), R1, np.zeros(3)),
               replace(p, damping_filter_s=0.0))
    k0 = p.control.kappa0
    Md, M, d3 = o2.terms.M3_damp, raw.terms.M3, raw.terms.delta3
    np.testing.assert_allclose(o2.terms.delta3, d3, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(o2.terms.u - raw.terms.u,
                               -k0 * (Md @ Md.T @ d3) + k0 * (M @ M.T @ d3), rtol=0.0,
                               atol=1e-12 * max(1.0, float(np.abs(raw.terms.u).max())))


def test_without_the_filter_every_step_takes_its_own_m3():
    """``damping_filter_s`` 0 (the paper; old logs replay with it): the damping's M3 is
    the step's, bit for bit, at every step."""
    _p, _R0, _R1, o1, o2 = _two_steps(0.0)
    for o in (o1, o2):
        np.testing.assert_array_equal(o.terms.M3_damp, o.terms.M3)


@pytest.mark.parametrize("seed", [1, 2])
def test_the_damping_mean_no_longer_carries_the_noise_covariance(seed):
    """The far scene (a 1 m square 8 m in front of a forward camera, the shipped
    realistic.yaml defaults) at its set point, the law's state settled there on a
    noise-free image; then 4000 steps from that state, each on its own noisy image
    (2e-3 rad per bearing). The damping's mean minus the mean of its two factors' product
    (``-k0 (E[G d3] - E[G] E[d3])``, ``G = M3d M3d^T``) is the part the two factors'
    shared noise adds, O(noise^2): with this step's M3 it pushes along the depth axis
    (0.486 N/s, 70 times its standard error); the filter's state carries no noise of
    this image and this step's M3 enters with the weight ``w = dt / tau``, so the part
    falls to ``w`` of it (0.0666 of it measured, ``w`` = 0.0667). Bounds: the raw part
    above 0.3 N/s; the ratio within 0.01 of ``w`` (the ratio's standard error is 0.001,
    its O(w^2) term below 0.005)."""
    sc = Scene("far", distance_m=8.0)
    ctl = load_scenario(scenario_dict(sc)).controller
    marks = np.array(target_marks(sc))
    p0 = bearings_from_points(marks, np.array(set_point_W_m(sc)), np.eye(3))
    n = np.array([1.0, 0.0, 0.0])
    f0 = compute_features(p0, n)
    part = {}
    for tau in (0.0, TAU_S):
        p = replace(ctl.law_params(), damping_filter_s=tau)
        s = init_state(LawInput(0.0, f0, np.eye(3), np.zeros(3)), p, p.hover_thrust_N, 5.0,
                       0.2)
        s1 = step(s, LawInput(DT, f0, np.eye(3), np.zeros(3)), p).state
        rng = np.random.default_rng(seed)
        G, d3 = [], []
        for _ in range(4000):
            q = p0 + 2e-3 * rng.standard_normal(p0.shape)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            o = step(s1, LawInput(2 * DT, compute_features(q, n), np.eye(3), np.zeros(3)), p)
            M = o.terms.M3_damp
            G.append(M @ M.T)
            d3.append(o.terms.delta3)
        Ga, d3a = np.array(G), np.array(d3)
        GD = np.einsum("kij,kj->ki", Ga, d3a).mean(axis=0)
        part[tau] = -p.control.kappa0 * (GD - Ga.mean(axis=0) @ d3a.mean(axis=0))
    raw, filt = part[0.0], part[TAU_S]
    assert raw[0] > 0.3
    assert filt[0] / raw[0] == pytest.approx(DT / TAU_S, abs=0.01)
