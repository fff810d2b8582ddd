"""The IBVS law's arithmetic for one vehicle, written once as scalar kernels (issue 14).

One control step (:func:`step_k`) = the observer's propagation over the held interval
(section 2, eqs. 10a-f; ``observer.py``'s module docstring), the adaptive estimates'
update (eqs. 29, 39), the frame change, the delayed frame's prediction
(docs/derivation.md section 9), the law's terms (section 3, eqs. 24-40 with the
ERRATA's corrections; ``backstepping.py``'s module docstring) and the input mapping
with its saturation (eq. 5). ``law.step``, ``backstepping.law_terms``,
``observer.propagate_filter``, ``observer.gain_matrices`` and ``features.M1`` are thin
wrappers over these kernels; a batch loops over them (:func:`step_batch_k`), so a single
vehicle and a batch run the same arithmetic.

Vectors are 3-tuples, matrices 9-tuples (row-major). Packed float64 layouts (the
``*_OFF`` and ``N*`` constants below) carry the state, the measurement, the parameters
and the outputs between Python and the kernels. :data:`KERNELS` compiles them with numba
when it is installed (``companion.jit``); otherwise they run as plain Python, with the
same numbers (``tests/test_law_kernels.py`` holds both bit for bit).

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
from typing import Any

from companion.jit import KernelSet

KERNELS = KernelSet(globals())
kernel = KERNELS.kernel

V3 = tuple[float, float, float]
M9 = tuple[float, float, float, float, float, float, float, float, float]
Seq = Any  # a float64 array (compiled) or a list of floats (plain Python)

_I9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_Z9 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

# --- packed parameters (LawParams.packed) -------------------------------------------
(P_K1, P_K2, P_K3, P_KR, P_KA, P_K0, P_AL1, P_BE1, P_AL2, P_BE2, P_AL3, P_BE3, P_C1, P_C2,
 P_C3, P_RATE, P_YAWRATE, P_TMIN, P_TMAX, P_TDOT, P_RHOMIN, P_RHOMAX, P_AMIN, P_AMAX,
 P_YAWGAIN, P_YAWSP, P_HASYAW, P_MAXPRED, P_NOMDT, P_DAMPTAU, P_BSTAR) = range(31)
NP = 33  # b* takes 3
# --- packed law state (LawState.v) ---------------------------------------------------
S_T, S_R, S_X, S_RHO, S_A, S_TN, S_Q, S_QM, S_QSTAR, S_OM, S_TDOT, S_RHODOT, S_ADOT = (
    0, 1, 10, 28, 29, 30, 31, 34, 43, 46, 49, 50, 51)
# the nonlinear damping's low-passed M3 (law_kernels.terms_k) and whether it holds one
S_M3F, S_M3V = 52, 61
NS = 62
# --- packed measurement --------------------------------------------------------------
M_T, M_AGE, M_R, M_Q, M_QM, M_Q0, M_N, M_L, M_OMEGA, M_P = 0, 1, 2, 11, 14, 23, 32, 35, 36, 39
NM0 = 39  # then the bearings (3 N) and a_i = n^T p_i (N)
# --- packed law terms (LawTerms.v) ---------------------------------------------------
(T_DELTA1, T_EPS1, T_EPS2, T_DELTA2, T_BDELTA2, T_F2D, T_DELTA3, T_BDELTA3, T_M3, T_U,
 T_RHODOT, T_ADOT, T_M3D) = (0, 3, 6, 9, 12, 15, 18, 21, 24, 33, 36, 37, 38)
NT = 47
# --- packed step output --------------------------------------------------------------
O_STATUS, O_STATE = 0, 1
O_OMEGA = O_STATE + NS
O_TSEND, O_SAT, O_TERMS = O_OMEGA + 3, O_OMEGA + 4, O_OMEGA + 5
O_WHAT = O_TERMS + NT
O_FHAT = O_WHAT + 3
NO = O_FHAT + 3
# status bits of a step (law.step names them)
BAD_ATTITUDE, BAD_FEATURES, BAD_GYRO, BAD_COMMAND, BAD_STIFF = 1, 2, 4, 8, 16
#: more filter sub-steps than this in one step: too stiff to integrate (BAD_STIFF)
MAX_SUBSTEPS = 4096
#: the filter is sub-stepped so that ``|M|_inf h <= SUBSTEP_NORM`` (observer.py)
SUBSTEP_NORM = 0.25


# --- 3-vectors and 3x3 matrices -------------------------------------------------------
@kernel
def get3(a: Seq, i: int) -> V3:
    return (a[i], a[i + 1], a[i + 2])


@kernel
def get9(a: Seq, i: int) -> M9:
    return (a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4], a[i + 5], a[i + 6], a[i + 7],
            a[i + 8])


@kernel
def put3(out: Seq, i: int, v: V3) -> None:
    out[i] = v[0]
    out[i + 1] = v[1]
    out[i + 2] = v[2]


@kernel
def put9(out: Seq, i: int, m: M9) -> None:
    for k in range(9):
        out[i + k] = m[k]


@kernel
def add(a: V3, b: V3) -> V3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@kernel
def sub(a: V3, b: V3) -> V3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel
def sc(s: float, a: V3) -> V3:
    return (s * a[0], s * a[1], s * a[2])


@kernel
def dot(a: V3, b: V3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def cross(a: V3, b: V3) -> V3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def mv(A: M9, x: V3) -> V3:
    """``A x``."""
    return (A[0] * x[0] + A[1] * x[1] + A[2] * x[2], A[3] * x[0] + A[4] * x[1] + A[5] * x[2],
            A[6] * x[0] + A[7] * x[1] + A[8] * x[2])


@kernel
def mtv(A: M9, x: V3) -> V3:
    """``A^T x``."""
    return (A[0] * x[0] + A[3] * x[1] + A[6] * x[2], A[1] * x[0] + A[4] * x[1] + A[7] * x[2],
            A[2] * x[0] + A[5] * x[1] + A[8] * x[2])


@kernel
def mm(A: M9, B: M9) -> M9:
    """``A B``."""
    return (A[0] * B[0] + A[1] * B[3] + A[2] * B[6], A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
            A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
            A[3] * B[0] + A[4] * B[3] + A[5] * B[6], A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
            A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
            A[6] * B[0] + A[7] * B[3] + A[8] * B[6], A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
            A[6] * B[2] + A[7] * B[5] + A[8] * B[8])


@kernel
def mtm(A: M9, B: M9) -> M9:
    """``A^T B``."""
    return (A[0] * B[0] + A[3] * B[3] + A[6] * B[6], A[0] * B[1] + A[3] * B[4] + A[6] * B[7],
            A[0] * B[2] + A[3] * B[5] + A[6] * B[8],
            A[1] * B[0] + A[4] * B[3] + A[7] * B[6], A[1] * B[1] + A[4] * B[4] + A[7] * B[7],
            A[1] * B[2] + A[4] * B[5] + A[7] * B[8],
            A[2] * B[0] + A[5] * B[3] + A[8] * B[6], A[2] * B[1] + A[5] * B[4] + A[8] * B[7],
            A[2] * B[2] + A[5] * B[5] + A[8] * B[8])


@kernel
def mmt(A: M9, B: M9) -> M9:
    """``A B^T``."""
    return (A[0] * B[0] + A[1] * B[1] + A[2] * B[2], A[0] * B[3] + A[1] * B[4] + A[2] * B[5],
            A[0] * B[6] + A[1] * B[7] + A[2] * B[8],
            A[3] * B[0] + A[4] * B[1] + A[5] * B[2], A[3] * B[3] + A[4] * B[4] + A[5] * B[5],
            A[3] * B[6] + A[4] * B[7] + A[5] * B[8],
            A[6] * B[0] + A[7] * B[1] + A[8] * B[2], A[6] * B[3] + A[7] * B[4] + A[8] * B[5],
            A[6] * B[6] + A[7] * B[7] + A[8] * B[8])


@kernel
def lin9(a: float, A: M9, b: float, B: M9) -> M9:
    """``a A + b B``."""
    return (a * A[0] + b * B[0], a * A[1] + b * B[1], a * A[2] + b * B[2],
            a * A[3] + b * B[3], a * A[4] + b * B[4], a * A[5] + b * B[5],
            a * A[6] + b * B[6], a * A[7] + b * B[7], a * A[8] + b * B[8])


@kernel
def inv9(A: M9) -> M9:
    """``A^-1`` by cofactors (non-finite for a singular ``A``)."""
    c0 = A[4] * A[8] - A[5] * A[7]
    c1 = A[5] * A[6] - A[3] * A[8]
    c2 = A[3] * A[7] - A[4] * A[6]
    det = A[0] * c0 + A[1] * c1 + A[2] * c2
    d = 1.0 / det if det != 0.0 else math.nan
    return (c0 * d, (A[2] * A[7] - A[1] * A[8]) * d, (A[1] * A[5] - A[2] * A[4]) * d,
            c1 * d, (A[0] * A[8] - A[2] * A[6]) * d, (A[2] * A[3] - A[0] * A[5]) * d,
            c2 * d, (A[1] * A[6] - A[0] * A[7]) * d, (A[0] * A[4] - A[1] * A[3]) * d)


@kernel
def solve_k(A: Seq, B: Seq, n: int, m: int, pivot_rel: float) -> bool:
    """``A X = B`` for ``A`` n x n and ``B`` n x m (both flat, row-major, overwritten: the
    solution ends in ``B``) by Gaussian elimination with partial pivoting; False when a
    pivot is at most ``pivot_rel`` times the trace (``pivot_rel < 0``: never)."""
    tr = 0.0
    for i in range(n):
        tr += abs(A[(n + 1) * i])
    tol = pivot_rel * max(tr, 1e-300)
    for col in range(n):
        piv = col
        big = abs(A[n * col + col])
        for r in range(col + 1, n):
            if abs(A[n * r + col]) > big:
                big, piv = abs(A[n * r + col]), r
        if big <= tol:
            return False
        if piv != col:
            for c in range(n):
                A[n * col + c], A[n * piv + c] = A[n * piv + c], A[n * col + c]
            for c in range(m):
                B[m * col + c], B[m * piv + c] = B[m * piv + c], B[m * col + c]
        d = A[n * col + col]
        for r in range(col + 1, n):
            f = A[n * r + col] / d
            for c in range(col, n):
                A[n * r + c] -= f * A[n * col + c]
            for c in range(m):
                B[m * r + c] -= f * B[m * col + c]
    for col in range(n - 1, -1, -1):
        for c in range(m):
            acc = B[m * col + c]
            for k in range(col + 1, n):
                acc -= A[n * col + k] * B[m * k + c]
            B[m * col + c] = acc / A[n * col + col]
    return True


@kernel
def clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@kernel
def finite(a: Seq, i: int, n: int) -> bool:
    for k in range(i, i + n):  # noqa: SIM110 (numba compiles no generator in all())
        if not math.isfinite(a[k]):
            return False
    return True


@kernel
def u_of_rates(om1: float, om2: float, T: float, T_dot: float) -> V3:
    """The paper's input realised by body rates and thrust:
    ``u = (-Omega2 T, Omega1 T, -dT/dt)`` (eq. 5)."""
    return (-om2 * T, om1 * T, -T_dot)


@kernel
def rates_of_u(u: V3, T: float) -> V3:
    """Inverse of eq. (5): ``(Omega1, Omega2, dT/dt) = (u2 / T, -u1 / T, -u3)``."""
    iT = 1.0 / T if T != 0.0 else math.nan
    return (u[1] * iT, -u[0] * iT, -u[2])


# --- features: Lemma 3 -------------------------------------------------------------
@kernel
def m1_k(m: Seq, n_marks: int, x: V3) -> M9:
    """Lemma 3's ``M1(x)`` (ERRATA section 1) from a packed measurement ``m``:
    ``L^2 [Q0 x n^T + sum_i a_i (a_i ((p_i^T x) I + p_i x^T) - pi_i x n^T) pi_i]``,
    summed as ``sum a_i^2 (p_i^T x) pi_i + a_i^2 p_i (pi_i x)^T - a_i (pi_i x)(pi_i n)^T``
    (``x^T pi_i = (pi_i x)^T``)."""
    n = get3(m, M_N)
    ia = M_P + 3 * n_marks
    c_sum = 0.0
    m0 = m1 = m2 = m3 = m4 = m5 = m6 = m7 = m8 = 0.0
    for i in range(n_marks):
        p0, p1, p2 = m[M_P + 3 * i], m[M_P + 3 * i + 1], m[M_P + 3 * i + 2]
        ai = m[ia + i]
        px = p0 * x[0] + p1 * x[1] + p2 * x[2]
        r0, r1, r2 = x[0] - p0 * px, x[1] - p1 * px, x[2] - p2 * px  # pi_i x
        s0, s1, s2 = n[0] - p0 * ai, n[1] - p1 * ai, n[2] - p2 * ai  # pi_i n
        a2 = ai * ai
        c = a2 * px
        c_sum += c
        m0 += -c * p0 * p0 + a2 * p0 * r0 - ai * r0 * s0
        m1 += -c * p0 * p1 + a2 * p0 * r1 - ai * r0 * s1
        m2 += -c * p0 * p2 + a2 * p0 * r2 - ai * r0 * s2
        m3 += -c * p1 * p0 + a2 * p1 * r0 - ai * r1 * s0
        m4 += -c * p1 * p1 + a2 * p1 * r1 - ai * r1 * s1
        m5 += -c * p1 * p2 + a2 * p1 * r2 - ai * r1 * s2
        m6 += -c * p2 * p0 + a2 * p2 * r0 - ai * r2 * s0
        m7 += -c * p2 * p1 + a2 * p2 * r1 - ai * r2 * s1
        m8 += -c * p2 * p2 + a2 * p2 * r2 - ai * r2 * s2
    y = mv(get9(m, M_Q0), x)
    L2 = m[M_L] * m[M_L]
    return (L2 * (y[0] * n[0] + c_sum + m0), L2 * (y[0] * n[1] + m1), L2 * (y[0] * n[2] + m2),
            L2 * (y[1] * n[0] + m3), L2 * (y[1] * n[1] + c_sum + m4), L2 * (y[1] * n[2] + m5),
            L2 * (y[2] * n[0] + m6), L2 * (y[2] * n[1] + m7), L2 * (y[2] * n[2] + c_sum + m8))


# --- observer: gains (11) and the held-interval propagation ---------------------------
@kernel
def q_inverse(prm: Seq, Q: M9) -> M9:
    """``Q^-1`` where the gains use it (pole placement), else zeros (never computed)."""
    if prm[P_C1] != 0.0 or prm[P_C2] != 0.0 or prm[P_C3] != 0.0:
        return inv9(Q)
    return _Z9


@kernel
def gain_k(prm: Seq, j: int, Q: M9, Qi: M9) -> M9:
    """``A_j = alpha_j I + beta_j Q + c_j Q^-1`` (j = 0, 1, 2 for A1, A2, A3; eq. 11
    corrected, or pole placement)."""
    A = lin9(prm[P_AL1 + 2 * j], _I9, prm[P_BE1 + 2 * j], Q)
    c = prm[P_C1 + j]
    if c != 0.0:
        return lin9(1.0, A, c, Qi)
    return A


@kernel
def _apply_M(A1: M9, A2: M9, A3: M9, Q: M9, x: V3, y: V3, z: V3) -> tuple[V3, V3, V3]:
    """``M (x, y, z)`` with ``M = [[A1, -Q, 0], [A2, 0, I], [A3, 0, 0]]``."""
    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)


@kernel
def _horner(A1: M9, A2: M9, A3: M9, Q: M9, h: float, x: V3, y: V3, z: V3, k0: int
            ) -> tuple[V3, V3, V3]:
    """``(I + Mh/k0 (I + Mh/(k0+1) (I + ... (I + Mh/(k0+3)))) X`` (Taylor-4 in Horner
    form; ``k0 = 1`` gives ``expm(M h) X``, ``k0 = 2`` the integral's bracket)."""
    a, b, c = x, y, z
    for j in range(3, -1, -1):
        f = h / (k0 + j)
        da, db, dc = _apply_M(A1, A2, A3, Q, a, b, c)
        a, b, c = add(x, sc(f, da)), add(y, sc(f, db)), add(z, sc(f, dc))
    return a, b, c


@kernel
def propagate_k(x: Seq, ix: int, q: V3, Q: M9, A1: M9, A2: M9, A3: M9, u: V3, dt: float,
                out: Seq, io: int) -> bool:
    """Advance the filter ``x[ix:ix+18]`` (rows q1, q2, W1, W2, F1, F2) by ``dt`` with
    ``q``, ``Q``, ``u`` held (observer.py's module docstring): Taylor-4 of ``expm(M h)``
    and of its integral, ``n`` sub-steps with ``|M|_inf h <= SUBSTEP_NORM``; half 1
    ``(q1, W1, F1)`` has the input ``-(A1 q, A2 q, A3 q)``, half 2 ``(q2, W2, F2)``
    ``(0, 0, u)``. Writes ``out[io:io+18]``; False (and NaN there) when ``|M| dt`` is not
    finite or needs more than MAX_SUBSTEPS sub-steps."""
    norm = 0.0
    for r in range(3):
        s1 = 0.0
        s2 = 1.0
        s3 = 0.0
        for k in range(3):
            s1 += abs(A1[3 * r + k]) + abs(Q[3 * r + k])
            s2 += abs(A2[3 * r + k])
            s3 += abs(A3[3 * r + k])
        norm = max(norm, s1, s2, s3)
    if not norm * dt <= SUBSTEP_NORM * MAX_SUBSTEPS:  # also a NaN
        for k in range(18):
            out[io + k] = math.nan
        return False
    n_sub = max(1, int(math.ceil(norm * dt / SUBSTEP_NORM)))  # noqa: RUF046 (numba: float)
    h = dt / n_sub
    q1, q2, W1 = get3(x, ix), get3(x, ix + 3), get3(x, ix + 6)
    W2, F1, F2 = get3(x, ix + 9), get3(x, ix + 12), get3(x, ix + 15)
    # the inputs' integral over a sub-step: h (I + Mh/2 (...)) b
    Z3 = (0.0, 0.0, 0.0)
    g1a, g1b, g1c = _horner(A1, A2, A3, Q, h, sc(-1.0, mv(A1, q)), sc(-1.0, mv(A2, q)),
                            sc(-1.0, mv(A3, q)), 2)
    g2a, g2b, g2c = _horner(A1, A2, A3, Q, h, Z3, Z3, u, 2)
    for _ in range(n_sub):
        q1, W1, F1 = _horner(A1, A2, A3, Q, h, q1, W1, F1, 1)
        q1, W1, F1 = add(q1, sc(h, g1a)), add(W1, sc(h, g1b)), add(F1, sc(h, g1c))
        q2, W2, F2 = _horner(A1, A2, A3, Q, h, q2, W2, F2, 1)
        q2, W2, F2 = add(q2, sc(h, g2a)), add(W2, sc(h, g2b)), add(F2, sc(h, g2c))
    put3(out, io, q1)
    put3(out, io + 3, q2)
    put3(out, io + 6, W1)
    put3(out, io + 9, W2)
    put3(out, io + 12, F1)
    put3(out, io + 15, F2)
    return True


@kernel
def rodrigues_apply(phi: V3, v: V3) -> V3:
    """``exp(sk(phi)) v`` (series below 1e-4 rad, error < th^4/120)."""
    th2 = dot(phi, phi)
    th = math.sqrt(th2)
    if not math.isfinite(th):
        return (math.nan, math.nan, math.nan)
    if th < 1e-4:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / (th * th)
    pv = cross(phi, v)
    return add(v, add(sc(a, pv), sc(b, cross(phi, pv))))


@kernel
def outer(a: V3, b: V3) -> M9:
    """``a b^T``."""
    return (a[0] * b[0], a[0] * b[1], a[0] * b[2], a[1] * b[0], a[1] * b[1], a[1] * b[2],
            a[2] * b[0], a[2] * b[1], a[2] * b[2])


def pack_params(control: Any, coeffs: Any, limits: Any = None, projection: Any = None,
                yaw_gain_1_s: float = 0.0, yaw_sp_rad: float | None = None,
                max_prediction_s: float = 0.0, nominal_dt_s: float = 0.0,
                b_star_W: Any = (0.0, 0.0, 0.0), damping_filter_s: float = 0.0) -> Any:
    """The packed parameters (``P_*`` layout) of ``ControlGains``, ``GainCoefficients``
    and, for a whole step, ``Limits``, ``Projection`` and the yaw loop (plain Python:
    built once per LawParams)."""
    import numpy as np

    c, g = coeffs, control
    gains = (g.k1, g.k2, g.k3, g.kappa_rho, g.kappa_a, g.kappa0) if g is not None else (
        0.0,) * 6
    lim = (limits.rate_max_rad_s, limits.yaw_rate_max_rad_s, limits.thrust_min_N,
           limits.thrust_max_N, limits.thrust_rate_max_N_s) if limits is not None else (
        0.0,) * 5
    pr = (projection.rho_min, projection.rho_max, projection.a_min,
          projection.a_max) if projection is not None else (0.0,) * 4
    v = np.array([*gains, c.alpha1, c.beta1, c.alpha2, c.beta2, c.alpha3, c.beta3, c.c1, c.c2, c.c3,
                  *lim, *pr, yaw_gain_1_s, 0.0 if yaw_sp_rad is None else yaw_sp_rad,
                  0.0 if yaw_sp_rad is None else 1.0, max_prediction_s, nominal_dt_s,
                  damping_filter_s, *np.asarray(b_star_W, dtype=float)], dtype=np.float64)
    assert v.shape == (NP,)
    return v
