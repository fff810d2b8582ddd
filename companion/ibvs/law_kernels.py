"""The law's terms and one whole control step for one vehicle, as scalar kernels
(issue 14); the helpers, Lemma 3 and the observer's propagation are in
:mod:`companion.ibvs.kernels`, whose module docstring gives the packed layouts.

:func:`terms_k` is ``backstepping.law_terms`` (section 3, eqs. 24-40 and the appendix's
54-56 as re-derived in docs/derivation.md, ERRATA section 3); :func:`step_k` is
``law.step`` (its module docstring: zero-order hold, frame change, prediction,
saturation). :func:`compile_all` compiles the kernel modules: these, the features' and the
heading fix's (numba, when installed).

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
from typing import Any

import companion.ibvs.kernels as kn
from companion.ibvs.kernels import (
    BAD_ATTITUDE,
    BAD_COMMAND,
    BAD_FEATURES,
    BAD_GYRO,
    BAD_STIFF,
    M9,
    M_AGE,
    M_OMEGA,
    M_Q,
    M_QM,
    M_R,
    M_T,
    O_FHAT,
    O_OMEGA,
    O_SAT,
    O_STATE,
    O_STATUS,
    O_TERMS,
    O_TSEND,
    O_WHAT,
    P_AMAX,
    P_AMIN,
    P_BE1,
    P_BE2,
    P_BSTAR,
    P_C1,
    P_C2,
    P_DAMPTAU,
    P_HASYAW,
    P_K0,
    P_K1,
    P_K2,
    P_K3,
    P_KA,
    P_KR,
    P_MAXPRED,
    P_NOMDT,
    P_RATE,
    P_RHOMAX,
    P_RHOMIN,
    P_TDOT,
    P_TMAX,
    P_TMIN,
    P_YAWGAIN,
    P_YAWRATE,
    P_YAWSP,
    S_A,
    S_ADOT,
    S_M3F,
    S_M3V,
    S_OM,
    S_Q,
    S_QM,
    S_QSTAR,
    S_R,
    S_RHO,
    S_RHODOT,
    S_T,
    S_TDOT,
    S_TN,
    S_X,
    T_ADOT,
    T_BDELTA2,
    T_BDELTA3,
    T_DELTA1,
    T_DELTA2,
    T_DELTA3,
    T_EPS1,
    T_EPS2,
    T_F2D,
    T_M3,
    T_M3D,
    T_RHODOT,
    T_U,
    V3,
    Seq,
)
from companion.jit import KernelSet

KERNELS = KernelSet(globals())
kernel = KERNELS.kernel


def compile_all() -> bool:
    """Compile (or load from numba's cache) every kernel of the law and the features,
    once per process; True when compiled, False when the plain-Python functions are in
    use. The daemon's and a batch's calls get explicit signatures, so that they are
    compiled here and never inside a step; call it before the first time-critical step
    (``lawrun.SessionParams.from_config`` does)."""
    from companion.ibvs import feature_kernels as fk
    from companion.ibvs import heading_kernels as hk
    from companion.ibvs import tilt_kernels as tk

    if not kn.KERNELS.compile():
        return False
    from numba import types as nt

    v, m2, i8 = nt.float64[:], nt.float64[:, :], nt.int64
    f8 = nt.float64
    fk.KERNELS.compile({"features_k": nt.void(v, v, i8, v),
                        "features_batch_k": nt.void(m2, m2, i8, m2),
                        # the target's size (controller config), asked at the first tick
                        "area_k": f8(v, v, i8, i8, f8, f8, f8)})
    hk.KERNELS.compile({"heading_fix_k": nt.void(v, i8, f8, f8, v, v, f8, f8, v)})
    tk.KERNELS.compile({"attitude_fix_k": nt.void(v, i8, v, v, f8, f8, f8, v)})
    return KERNELS.compile({"step_k": nt.void(v, v, v, i8, v),
                            "step_batch_k": nt.void(m2, m2, v, i8, m2)})


def pack_measurement(t_s: float, age_s: float, R_WB: Any, f: Any, omega_B_rad_s: Any) -> Any:
    """The kernels' measurement layout (``M_*``, then the bearings and ``a_i``) of
    ``features.Features`` ``f`` and the attitude, gyro, time and frame age: (NM,) for one
    vehicle, (..., NM) for a batch (plain Python with numpy, not a kernel)."""
    import numpy as np

    p = np.asarray(f.p_B, dtype=float)
    batch = p.shape[:-2]
    if not batch:
        return np.concatenate(((t_s, age_s), np.ravel(R_WB), f.q, np.ravel(f.Q),
                               np.ravel(f.Q0), f.n_B, (f.L,), np.ravel(omega_B_rad_s),
                               p.ravel(), f.a_i))
    parts = [np.full(batch + (1,), t_s), np.full(batch + (1,), age_s),
             np.broadcast_to(R_WB, batch + (3, 3)).reshape(batch + (9,)), f.q,
             np.asarray(f.Q).reshape(batch + (9,)), np.asarray(f.Q0).reshape(batch + (9,)),
             f.n_B, np.asarray(f.L, dtype=float).reshape(batch + (1,)),
             np.broadcast_to(omega_B_rad_s, batch + (3,)), p.reshape(batch + (-1,)),
             f.a_i]
    return np.concatenate([np.broadcast_to(x, batch + np.shape(x)[-1:]) for x in parts],
                          axis=-1)


@kernel
def terms_k(m: Seq, n_marks: int, x: Seq, ix: int, q: V3, q_star: V3, rho: float,
            a: float, A1: M9, A2: M9, A3: M9, Qi: M9, prm: Seq, out: Seq,
            io: int, M3f_prev: M9, w_damp: float) -> None:
    """Every term of the adaptive backstepping law (backstepping.py's module docstring)
    from the measurement ``m`` (its ``Q`` and bearings), the filter ``x[ix:ix+18]``,
    the measurement ``q`` to use, ``q*``, ``rho^``, ``a^`` and the gains; writes the
    terms' layout at ``out[io:]``. The nonlinear damping of (38) takes ``M3d = M3_prev
    + w_damp (M3 - M3_prev)``, the low-passed ``M3`` (docs/derivation.md section 13;
    ``w_damp = 1``: this step's ``M3``, the paper's)."""
    Q = kn.get9(m, M_QM)
    k1, k2, kr = prm[P_K1], prm[P_K2], prm[P_KR]
    q1, q2, W1 = kn.get3(x, ix), kn.get3(x, ix + 3), kn.get3(x, ix + 6)
    W2, F1, F2 = kn.get3(x, ix + 9), kn.get3(x, ix + 12), kn.get3(x, ix + 15)
    b1 = k1 * prm[P_BE1] - prm[P_BE2]  # = alpha2 of the appendix
    B = kn.lin9(k1, A1, -1.0, A2)

    e = kn.sub(q, q1)
    delta1 = kn.sub(q, q_star)
    eps1 = kn.sub(W1, kn.sc(k1, kn.sub(q1, q_star)))  # (24)
    eps2 = kn.sub(W2, kn.sc(k1, q2))  # (24)
    delta2 = kn.add(eps2, kn.sc(rho, eps1))  # (27)
    s = kn.dot(delta1, kn.mv(Q, eps1))
    rho_dot = -kr * s  # (29)
    z = kn.sub(kn.sc(rho, e), q2)
    w = kn.add(kn.sc(rho, W1), W2)
    Qw = kn.mv(Q, w)
    Delta2 = kn.add(kn.add(kn.add(kn.sc(-kr * s, eps1), kn.mv(B, z)), kn.sc(k1, Qw)),
                   kn.sc(rho, F1))  # (54)
    F2d = kn.sub(kn.sub(kn.mv(Q, delta1), Delta2), kn.sc(k2, delta2))  # (33)
    delta3 = kn.sub(F2, F2d)  # (34)

    # eq. (37): d/dt F2^d = -sk F2^d + D0 + DW W ; Delta3 = A3 q2 - D0, M3 = -DW
    y_eps1 = kn.add(kn.add(kn.mv(B, e), F1), kn.sc(k1, kn.mv(Q, W1)))
    y_w = kn.add(kn.add(kn.sub(kn.sc(rho_dot, W1), kn.mv(A2, z)), kn.sc(rho, F1)), F2)
    D0 = kn.sc(-kr * kn.dot(delta1, kn.mv(Q, y_eps1)), eps1)
    D0 = kn.sub(D0, kn.sc(kr * s, y_eps1))
    D0 = kn.add(D0, kn.mv(B, kn.add(kn.add(kn.sc(rho_dot, e), kn.mv(A1, z)), Qw)))
    D0 = kn.add(D0, kn.sc(k1, kn.mv(Q, y_w)))
    D0 = kn.sub(kn.add(D0, kn.sc(rho_dot, F1)), kn.sc(rho, kn.mv(A3, e)))
    Delta3 = kn.add(kn.add(kn.mv(A3, q2), D0), kn.sc(k2, kn.add(Delta2, F2)))
    QQ = kn.mm(Q, Q)
    M1_d1 = kn.m1_k(m, n_marks, delta1)
    M1_c = kn.m1_k(m, n_marks, kn.add(kn.sc(b1, z), kn.sc(k1, w)))
    row = kn.sub(kn.mtv(M1_d1, eps1), kn.mv(QQ, eps1))  # eps1^T (M1(d1) - Q^2)
    M3 = kn.lin9(1.0, QQ, -rho, kn.mm(B, Q))
    M3 = kn.lin9(1.0, kn.lin9(1.0, M3, 1.0, M1_c), -1.0, M1_d1)
    M3 = kn.lin9(1.0, M3, -kr, kn.outer(eps1, row))
    cB = k1 * prm[P_C1] - prm[P_C2]  # Q^-1 part of B (pole-placement observer gains)
    if cB != 0.0:
        # d(Q^-1 z)/dt contains -Q^-1 M1(Q^-1 z) W
        M3 = kn.lin9(1.0, M3, -cB, kn.mm(Qi, kn.m1_k(m, n_marks, kn.mv(Qi, z))))

    M3T_d3 = kn.mtv(M3, delta3)
    # the damping's M3, low-passed: its noise, correlated with delta3's (both follow
    # this frame's bearings), would bias the damping's mean by O(noise^2)
    M3d, M3dT_d3 = M3, M3T_d3
    if w_damp < 1.0:
        M3d = kn.lin9(1.0 - w_damp, M3f_prev, w_damp, M3)
        M3dT_d3 = kn.mtv(M3d, delta3)
    u = kn.sub(kn.sc(-1.0, delta2), kn.sc(prm[P_K3], delta3))
    u = kn.sub(u, Delta3)
    u = kn.sub(u, kn.mv(M3, kn.add(W1, kn.sc(a, W2))))
    u = kn.sub(u, kn.sc(prm[P_K0], kn.mv(M3d, M3dT_d3)))  # (38)
    kn.put3(out, io + T_DELTA1, delta1)
    kn.put3(out, io + T_EPS1, eps1)
    kn.put3(out, io + T_EPS2, eps2)
    kn.put3(out, io + T_DELTA2, delta2)
    kn.put3(out, io + T_BDELTA2, Delta2)
    kn.put3(out, io + T_F2D, F2d)
    kn.put3(out, io + T_DELTA3, delta3)
    kn.put3(out, io + T_BDELTA3, Delta3)
    kn.put9(out, io + T_M3, M3)
    kn.put9(out, io + T_M3D, M3d)
    kn.put3(out, io + T_U, u)
    out[io + T_RHODOT] = rho_dot
    out[io + T_ADOT] = prm[P_KA] * kn.dot(M3T_d3, W2)  # (39), sign per ERRATA


@kernel
def predict_k(q: V3, Q: M9, x: Seq, ix: int, a: float, tau: float) -> V3:
    """The measurement ``q`` of a frame captured ``tau`` ago, predicted to now
    (docs/derivation.md section 9): ``q - Q (tau W^ - tau^2/2 F^)`` with ``W^ = W1 + a
    W2``, ``F^ = F1 + a F2`` of the filter ``x[ix:ix+18]``; ``tau = 0`` gives ``q``."""
    if not tau > 0.0:
        return q
    c = 0.5 * tau * tau
    d = kn.add(kn.add(kn.sc(tau, kn.get3(x, ix + 6)), kn.sc(tau * a, kn.get3(x, ix + 9))),
              kn.add(kn.sc(-c, kn.get3(x, ix + 12)), kn.sc(-c * a, kn.get3(x, ix + 15))))
    return kn.sub(q, kn.mv(Q, d))


@kernel
def step_k(st: Seq, m: Seq, prm: Seq, n_marks: int, out: Seq) -> None:
    """One control step (law.step): ``st`` the previous state, ``m`` the measurement;
    writes the step's output layout to ``out`` (status bits first)."""
    status = 0
    if not kn.finite(m, M_R, 9):
        status |= BAD_ATTITUDE
    if not (kn.finite(m, M_Q, 3) and kn.finite(m, M_QM, 9)):
        status |= BAD_FEATURES
    if not kn.finite(m, M_OMEGA, 3):
        status |= BAD_GYRO
    k1, kr = prm[P_K1], prm[P_KR]
    Tmin, Tmax = prm[P_TMIN], prm[P_TMAX]
    R = kn.get9(m, M_R)
    ox = O_STATE + S_X
    dt = m[M_T] - st[S_T]
    if dt > 0.0:
        # advance over [t_prev, t] with the previous measurement and the applied input
        # held, in the previous body frame
        Qp, qp, qsp = kn.get9(st, S_QM), kn.get3(st, S_Q), kn.get3(st, S_QSTAR)
        Qpi = kn.q_inverse(prm, Qp)
        A1p, A2p, A3p = kn.gain_k(prm, 0, Qp, Qpi), kn.gain_k(prm, 1, Qp, Qpi), kn.gain_k(
            prm, 2, Qp, Qpi)
        om = kn.get3(st, S_OM)
        T0, Tdot0 = st[S_TN], st[S_TDOT]
        # the input really applied (eq. 5): held rates, thrust at the ramp's midpoint,
        # turning with the body (observer.held_body_input)
        Tm = T0 + 0.5 * dt * Tdot0
        u = kn.rodrigues_apply(kn.sc(0.5 * dt, om), kn.u_of_rates(om[0], om[1], Tm, Tdot0))
        if not kn.propagate_k(st, S_X, qp, Qp, A1p, A2p, A3p, u, dt, out, ox):
            status |= BAD_STIFF
        # rho^: Heun (trapezoid) with delta1 held, eps1 at both ends (eq. 29)
        eps1_end = kn.sub(kn.get3(out, ox + 6), kn.sc(k1, kn.sub(kn.get3(out, ox), qsp)))
        rde = -kr * kn.dot(kn.sub(qp, qsp), kn.mv(Qp, eps1_end))
        if st[S_RHODOT] == 0.0:
            rde = 0.0  # frozen stays frozen
        rho = kn.clip(st[S_RHO] + 0.5 * dt * (st[S_RHODOT] + rde), prm[P_RHOMIN],
                     prm[P_RHOMAX])
        a = kn.clip(st[S_A] + dt * st[S_ADOT], prm[P_AMIN], prm[P_AMAX])  # (39): Euler
        T = kn.clip(T0 + dt * Tdot0, Tmin, Tmax)
        Rrel = kn.mtm(R, kn.get9(st, S_R))  # v_new = R^T R_prev v
        for j in range(6):
            kn.put3(out, ox + 3 * j, kn.mv(Rrel, kn.get3(out, ox + 3 * j)))
        # the damping's M3 too: M_new = Rrel M Rrel^T
        M3f = kn.mmt(kn.mm(Rrel, kn.get9(st, S_M3F)), Rrel)
    else:
        for j in range(18):
            out[ox + j] = st[S_X + j]
        rho, a, T = st[S_RHO], st[S_A], st[S_TN]
        M3f = kn.get9(st, S_M3F)
    # a delayed frame's measurement, predicted to t (docs/derivation.md section 9)
    age = m[M_AGE]
    tau = min(max(age, 0.0), prm[P_MAXPRED]) if math.isfinite(age) else 0.0
    Q = kn.get9(m, M_QM)
    q = predict_k(kn.get3(m, M_Q), Q, out, ox, a, tau)
    q_star = kn.mtv(R, kn.get3(prm, P_BSTAR))
    Qi = kn.q_inverse(prm, Q)
    # the damping's low-pass (time constant P_DAMPTAU; none: this step's M3), from
    # this step's M3 at the first step
    tau_d = prm[P_DAMPTAU]
    w_damp = 1.0
    if tau_d > 0.0 and st[S_M3V] != 0.0:
        w_damp = min(1.0, max(dt, 0.0) / tau_d)
    terms_k(m, n_marks, out, ox, q, q_star, rho, a, kn.gain_k(prm, 0, Q, Qi),
            kn.gain_k(prm, 1, Q, Qi), kn.gain_k(prm, 2, Q, Qi), Qi, prm, out, O_TERMS,
            M3f, w_damp)

    # input mapping (inverse of eq. 5) and saturation (the rate pair scaled together)
    u = kn.get3(out, O_TERMS + T_U)
    o1, o2, td = kn.rates_of_u(u, T)
    rmax, tdmax = prm[P_RATE], prm[P_TDOT]
    nrm = math.hypot(o1, o2)
    sat = nrm > rmax
    if sat:
        o1, o2 = o1 * rmax / nrm, o2 * rmax / nrm
    if abs(td) > tdmax:
        td, sat = math.copysign(tdmax, td), True
    if (Tmax <= T and td > 0.0) or (Tmin >= T and td < 0.0):
        td, sat = 0.0, True
    o3 = 0.0
    if prm[P_HASYAW] != 0.0:
        err = (prm[P_YAWSP] - math.atan2(R[3], R[0]) + math.pi) % (2.0 * math.pi) - math.pi
        o3 = kn.clip(prm[P_YAWGAIN] * err, -prm[P_YAWRATE], prm[P_YAWRATE])
    if not (math.isfinite(o1) and math.isfinite(o2) and math.isfinite(o3)
            and math.isfinite(T) and kn.finite(out, O_TERMS + T_U, 3)):
        status |= BAD_COMMAND

    so = O_STATE
    out[so + S_T] = m[M_T]
    kn.put9(out, so + S_R, R)
    out[so + S_RHO] = rho
    out[so + S_A] = a
    out[so + S_TN] = T
    kn.put3(out, so + S_Q, q)
    kn.put9(out, so + S_QM, Q)
    kn.put3(out, so + S_QSTAR, q_star)
    kn.put3(out, so + S_OM, (o1, o2, o3))
    kn.put9(out, so + S_M3F, kn.get9(out, O_TERMS + T_M3D))
    out[so + S_M3V] = 1.0
    out[so + S_TDOT] = td
    # the adaptation is frozen (zero) while a command saturates
    out[so + S_RHODOT] = 0.0 if sat else out[O_TERMS + T_RHODOT]
    out[so + S_ADOT] = 0.0 if sat else out[O_TERMS + T_ADOT]
    kn.put3(out, O_OMEGA, (o1, o2, o3))
    # the autopilot holds the thrust until the next setpoint while T ramps: the ramp's
    # midpoint over the coming period (law.step)
    out[O_TSEND] = kn.clip(T + 0.5 * prm[P_NOMDT] * td, Tmin, Tmax)
    out[O_SAT] = 1.0 if sat else 0.0
    kn.put3(out, O_WHAT, kn.add(kn.get3(out, ox + 6), kn.sc(a, kn.get3(out, ox + 9))))
    kn.put3(out, O_FHAT, kn.add(kn.get3(out, ox + 12), kn.sc(a, kn.get3(out, ox + 15))))
    out[O_STATUS] = float(status)


@kernel
def step_batch_k(st: Seq, m: Seq, prm: Seq, n_marks: int, out: Seq) -> None:
    """:func:`step_k` for each row of ``st``, ``m`` and ``out`` (a batch)."""
    for b in range(len(out)):
        step_k(st[b], m[b], prm, n_marks, out[b])
