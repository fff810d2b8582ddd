"""A naive numpy implementation of the features and of one observer + law step: the
reference of benchmarks/bench_law_step.py's speed ratios (issue 14) and an independent
check of the product's kernels (tests/test_law_kernels.py).

It computes the same step as ``companion.ibvs.law.step`` another way:

- features with numpy over the marks, ``lambda_min`` from ``numpy.linalg.eigvalsh``;
- the observer's propagation with the dense 9x9 matrix ``M`` and its Taylor-4
  exponential (observer.py's module docstring);
- the law's ``Delta3`` and ``M3`` by **numerical Jacobians**: ``F2^d`` (eqs. 54, 33) is
  differentiated by central differences along the dynamics (the bearings move as
  ``dp_i/dt = -L a_i pi_i W`` with ``Omega = 0``, the filter by eqs. 10a-f,
  ``rho^`` by eq. 29), once with ``W = 0`` (``D0``) and once per unit ``W`` (``DW``);
  then ``Delta3 = A3 q2 - D0`` and ``M3 = -DW`` (eq. 37), instead of the closed forms
  of docs/derivation.md. The input (38), the adaptation (39), the saturation and the
  yaw loop follow.

Not part of the product: nothing imports it but the benchmark and the test.
"""

from __future__ import annotations

import math

import numpy as np

from companion.ibvs.law import LawParams
from companion.ibvs.observer import FilterState, filter_derivative

EYE3 = np.eye(3)
FD_H = 1e-5  # central-difference step [s]: truncation ~h^2, round-off ~1e-16 / h


def features(p: np.ndarray, n: np.ndarray) -> dict:
    """a_i, L, q, Q0, Q and lambda_min of bearings ``p`` (N, 3) and normal ``n``."""
    a = p @ n
    pbar = p / a[:, None]
    r = pbar - pbar.mean(axis=0)
    e1 = r[np.argmax((r * r).sum(axis=1))]
    e1 = e1 - n * (n @ e1)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    x, y = r @ e1, r @ e2
    o = np.argsort(np.arctan2(y, x))
    x, y = x[o], y[o]
    S = 0.5 * abs(np.sum(x * np.roll(y, -1) - y * np.roll(x, -1)))
    L = math.sqrt(S)
    q = p.sum(axis=0) - n * math.log(L)
    Q0 = sum(ai * (EYE3 - np.outer(pi, pi)) for ai, pi in zip(a, p, strict=True)) + np.outer(n, n)
    Q = L * Q0
    return {"p": p, "n": n, "a": a, "L": L, "q": q, "Q0": Q0, "Q": Q,
            "lam": float(np.linalg.eigvalsh(Q)[0])}


def gains(p: LawParams, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = p.coeffs
    Qi = np.linalg.inv(Q) if c.uses_Q_inverse else np.zeros((3, 3))
    return (c.alpha1 * EYE3 + c.beta1 * Q + c.c1 * Qi, c.alpha2 * EYE3 + c.beta2 * Q + c.c2 * Qi,
            c.alpha3 * EYE3 + c.beta3 * Q + c.c3 * Qi)


def F2d(p: LawParams, f: dict, x: np.ndarray, rho: float, q: np.ndarray,
        q_star: np.ndarray) -> tuple[np.ndarray, ...]:
    """``F2^d`` (33) and the first-level terms, from the features, filter and rho^."""
    g = p.control
    A1, A2, _A3 = gains(p, f["Q"])
    Q = f["Q"]
    q1, q2, W1, W2, F1 = x[0], x[1], x[2], x[3], x[4]
    B = g.k1 * A1 - A2
    delta1 = q - q_star
    eps1 = W1 - g.k1 * (q1 - q_star)
    delta2 = W2 - g.k1 * q2 + rho * eps1
    s = delta1 @ Q @ eps1
    z = rho * (q - q1) - q2
    Delta2 = -g.kappa_rho * s * eps1 + B @ z + g.k1 * Q @ (rho * W1 + W2) + rho * F1
    return -Delta2 + Q @ delta1 - g.k2 * delta2, delta1, eps1, delta2, -g.kappa_rho * s


def law_u(p: LawParams, f: dict, x: np.ndarray, rho: float, a_hat: float,
          q_star: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray]:
    """``u`` (38), ``rho_dot`` (29), ``a_dot`` (39) and ``M3``, with ``Delta3`` and
    ``M3`` from numerical Jacobians of ``F2^d`` along the dynamics (module docstring)."""
    g = p.control
    F2d0, _d1, _e1, delta2, rho_dot = F2d(p, f, x, rho, f["q"], q_star)
    A = gains(p, f["Q"])
    dx = filter_derivative(FilterState(x), f["q"], f["Q"], A, np.zeros(3), np.zeros(3)).x
    pin = EYE3[None] - f["p"][:, :, None] * f["p"][:, None, :]  # pi_i

    def rate(W: np.ndarray) -> np.ndarray:
        dp = -f["L"] * f["a"][:, None] * np.einsum("ijk,k->ij", pin, W)
        out = []
        for h in (FD_H, -FD_H):
            pp = f["p"] + h * dp
            pp /= np.linalg.norm(pp, axis=1, keepdims=True)
            fh = features(pp, f["n"])
            out.append(F2d(p, fh, x + h * dx, rho + h * rho_dot, fh["q"], q_star)[0])
        return (out[0] - out[1]) / (2.0 * FD_H)

    D0 = rate(np.zeros(3))
    DW = np.stack([rate(EYE3[j]) - D0 for j in range(3)], axis=1)
    Delta3 = A[2] @ x[1] - D0
    M3 = -DW
    delta3 = x[5] - F2d0
    W_hat = x[2] + a_hat * x[3]
    u = -delta2 - g.k3 * delta3 - Delta3 - M3 @ W_hat - g.kappa0 * M3 @ (M3.T @ delta3)
    return u, rho_dot, g.kappa_a * (M3.T @ delta3) @ x[3], M3


def propagate(x: np.ndarray, q: np.ndarray, Q: np.ndarray, A: tuple, u: np.ndarray,
              dt: float) -> np.ndarray:
    """The filter over ``dt`` with q, Q, u held: dense ``M``, Taylor-4 of ``expm``."""
    M = np.zeros((9, 9))
    M[0:3, 0:3], M[0:3, 3:6], M[3:6, 0:3], M[3:6, 6:9], M[6:9, 0:3] = A[0], -Q, A[1], EYE3, A[2]
    n_sub = max(1, math.ceil(np.abs(M).sum(axis=1).max() * dt / 0.25))
    h = dt / n_sub
    Mh, I9 = M * h, np.eye(9)
    Phi = I9 + Mh @ (I9 + Mh @ (I9 + Mh @ (I9 + Mh / 4) / 3) / 2)
    Gam = h * (I9 + Mh @ (I9 + Mh @ (I9 + Mh @ (I9 + Mh / 5) / 4) / 3) / 2)
    X = np.stack([x[0::2].ravel(), x[1::2].ravel()], axis=1)
    G = Gam @ np.stack([-np.concatenate([A[0] @ q, A[1] @ q, A[2] @ q]),
                        np.concatenate([np.zeros(6), u])], axis=1)
    for _ in range(n_sub):
        X = Phi @ X + G
    out = np.empty((6, 3))
    out[0::2], out[1::2] = X[:, 0].reshape(3, 3), X[:, 1].reshape(3, 3)
    return out


def step(p: LawParams, st: dict, t_s: float, f: dict, R: np.ndarray) -> tuple[dict, dict]:
    """law.step the naive way; ``st`` holds t, R, x (6, 3), rho, a, T, q, Q, q_star,
    omega, T_dot, rho_dot, a_dot. Returns (new state, outputs)."""
    g, lim, pr = p.control, p.limits, p.projection
    dt = t_s - st["t"]
    x, rho, a, T = st["x"], st["rho"], st["a"], st["T"]
    if dt > 0.0:
        om, Tdot = st["omega"], st["T_dot"]
        Tm = T + 0.5 * dt * Tdot
        u = np.array([-om[1] * Tm, om[0] * Tm, -Tdot])
        phi = 0.5 * dt * om
        th = np.linalg.norm(phi)
        K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
        if th > 1e-12:
            K = K / th
            u = (EYE3 + math.sin(th) * K + (1 - math.cos(th)) * K @ K) @ u
        Qp = st["Q"]
        x = propagate(x, st["q"], Qp, gains(p, Qp), u, dt)
        eps1_end = x[2] - g.k1 * (x[0] - st["q_star"])
        rde = -g.kappa_rho * (st["q"] - st["q_star"]) @ Qp @ eps1_end if st["rho_dot"] else 0.0
        rho = min(max(rho + 0.5 * dt * (st["rho_dot"] + rde), pr.rho_min), pr.rho_max)
        a = min(max(a + dt * st["a_dot"], pr.a_min), pr.a_max)
        T = min(max(T + dt * Tdot, lim.thrust_min_N), lim.thrust_max_N)
        x = x @ (R.T @ st["R"]).T
    q_star = R.T @ p.b_star_W
    uu, rho_dot, a_dot, _M3 = law_u(p, f, x, rho, a, q_star)
    o1, o2, td = uu[1] / T, -uu[0] / T, -uu[2]
    n = math.hypot(o1, o2)
    sat = n > lim.rate_max_rad_s
    if sat:
        o1, o2 = o1 * lim.rate_max_rad_s / n, o2 * lim.rate_max_rad_s / n
    if abs(td) > lim.thrust_rate_max_N_s:
        td, sat = math.copysign(lim.thrust_rate_max_N_s, td), True
    if (lim.thrust_max_N <= T and td > 0) or (lim.thrust_min_N >= T and td < 0):
        td, sat = 0.0, True
    o3 = 0.0
    if p.yaw_sp_rad is not None:
        err = (p.yaw_sp_rad - math.atan2(R[1, 0], R[0, 0]) + math.pi) % (2 * math.pi) - math.pi
        o3 = min(max(p.yaw_gain_1_s * err, -lim.yaw_rate_max_rad_s), lim.yaw_rate_max_rad_s)
    omega = np.array([o1, o2, o3])
    new = {"t": t_s, "R": R, "x": x, "rho": rho, "a": a, "T": T, "q": f["q"], "Q": f["Q"],
           "q_star": q_star, "omega": omega, "T_dot": td,
           "rho_dot": 0.0 if sat else rho_dot, "a_dot": 0.0 if sat else a_dot}
    T_send = min(max(T + 0.5 * p.nominal_dt_s * td, lim.thrust_min_N), lim.thrust_max_N)
    return new, {"omega": omega, "T_send": T_send, "u": uu, "sat": sat}
