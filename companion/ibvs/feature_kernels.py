"""The image features of one set of bearings, as a scalar kernel (issue 14):
``features.compute_features`` and ``features.image_length_scale`` are thin wrappers over
:func:`features_k` and :func:`area_k`; a batch loops over them
(:func:`features_batch_k`). The math is ``features.py``'s module docstring (paper
section 1, eqs. 1a, 3, 4, with ERRATA section 1).

Packed output of :func:`features_k` (``F_*``): status bits, ``L``, ``q`` (3), ``Q0``
(9, row-major), ``Q`` (9), the smallest eigenvalue of ``Q``, the polygon's area ``S``,
then ``a_i = n^T p_i`` (N).

Pure: no I/O, no clocks; compiled with numba when installed (``companion.jit``).
"""

from __future__ import annotations

import math

from companion.ibvs.kernels import M9, Seq
from companion.jit import KernelSet

KERNELS = KernelSet(globals())
kernel = KERNELS.kernel

F_STATUS, F_L, F_Q, F_Q0, F_QM, F_LAM, F_S, F_A = 0, 1, 2, 5, 14, 23, 24, 25
NF0 = 25  # then a_i (N)
# status bits (features.compute_features names them, in this order)
BAD_FINITE, BAD_BEARING_NORM, BAD_NORMAL_NORM, BAD_BEHIND, BAD_AREA = 1, 2, 4, 8, 16
#: smallest accepted ``n^T p_i`` (features.MIN_NORMAL_COSINE)
MIN_COS = 1e-3
#: a bearing or normal whose norm is off 1 by more than this is refused
UNIT_TOL = 1e-6
#: a smaller polygon area (at unit distance) is a degenerate image
MIN_AREA = 1e-12


@kernel
def area_k(pts: Seq, d: Seq, i_d: int, n_pts: int, n0: float, n1: float, n2: float) -> float:
    """Area of the convex polygon through the points ``pts_i / d_i`` (``pts`` 3 n_pts
    flat, ``d_i = d[i_d + i]`` clipped below at MIN_COS) lying on a plane of unit
    normal ``n``: vertices ordered by their angle around the centroid (in a basis of
    the plane with ``e1`` towards the farthest vertex), then the shoelace formula; 0
    for points on a line."""
    P = [0.0] * (3 * n_pts)
    cx = cy = cz = 0.0
    for i in range(n_pts):
        di = d[i_d + i]
        di = di if di > MIN_COS else MIN_COS
        P[3 * i], P[3 * i + 1], P[3 * i + 2] = pts[3 * i] / di, pts[3 * i + 1] / di, pts[
            3 * i + 2] / di
        cx += P[3 * i]
        cy += P[3 * i + 1]
        cz += P[3 * i + 2]
    cx, cy, cz = cx / n_pts, cy / n_pts, cz / n_pts
    i_far = 0
    d_far = -1.0
    for i in range(n_pts):
        r0, r1, r2 = P[3 * i] - cx, P[3 * i + 1] - cy, P[3 * i + 2] - cz
        d = r0 * r0 + r1 * r1 + r2 * r2
        if d > d_far:
            d_far, i_far = d, i
    r0, r1, r2 = P[3 * i_far] - cx, P[3 * i_far + 1] - cy, P[3 * i_far + 2] - cz
    nr = n0 * r0 + n1 * r1 + n2 * r2
    e0, e1, e2 = r0 - n0 * nr, r1 - n1 * nr, r2 - n2 * nr
    ne = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if not ne > 1e-12:
        return 0.0
    e0, e1, e2 = e0 / ne, e1 / ne, e2 / ne
    f0, f1, f2 = n1 * e2 - n2 * e1, n2 * e0 - n0 * e2, n0 * e1 - n1 * e0  # n x e1
    xs = [0.0] * n_pts
    ys = [0.0] * n_pts
    ang = [0.0] * n_pts
    order = [0] * n_pts
    for i in range(n_pts):
        r0, r1, r2 = P[3 * i] - cx, P[3 * i + 1] - cy, P[3 * i + 2] - cz
        xs[i] = r0 * e0 + r1 * e1 + r2 * e2
        ys[i] = r0 * f0 + r1 * f1 + r2 * f2
        ang[i] = math.atan2(ys[i], xs[i])
        # insertion sort of the indices by angle
        j = i
        while j > 0 and ang[order[j - 1]] > ang[i]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
    s = 0.0
    for k in range(n_pts):
        a, b = order[k], order[(k + 1) % n_pts]
        s += xs[a] * ys[b] - ys[a] * xs[b]
    return 0.5 * abs(s)


@kernel
def eig_min_sym(A: M9) -> float:
    """Smallest eigenvalue of a symmetric 3x3 matrix (its upper triangle), closed form
    (the trigonometric solution of the characteristic cubic)."""
    p1 = A[1] * A[1] + A[2] * A[2] + A[5] * A[5]
    q = (A[0] + A[4] + A[8]) / 3.0
    if p1 == 0.0:
        m = A[0] if A[0] < A[4] else A[4]
        return m if m < A[8] else A[8]
    b0, b4, b8 = A[0] - q, A[4] - q, A[8] - q
    p = math.sqrt((b0 * b0 + b4 * b4 + b8 * b8 + 2.0 * p1) / 6.0)
    p3 = p * p * p
    if not p3 > 0.0:
        return q  # all three within 2 p (underflowed) of their mean
    det = (b0 * (b4 * b8 - A[5] * A[5]) - A[1] * (A[1] * b8 - A[5] * A[2])
           + A[2] * (A[1] * A[5] - b4 * A[2]))
    r = 0.5 * det / p3
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)


@kernel
def features_k(p: Seq, n: Seq, n_marks: int, out: Seq) -> None:
    """Features of the unit bearings ``p`` (3 n_marks, flat) and the unit target normal
    ``n`` (camera -> target): ``a_i = n^T p_i``, ``L = sqrt(S)`` of the marks projected
    at unit distance along ``n``, ``q = sum p_i - n ln L``, ``Q0 = sum a_i (I - p_i
    p_i^T) + n n^T``, ``Q = L Q0`` and its smallest eigenvalue; the checks' status bits
    first. Writes the ``F_*`` layout."""
    status = 0
    n0, n1, n2 = n[0], n[1], n[2]
    if not (math.isfinite(n0) and math.isfinite(n1) and math.isfinite(n2)):
        status |= BAD_FINITE
    if abs(math.sqrt(n0 * n0 + n1 * n1 + n2 * n2) - 1.0) > UNIT_TOL:
        status |= BAD_NORMAL_NORM
    sa = sx = sy = sz = 0.0
    q0 = q1 = q2 = q3 = q4 = q5 = q6 = q7 = q8 = 0.0
    for i in range(n_marks):
        p0, p1, p2 = p[3 * i], p[3 * i + 1], p[3 * i + 2]
        if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
            status |= BAD_FINITE
        if abs(math.sqrt(p0 * p0 + p1 * p1 + p2 * p2) - 1.0) > UNIT_TOL:
            status |= BAD_BEARING_NORM
        a = p0 * n0 + p1 * n1 + p2 * n2
        if not a >= MIN_COS:
            status |= BAD_BEHIND
        out[F_A + i] = a
        sa += a
        sx, sy, sz = sx + p0, sy + p1, sz + p2
        q0 += a * p0 * p0
        q1 += a * p0 * p1
        q2 += a * p0 * p2
        q3 += a * p1 * p0
        q4 += a * p1 * p1
        q5 += a * p1 * p2
        q6 += a * p2 * p0
        q7 += a * p2 * p1
        q8 += a * p2 * p2
    S = area_k(p, out, F_A, n_marks, n0, n1, n2)  # the marks at unit distance along n
    if not S > MIN_AREA:
        status |= BAD_AREA
    L = math.sqrt(S if S > 1e-300 else 1e-300)
    lnL = math.log(L)
    Q0 = (sa - q0 + n0 * n0, -q1 + n0 * n1, -q2 + n0 * n2,
          -q3 + n1 * n0, sa - q4 + n1 * n1, -q5 + n1 * n2,
          -q6 + n2 * n0, -q7 + n2 * n1, sa - q8 + n2 * n2)
    out[F_STATUS] = float(status)
    out[F_L] = L
    out[F_Q], out[F_Q + 1], out[F_Q + 2] = sx - n0 * lnL, sy - n1 * lnL, sz - n2 * lnL
    for k in range(9):
        out[F_Q0 + k] = Q0[k]
        out[F_QM + k] = L * Q0[k]
    out[F_LAM] = eig_min_sym((L * Q0[0], L * Q0[1], L * Q0[2], L * Q0[3], L * Q0[4],
                              L * Q0[5], L * Q0[6], L * Q0[7], L * Q0[8]))
    out[F_S] = S


@kernel
def features_batch_k(p: Seq, n: Seq, n_marks: int, out: Seq) -> None:
    """:func:`features_k` for each row (a batch)."""
    for b in range(len(out)):
        features_k(p[b], n[b], n_marks, out[b])
