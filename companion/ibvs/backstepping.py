"""Adaptive backstepping with nonlinear damping: the paper's section 3 (eqs. 21-40) and
the appendix (eqs. 54-56), as corrected in ERRATA.md section 3.

Given the features, the filter states and the adaptive estimates ``rho^`` (of
``rho = 1/a``) and ``a^``, this computes every term of the law:

- ``delta1 = q - q*`` (sec. 1), ``eps1 = W1 - k1 (q1 - q*)``, ``eps2 = W2 - k1 q2`` (24)
- ``delta2 = eps2 + rho^ eps1`` (27), ``drho^/dt = -kappa_rho delta1^T Q eps1`` (29)
- ``Delta2`` (54, right as printed), ``F2^d = -Delta2 + Q delta1 - k2 delta2`` (33),
  ``delta3 = F2 - F2^d`` (34)
- ``Delta3`` and ``M3`` of eq. (37) ``dd3/dt = -sk(Omega) d3 + Delta3 + M3 W + u``,
  re-derived (docs/derivation.md): the printed (55)/(56) have sign errors and missing
  terms (ERRATA section 3). With ``z = rho^ (q - q1) - q2``, ``w = rho^ W1 + W2``,
  ``B = k1 A1 - A2 = b0 I + alpha2 Q`` (``alpha2`` of the appendix),
  ``s = delta1^T Q eps1``, ``y_eps1 = B (q - q1) + F1 + k1 Q W1``:

  ``M3 = Q^2 - rho^ B Q + M1(alpha2 z + k1 w - delta1)
  - kappa_rho eps1 (eps1^T M1(delta1) - eps1^T Q^2)``

  ``Delta3 = A3 q2 + k2 (Delta2 + F2) - kappa_rho (delta1^T Q y_eps1) eps1
  - kappa_rho s y_eps1 + B (rho_dot e + A1 z + Q w) + k1 Q (rho_dot W1 - A2 z
  + rho^ F1 + F2) + rho_dot F1 - rho^ A3 (q - q1)``

- ``u = -delta2 - k3 delta3 - Delta3 - M3 (W1 + a^ W2) - kappa0 M3 M3^T delta3`` (38,
  with the ERRATA's ``M3 M3^T`` damping term)
- ``da^/dt = +kappa_a delta3^T M3 W2`` (39, ERRATA: the printed minus does not cancel).

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.ibvs.features import M1, Features, mv
from companion.ibvs.observer import FilterState, GainCoefficients

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ControlGains:
    """Backstepping gains: ``k1, k2, k3`` (eqs. 23, 33, 38), ``kappa_rho`` (29),
    ``kappa_a`` (39) and ``kappa0`` (nonlinear damping, 38)."""

    k1: float
    k2: float
    k3: float
    kappa_rho: float
    kappa_a: float
    kappa0: float

    def __post_init__(self) -> None:
        for k in ("k1", "k2", "k3", "kappa0"):
            if not getattr(self, k) > 0.0:
                raise ValueError(f"{k} = {getattr(self, k)} must be > 0")
        if self.kappa_rho < 0.0 or self.kappa_a < 0.0:
            raise ValueError("kappa_rho and kappa_a must be >= 0 (0 disables adaptation)")


@dataclass(frozen=True)
class LawTerms:
    """Every intermediate of the law at one instant (body frame)."""

    delta1: Array
    eps1: Array
    eps2: Array
    delta2: Array
    Delta2: Array
    F2d: Array
    delta3: Array
    Delta3: Array
    M3: Array
    u: Array  # (3,) eq. (38) [N/s]
    rho_dot: Array | float  # eq. (29)
    a_dot: Array | float  # eq. (39) corrected


def law_terms(
    f: Features,
    st: FilterState,
    q_star: Array,
    rho_hat: float,
    a_hat: float,
    A: tuple[Array, Array, Array],
    c: GainCoefficients,
    g: ControlGains,
    Q_inv: Array | None = None,
    q: Array | None = None,
) -> LawTerms:
    """All terms of the adaptive backstepping law (see the module docstring). Vectors
    are (..., 3), matrices (..., 3, 3) and ``rho_hat``, ``a_hat`` scalars or (...).
    ``q``: the measurement to use instead of ``f.q`` (a delayed frame's, predicted to
    now: companion.ibvs.law.predicted_q)."""
    A1, A2, A3 = A
    Q = f.Q
    q = f.q if q is None else q
    k1, k2, kr = g.k1, g.k2, g.kappa_rho
    q1, q2, W1, W2, F1, F2 = st.q1, st.q2, st.W1, st.W2, st.F1, st.F2
    rho = np.asarray(rho_hat, dtype=float)[..., None]  # broadcasts against vectors
    b1 = k1 * c.beta1 - c.beta2  # = alpha2 of the appendix
    B = k1 * A1 - A2

    e = q - q1
    delta1 = q - q_star
    eps1 = W1 - k1 * (q1 - q_star)  # (24)
    eps2 = W2 - k1 * q2  # (24)
    delta2 = eps2 + rho * eps1  # (27)
    s = _dot(delta1, mv(Q, eps1))[..., None]
    rho_dot = -kr * s  # (29)
    z = rho * e - q2
    w = rho * W1 + W2
    Qw = mv(Q, w)
    Delta2 = -kr * s * eps1 + mv(B, z) + k1 * Qw + rho * F1  # (54)
    F2d = -Delta2 + mv(Q, delta1) - k2 * delta2  # (33)
    delta3 = F2 - F2d  # (34)

    # --- eq. (37): d/dt F2^d = -sk F2^d + D0 + DW W ; Delta3 = A3 q2 - D0, M3 = -DW
    y_eps1 = mv(B, e) + F1 + k1 * mv(Q, W1)
    y_w = rho_dot * W1 - mv(A2, z) + rho * F1 + F2
    D0_Delta2 = (
        -kr * _dot(delta1, mv(Q, y_eps1))[..., None] * eps1
        - kr * s * y_eps1
        + mv(B, rho_dot * e + mv(A1, z) + Qw)
        + k1 * mv(Q, y_w)
        + rho_dot * F1
        - rho * mv(A3, e)
    )
    Delta3 = mv(A3, q2) + D0_Delta2 + k2 * (Delta2 + F2)
    QQ = Q @ Q
    cB = k1 * c.c1 - c.c2  # Q^-1 part of B (pole-placement observer gains)
    Qi = None
    xs = [delta1, b1 * z + k1 * w]
    if cB != 0.0:
        Qi = np.linalg.inv(Q) if Q_inv is None else Q_inv
        xs.append(mv(Qi, z))
    # one vehicle: a single M1 evaluation for the stacked vectors
    Ms = list(M1(f, np.stack(xs))) if f.p_B.ndim == 2 else [M1(f, x) for x in xs]
    M1_d1, M1_c = Ms[0], Ms[1]
    row = mv(np.swapaxes(M1_d1, -1, -2), eps1) - mv(QQ, eps1)  # eps1^T (M1(d1) - Q^2)
    M3 = (QQ - rho[..., None] * (B @ Q) + M1_c - M1_d1
          - kr * eps1[..., :, None] * row[..., None, :])
    if Qi is not None:
        # d(Q^-1 z)/dt contains -Q^-1 M1(Q^-1 z) W
        M3 = M3 - cB * (Qi @ Ms[2])

    M3T_d3 = mv(np.swapaxes(M3, -1, -2), delta3)
    u = (
        -delta2
        - g.k3 * delta3
        - Delta3
        - mv(M3, W1 + np.asarray(a_hat, dtype=float)[..., None] * W2)
        - g.kappa0 * mv(M3, M3T_d3)
    )  # (38)
    a_dot = g.kappa_a * _dot(M3T_d3, W2)  # (39), sign per ERRATA
    rd = rho_dot[..., 0]
    if rd.ndim == 0:
        rd, a_dot = float(rd), float(a_dot)
    return LawTerms(
        delta1=delta1, eps1=eps1, eps2=eps2, delta2=delta2, Delta2=Delta2, F2d=F2d,
        delta3=delta3, Delta3=Delta3, M3=M3, u=u, rho_dot=rd, a_dot=a_dot,
    )


def _dot(x: Array, y: Array) -> Array:
    return np.einsum("...i,...i->...", x, y)


def u_from_rates_thrust(omega_B_rad_s: Array, T_N: float, T_dot_N_s: float) -> Array:
    """The paper's input realised by body rates and thrust:
    ``u = (-Omega2 T, Omega1 T, -dT/dt)`` (eq. 5)."""
    om = np.asarray(omega_B_rad_s, dtype=float)
    return np.stack([-om[..., 1] * T_N, om[..., 0] * T_N,
                     -np.broadcast_to(T_dot_N_s, np.shape(om[..., 0]))], axis=-1)


def rates_thrust_from_u(u: Array, T_N: Array | float) -> tuple[Array, Array, Array]:
    """Inverse of eq. (5): ``(Omega1, Omega2, dT/dt) = (u2 / T, -u1 / T, -u3)``."""
    return u[..., 1] / T_N, -u[..., 0] / T_N, -u[..., 2]
