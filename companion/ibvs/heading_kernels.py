"""The compass-free heading's image fix as a scalar kernel (issue 14):
``heading.heading_fix`` is a thin wrapper over :func:`heading_fix_k`. The math is
``heading.py``'s module docstring (docs/derivation.md section 8, our departure): the
leveled bearings sorted by angle about their mean, each cyclic shift's homogeneous
least-squares fit with the nuisance ``(sv, w0)`` eliminated, the 2x2 remainder's
smallest eigenvector, its sign, the front-side test, the size-free misfit, and of the
fits as good as the best the one nearest the prior.

Packed output (``H_*``): the heading, the rms angular residual, the number of fits as
good as the best (0: none fits), and the smallest misfit of all shifts (for the
caller's reason when none fits; NaN when no shift has a finite one); then, at
``out[NH + j]``, the index into ``p`` of the mark matched to desired mark ``j`` (the
chosen fit's correspondence; companion.ibvs.tilt's attitude fix uses it).

Pure: no I/O, no clocks; compiled with numba when installed (``companion.jit``).
"""

from __future__ import annotations

import math

import companion.ibvs.kernels as kn
from companion.ibvs.kernels import Seq
from companion.jit import KernelSet

KERNELS = KernelSet(globals())
kernel = KERNELS.kernel

H_YAW, H_RMS, H_NFITS, H_BEST = 0, 1, 2, 3
NH = 4
#: the nuisance block's regulariser, relative to its trace (a horizontal target makes
#: two of its columns coincide)
EPS_REL = 1e-14


@kernel
def heading_fix_k(p: Seq, n: int, roll: float, pitch: float, b: Seq, eta: Seq,
                  prior: float, max_misfit: float, out: Seq) -> None:
    """The fix of ``n`` body bearings ``p`` (3 n flat) at ``roll``, ``pitch`` against
    the desired view's sorted bearings ``b`` (``DesiredView.b_W``, 3 n flat) and target
    normal ``eta``; ``out`` (NH + n) as the module docstring. Shift ``k`` matches mark ``i``
    to desired mark ``(i + k) % n``, whose ``v_i = C_ki y`` has the sparse coefficients
    ``C = [[bx, by, a, 0, 0, 0], [by, -bx, 0, a, 0, 0], [0, 0, 0, 0, a, bz]]``,
    ``a = eta^T b`` (the module docstring of ``heading.py``: ``u``, ``w``, ``a sv``,
    ``w0 z``)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    R = (cp, sp * sr, sp * cr, 0.0, cr, -sr, -sp, cp * sr, cp * cr)  # leveling_R
    lv0 = [0.0] * (3 * n)
    s0 = s1 = s2 = 0.0
    for i in range(n):
        for r in range(3):
            lv0[3 * i + r] = R[3 * r] * p[3 * i] + R[3 * r + 1] * p[3 * i + 1] + \
                R[3 * r + 2] * p[3 * i + 2]
        s0 += lv0[3 * i]
        s1 += lv0[3 * i + 1]
        s2 += lv0[3 * i + 2]
    # the view's basis (e1, e2, m): m the unit mean, e1 = m x (the axis least along m)
    k = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    m0, m1, m2 = s0 / k, s1 / k, s2 / k
    a0, a1, a2 = abs(m0), abs(m1), abs(m2)
    ax = 0 if a0 <= a1 and a0 <= a2 else (1 if a1 <= a2 else 2)
    r0, r1, r2 = (1.0 if ax == 0 else 0.0), (1.0 if ax == 1 else 0.0), (1.0 if ax == 2 else 0.0)
    e0, e1_, e2_ = m1 * r2 - m2 * r1, m2 * r0 - m0 * r2, m0 * r1 - m1 * r0
    k = math.sqrt(e0 * e0 + e1_ * e1_ + e2_ * e2_)
    E = (e0 / k, e1_ / k, e2_ / k, 0.0, 0.0, 0.0, m0, m1, m2)
    E = (E[0], E[1], E[2], m1 * E[2] - m2 * E[1], m2 * E[0] - m0 * E[2],
         m0 * E[1] - m1 * E[0], m0, m1, m2)
    x0 = [0.0] * (3 * n)
    ang = [0.0] * n
    for i in range(n):
        for j in range(3):
            x0[3 * i + j] = E[3 * j] * lv0[3 * i] + E[3 * j + 1] * lv0[3 * i + 1] + \
                E[3 * j + 2] * lv0[3 * i + 2]
        ang[i] = math.atan2(x0[3 * i + 1], x0[3 * i])
    order = [0] * n  # stable insertion sort by angle
    for i in range(n):
        j = i
        while j > 0 and ang[order[j - 1]] > ang[i]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
    lv = [0.0] * (3 * n)
    x = [0.0] * (3 * n)
    z2 = 0.0
    for i in range(n):
        o = order[i]
        for j in range(3):
            lv[3 * i + j] = lv0[3 * o + j]
            x[3 * i + j] = x0[3 * o + j]
        z2 += x[3 * i + 2] * x[3 * i + 2]
    # T_i (2x3): v's image-plane coordinates equal l_i's, (e_j . v)(m . l) - (m . v)(e_j . l)
    T = [0.0] * (6 * n)
    for i in range(n):
        for j in range(2):
            for d in range(3):
                T[6 * i + 3 * j + d] = x[3 * i + 2] * E[3 * j + d] - x[3 * i + j] * E[6 + d]
    radius = math.sqrt(max(1.0 - z2 / n, 1e-300))
    P = [0.0] * (3 * n)  # l_i . (eta0, eta1, 0), l_i . (eta1, -eta0, 0), l_i2 eta2
    ab = [0.0] * n  # a_k = eta^T b_k
    for i in range(n):
        P[3 * i] = lv[3 * i] * eta[0] + lv[3 * i + 1] * eta[1]
        P[3 * i + 1] = lv[3 * i] * eta[1] - lv[3 * i + 1] * eta[0]
        P[3 * i + 2] = lv[3 * i + 2] * eta[2]
        ab[i] = eta[0] * b[3 * i] + eta[1] * b[3 * i + 1] + eta[2] * b[3 * i + 2]
    psi_k = [0.0] * n
    rms_k = [0.0] * n
    mis_k = [0.0] * n
    fit_k = [False] * n
    G = [0.0] * 36
    M = [0.0] * 12
    A = [0.0] * 16
    X = [0.0] * 8
    y = [0.0] * 6
    for sh in range(n):
        for q in range(36):
            G[q] = 0.0
        for i in range(n):
            o = (i + sh) % n
            bx, by, bz, a_o = b[3 * o], b[3 * o + 1], b[3 * o + 2], ab[o]
            for j in range(2):  # the two rows of mark i: T_ij C_ki
                t0, t1, t2 = T[6 * i + 3 * j], T[6 * i + 3 * j + 1], T[6 * i + 3 * j + 2]
                M[6 * j], M[6 * j + 1] = t0 * bx + t1 * by, t0 * by - t1 * bx
                M[6 * j + 2], M[6 * j + 3], M[6 * j + 4] = a_o * t0, a_o * t1, a_o * t2
                M[6 * j + 5] = bz * t2
            for r in range(6):
                for c in range(r, 6):
                    G[6 * r + c] += M[r] * M[c] + M[6 + r] * M[6 + c]
        for r in range(6):
            for c in range(r):
                G[6 * r + c] = G[6 * c + r]
        eps = EPS_REL * (G[14] + G[21] + G[28] + G[35])
        for r in range(4):
            for c in range(4):
                A[4 * r + c] = G[6 * (2 + r) + 2 + c] + (eps if r == c else 0.0)
            X[2 * r], X[2 * r + 1] = G[2 + r], G[6 + 2 + r]  # Gcn^T
        kn.solve_k(A, X, 4, 2, -1.0)  # no pivot test: the nuisance block is regularised
        S00, S01, S11 = G[0], G[1], G[7]
        for r in range(4):
            S00 -= G[2 + r] * X[2 * r]
            S01 -= G[2 + r] * X[2 * r + 1]
            S11 -= G[6 + 2 + r] * X[2 * r + 1]
        psi = 0.5 * math.atan2(2.0 * S01, S00 - S11) + 0.5 * math.pi
        cs, sn = math.cos(psi), math.sin(psi)
        y[0], y[1] = cs, sn
        for r in range(4):
            y[2 + r] = -(X[2 * r] * cs + X[2 * r + 1] * sn)
        dots = [0.0] * n
        vv = [0.0] * n
        tot = 0.0
        for i in range(n):
            o = (i + sh) % n
            bx, by, bz, a_o = b[3 * o], b[3 * o + 1], b[3 * o + 2], ab[o]
            v0 = bx * y[0] + by * y[1] + a_o * y[2]
            v1 = by * y[0] - bx * y[1] + a_o * y[3]
            v2 = a_o * y[4] + bz * y[5]
            dots[i] = v0 * lv[3 * i] + v1 * lv[3 * i + 1] + v2 * lv[3 * i + 2]
            vv[i] = v0 * v0 + v1 * v1 + v2 * v2
            tot += dots[i]
        sign = -1.0 if tot < 0.0 else 1.0  # the sign with the marks in front
        cs, sn = cs * sign, sn * sign
        dmin = fmin = math.inf
        s2sum = 0.0
        for i in range(n):
            dd = dots[i] * sign
            dmin = min(dmin, dd)
            fmin = min(fmin, cs * P[3 * i] + sn * P[3 * i + 1] + P[3 * i + 2])
            s2sum += 1.0 - dd * dd / max(vv[i], 1e-300)
        rms = math.sqrt(max(s2sum / n, 0.0))
        mis = rms / radius
        psi_k[sh], rms_k[sh], mis_k[sh] = math.atan2(sn, cs), rms, mis
        fit_k[sh] = dmin > 0.0 and fmin > 0.0 and mis <= max_misfit
    best_all = math.nan
    best = math.inf
    for sh in range(n):
        if math.isfinite(mis_k[sh]) and not mis_k[sh] >= best_all:
            best_all = mis_k[sh]
        if fit_k[sh] and mis_k[sh] < best:
            best = mis_k[sh]
    out[H_BEST] = best_all
    if best == math.inf:
        out[H_YAW] = out[H_RMS] = math.nan
        out[H_NFITS] = 0.0
        return
    lim = 2.0 * best + 0.1 * max_misfit
    n_fits = 0
    pick = -1
    dist_best = math.inf
    for sh in range(n):
        if fit_k[sh] and mis_k[sh] <= lim:
            n_fits += 1
            dist = abs((psi_k[sh] - prior + math.pi) % (2.0 * math.pi) - math.pi)
            if pick < 0 or dist < dist_best:  # the first of equals (a NaN prior: the first)
                dist_best, pick = dist, sh
    out[H_YAW] = (psi_k[pick] + math.pi) % (2.0 * math.pi) - math.pi
    out[H_RMS] = rms_k[pick]
    out[H_NFITS] = float(n_fits)
    for i in range(n):  # sorted mark i is matched to desired mark (i + pick) % n
        out[NH + (i + pick) % n] = float(order[i])
