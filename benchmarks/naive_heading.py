"""The compass-free heading's image fix as the numpy code the kernel replaced (issue 14):
``companion.ibvs.heading_kernels.heading_fix_k`` is checked against it
(tests/test_heading_kernels.py) and timed against it (benchmarks/bench_law_step.py). Not
the product's: the product runs the kernel. The math: ``companion/ibvs/heading.py``'s
module docstring (docs/derivation.md section 8).
"""

from __future__ import annotations

import math

import numpy as np

from companion.ibvs.heading import DesiredView, HeadingFix, leveling_R, view_basis

Array = np.ndarray
_EYE4 = np.eye(4)


def shift_coefficients(view: DesiredView) -> tuple[Array, Array]:
    """Each cyclic shift's coefficients ``C`` (K=N, N, 3, 6): ``v_ki = C_ki y``,
    ``y = (c, s, sv, w0)``, desired mark ``(i + k) % N``; and ``eta_terms`` (3, 3):
    ``l @ eta_terms = (l.(e0, e1, 0), l.(e1, -e0, 0), l.(0, 0, e2))``."""
    b, eta = view.b_W, view.eta_W
    n = b.shape[0]
    bk = b[(np.arange(n)[None, :] + np.arange(n)[:, None]) % n]  # [k, i] = (i + k) % n
    a = bk @ eta
    C = np.zeros((n, n, 3, 6))
    C[..., 0, 0], C[..., 1, 0] = bk[..., 0], bk[..., 1]  # u = (bx, by, 0)
    C[..., 0, 1], C[..., 1, 1] = bk[..., 1], -bk[..., 0]  # w = (by, -bx, 0)
    for j in range(3):  # a sv
        C[..., j, 2 + j] = a
    C[..., 2, 5] = bk[..., 2]  # w0 z, z = (0, 0, bz)
    eta_terms = np.array([[eta[0], eta[1], 0.0], [eta[1], -eta[0], 0.0],
                          [0.0, 0.0, eta[2]]])
    return C, eta_terms


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def naive_heading_fix(p_B: Array, roll_rad: float, pitch_rad: float, view: DesiredView,
                      prior_yaw_rad: float, max_misfit: float) -> HeadingFix:
    """The heading ``psi`` with ``R_WB = Rz(psi) Ry(pitch) Rx(roll)`` that matches the
    bearings ``p_B`` (N, 3, body frame) to the desired image (module docstring)."""
    p = np.asarray(p_B, dtype=float)
    n = view.n_marks
    if p.shape != (n, 3):
        return HeadingFix(math.nan, math.nan, 0, f"{p.shape[0] if p.ndim == 2 else p.shape} "
                          f"marks seen, the desired image has {n}")
    C, eta_terms = shift_coefficients(view)
    lv = p @ leveling_R(roll_rad, pitch_rad).T  # l_i = R_tilt p_i
    e1, e2, m = view_basis(lv)
    E = np.array([e1, e2, m])
    x = lv @ E.T  # coordinates on (e1, e2, m)
    order = np.arctan2(x[:, 1], x[:, 0]).argsort(kind="stable")
    lv, x = lv[order], x[order]
    # the two equations of mark i, T_i v_i = 0: v_i's image-plane coordinates (on the
    # plane across the mean bearing m) equal l_i's, (e_j . v)(m . l) - (m . v)(e_j . l)
    T = x[:, 2, None, None] * E[None, :2] - x[:, :2, None] * m  # (N, 2, 3)
    M = (T[None] @ C).reshape(n, 2 * n, 6)  # per shift: M y = 0
    G = M.transpose(0, 2, 1) @ M  # (K, 6, 6)
    # minimise |M y|^2 over c^2 + s^2 = 1: the nuisance (sv, w0) eliminated (regularised:
    # for a horizontal target the w0 and sv_z columns coincide), S the 2x2 remainder
    Gcn = G[:, :2, 2:]
    Gnn = G[:, 2:, 2:]
    eps = 1e-14 * Gnn.diagonal(0, 1, 2).sum(axis=-1)
    X = np.linalg.solve(Gnn + eps[:, None, None] * _EYE4, Gcn.transpose(0, 2, 1))
    S = G[:, :2, :2] - Gcn @ X
    # smallest eigenvector of S = [[p, q], [q, r]]: angle of the largest + 90 deg
    psi = 0.5 * np.arctan2(2.0 * S[:, 0, 1], S[:, 0, 0] - S[:, 1, 1]) + 0.5 * np.pi
    cp, sp = np.cos(psi), np.sin(psi)
    y = np.empty((n, 6, 1))
    y[:, 0, 0], y[:, 1, 0] = cp, sp
    y[:, 2:] = -(X @ y[:, :2])
    v = (C @ y[:, None])[..., 0]  # (K, N, 3)
    dots = (v * lv).sum(axis=-1)
    # the eigenvector's sign: the one with the marks in front
    sign = 1.0 - 2.0 * (dots.sum(axis=-1) < 0.0)
    dots *= sign[:, None]
    cp, sp = cp * sign, sp * sign
    # the target's front side faces the camera: n^T l_i > 0, n = Rz(-psi) eta (the
    # homogeneous form also fits the view from behind the plane, turned by 180 deg)
    P = lv @ eta_terms
    front = cp[:, None] * P[:, 0] + sp[:, None] * P[:, 1] + P[:, 2]
    # squared sine of the angle between l_i and v_i (|l_i| = 1)
    sin2 = 1.0 - dots**2 / np.maximum((v * v).sum(axis=-1), 1e-300)
    rms = np.sqrt(np.maximum(sin2.mean(axis=-1), 0.0))
    # misfit: the residual as a fraction of the image's angular radius (rms sine of the
    # marks' angles from their mean direction), so that the test does not depend on the
    # target's size or distance
    misfit = rms / math.sqrt(max(1.0 - float((x[:, 2] ** 2).mean()), 1e-300))
    fits = (dots.min(axis=-1) > 0.0) & (front.min(axis=-1) > 0.0) & (misfit <= max_misfit)
    if not fits.any():
        best = float(np.nanmin(misfit)) if np.any(np.isfinite(misfit)) else math.nan
        return HeadingFix(math.nan, math.nan, 0,
                          f"the image does not match the desired one (misfit {best:.3g} of "
                          f"the image's radius > {max_misfit:g})")
    psi = np.arctan2(sp, cp)
    # the matches as good as the best (a symmetry of the target), the nearest the prior
    cand = fits.nonzero()[0]
    best = float(misfit[cand].min())
    cand = cand[misfit[cand] <= 2.0 * best + 0.1 * max_misfit]
    dist = np.abs((psi[cand] - prior_yaw_rad + np.pi) % (2.0 * np.pi) - np.pi)
    k = int(cand[int(dist.argmin())])
    return HeadingFix(_wrap(float(psi[k])), float(rms[k]), int(cand.size))
