"""The image's attitude fix as a scalar kernel (``tilt.attitude_fix`` is a thin wrapper):
the plane's homography ``R^T p_i ~ ... `` solved for the whole rotation by Gauss-Newton.

For marks on the plane of normal ``eta`` matched to the desired world-frame bearings
``b_i`` (``a_i = eta^T b_i``), the body bearings obey ``p_i ~ R^T (b_i + a_i tau)`` with
``R = R_WB`` and ``tau = (xi* - xi) / d*`` (heading.py's docstring). The angular residual
``r_i = p_i x c_i / |c_i|``, ``c_i = R^T (b_i + a_i tau)``, is zero at the true
``(R, tau)`` whatever the target's size (normalised by ``|c_i|``: the homogeneous form
alone would be smaller for a camera nearer the marks). Linearised at ``(R_c, tau_c)``
with ``R = R_c exp([delta]x)`` and ``tau = tau_c + R_c du`` (``dc = c x delta + a du``):

    r_i ~ p_i x c^_i + [p_i]x [c_i]x delta / |c_i| + a_i [p_i]x (I - c^_i c^_i^T) du / |c_i|

a linear least-squares problem in ``x = (delta, du)``, 6 unknowns, two independent
equations per mark (N >= 4 marks). Its normal equations are solved by Gaussian
elimination with partial pivoting; at most ``ITERATIONS`` steps from the start (the
frame's attitude with this image's heading, within degrees) converge quadratically to
rounding (a step below 1e-11 ends them: from the frame's start, 2-3 steps). The start's
``tau`` is the linear least-squares one at the start's rotation (the unnormalised
residuals are linear in it). A pivot below ``PIVOT_REL`` of the matrix's trace is
a degenerate image (collinear marks, fewer than 4); a mark behind the camera at the end
(``p_i . c_i <= 0``) rejects the fix.

Packed output (``A_*``): ok (1 / 0), then ``R_WB`` row-major.

Pure: no I/O, no clocks; compiled with numba when installed (``companion.jit``).
"""

from __future__ import annotations

import math

import companion.ibvs.kernels as kn
from companion.ibvs.kernels import Seq
from companion.jit import KernelSet

KERNELS = KernelSet(globals())
kernel = KERNELS.kernel

A_OK, A_R = 0, 1
NA = 10
ITERATIONS = 12
PIVOT_REL = 1e-13


@kernel
def attitude_fix_k(p: Seq, n: int, b: Seq, eta: Seq, roll0: float, pitch0: float,
                   yaw0: float, out: Seq) -> None:
    """The attitude of ``n`` body bearings ``p`` (3 n flat) matched to the desired
    bearings ``b`` (3 n flat, the same order) of marks on the plane of normal ``eta``,
    from the start ``R_WB = Rz(yaw0) Ry(pitch0) Rx(roll0)``; ``out`` (NA) as the module
    docstring."""
    cr, sr = math.cos(roll0), math.sin(roll0)
    cp, sp = math.cos(pitch0), math.sin(pitch0)
    cy, sy = math.cos(yaw0), math.sin(yaw0)
    R = [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
         sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
         -sp, cp * sr, cp * cr]
    tau = [0.0, 0.0, 0.0]
    a = [eta[0] * b[3 * i] + eta[1] * b[3 * i + 1] + eta[2] * b[3 * i + 2] for i in range(n)]
    N = [0.0] * 36
    g = [0.0] * 6
    J = [0.0] * 18
    c = [0.0, 0.0, 0.0]
    out[A_OK] = 0.0
    # the start's tau: the residuals p_i x R0^T (b_i + a_i tau) are linear in it
    # (unnormalised): 3x3 normal equations, the rotation held at the start
    M = [0.0] * 9
    y = [0.0, 0.0, 0.0]
    for i in range(n):
        q = [0.0, 0.0, 0.0]  # R0 p_i (world frame): p x R^T v = R^T ((R p) x v)
        for r in range(3):
            q[r] = R[3 * r] * p[3 * i] + R[3 * r + 1] * p[3 * i + 1] + R[3 * r + 2] * p[3 * i + 2]
        bb = (b[3 * i], b[3 * i + 1], b[3 * i + 2])
        # (q x b) + a (q x tau) = 0  ->  a [q]x tau = -(q x b)
        Q = (0.0, -q[2], q[1], q[2], 0.0, -q[0], -q[1], q[0], 0.0)
        qb = (q[1] * bb[2] - q[2] * bb[1], q[2] * bb[0] - q[0] * bb[2],
              q[0] * bb[1] - q[1] * bb[0])
        for u in range(3):
            for v in range(3):
                acc = 0.0
                for r in range(3):
                    acc += Q[3 * r + u] * Q[3 * r + v]
                M[3 * u + v] += a[i] * a[i] * acc
            acc = 0.0
            for r in range(3):
                acc += Q[3 * r + u] * qb[r]
            y[u] -= a[i] * acc
    det = (M[0] * (M[4] * M[8] - M[5] * M[7]) - M[1] * (M[3] * M[8] - M[5] * M[6])
           + M[2] * (M[3] * M[7] - M[4] * M[6]))
    if not abs(det) > 1e-300:
        return
    for u in range(3):  # Cramer's rule
        Mu = [M[k] for k in range(9)]
        for r in range(3):
            Mu[3 * r + u] = y[r]
        tau[u] = (Mu[0] * (Mu[4] * Mu[8] - Mu[5] * Mu[7]) - Mu[1] * (Mu[3] * Mu[8] - Mu[5] * Mu[6])
                  + Mu[2] * (Mu[3] * Mu[7] - Mu[4] * Mu[6])) / det
    for _it in range(ITERATIONS):
        for k in range(36):
            N[k] = 0.0
        for k in range(6):
            g[k] = 0.0
        for i in range(n):
            w0 = b[3 * i] + a[i] * tau[0]
            w1 = b[3 * i + 1] + a[i] * tau[1]
            w2 = b[3 * i + 2] + a[i] * tau[2]
            for r in range(3):  # c = R^T w
                c[r] = R[r] * w0 + R[3 + r] * w1 + R[6 + r] * w2
            p0, p1, p2 = p[3 * i], p[3 * i + 1], p[3 * i + 2]
            cn = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
            if not cn > 0.0:
                return
            h0, h1, h2 = c[0] / cn, c[1] / cn, c[2] / cn  # c^
            r0 = (p1 * h2 - p2 * h1, p2 * h0 - p0 * h2, p0 * h1 - p1 * h0)
            # [p]x [c]x / |c| = (c p^T - (p . c) I) / |c|
            pc = p0 * h0 + p1 * h1 + p2 * h2
            P = (p0, p1, p2)
            H = (h0, h1, h2)
            for r in range(3):
                for k in range(3):
                    J[6 * r + k] = H[r] * P[k] - (pc if r == k else 0.0)
            # a [p]x (I - c^ c^^T) / |c|: [p]x times the projector, column by column
            for k in range(3):
                q0 = (1.0 if k == 0 else 0.0) - h0 * H[k]
                q1 = (1.0 if k == 1 else 0.0) - h1 * H[k]
                q2 = (1.0 if k == 2 else 0.0) - h2 * H[k]
                s_a = a[i] / cn
                J[3 + k] = s_a * (p1 * q2 - p2 * q1)
                J[9 + k] = s_a * (p2 * q0 - p0 * q2)
                J[15 + k] = s_a * (p0 * q1 - p1 * q0)
            for u in range(6):
                for v in range(u, 6):
                    N[6 * u + v] += J[u] * J[v] + J[6 + u] * J[6 + v] + J[12 + u] * J[12 + v]
                g[u] -= J[u] * r0[0] + J[6 + u] * r0[1] + J[12 + u] * r0[2]
        for u in range(6):
            for v in range(u):
                N[6 * u + v] = N[6 * v + u]
        if not kn.solve_k(N, g, 6, 1, PIVOT_REL):
            return
        step = 0.0
        for k in range(6):
            step += g[k] * g[k]
        # R <- R exp([delta]x) (Rodrigues), tau <- tau + R_old du
        d0, d1, d2 = g[0], g[1], g[2]
        th = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if th < 1e-12:
            s_, c_ = 1.0, 0.5
        else:
            s_, c_ = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
        K = (0.0, -d2, d1, d2, 0.0, -d0, -d1, d0, 0.0)
        E = [0.0] * 9
        for r in range(3):
            for k in range(3):
                kk = 0.0
                for m in range(3):
                    kk += K[3 * r + m] * K[3 * m + k]
                E[3 * r + k] = (1.0 if r == k else 0.0) + s_ * K[3 * r + k] + c_ * kk
        for r in range(3):
            tau[r] += R[3 * r] * g[3] + R[3 * r + 1] * g[4] + R[3 * r + 2] * g[5]
        Rn = [0.0] * 9
        for r in range(3):
            for k in range(3):
                Rn[3 * r + k] = R[3 * r] * E[k] + R[3 * r + 1] * E[3 + k] + R[3 * r + 2] * E[6 + k]
        for k in range(9):
            R[k] = Rn[k]
        if step < 1e-22:  # converged: a step below 1e-11 rad
            break
    for i in range(n):  # every mark in front of the camera
        w0 = b[3 * i] + a[i] * tau[0]
        w1 = b[3 * i + 1] + a[i] * tau[1]
        w2 = b[3 * i + 2] + a[i] * tau[2]
        pc = 0.0
        for r in range(3):
            pc += p[3 * i + r] * (R[r] * w0 + R[3 + r] * w1 + R[6 + r] * w2)
        if not pc > 0.0:
            return
    out[A_OK] = 1.0
    for k in range(9):
        out[A_R + k] = R[k]
