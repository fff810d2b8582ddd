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

The arithmetic is ``law_kernels.terms_k`` (one copy, compiled with numba when
installed); :func:`law_terms` wraps it for numpy arrays. Pure: no I/O, no clocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

import companion.ibvs.kernels as kn
import companion.ibvs.law_kernels as lk
from companion.ibvs.features import Features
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
    """Every intermediate of the law at one instant (body frame), packed in the
    kernels' layout (``companion.ibvs.kernels``, ``T_*``): ``v`` is (NT,) for one
    vehicle, (..., NT) for a batch; the fields are views of it."""

    v: Array

    def _vec(self, i: int) -> Array:
        return self.v[..., i:i + 3]

    delta1 = property(lambda self: self._vec(kn.T_DELTA1))
    eps1 = property(lambda self: self._vec(kn.T_EPS1))
    eps2 = property(lambda self: self._vec(kn.T_EPS2))
    delta2 = property(lambda self: self._vec(kn.T_DELTA2))
    Delta2 = property(lambda self: self._vec(kn.T_BDELTA2))
    F2d = property(lambda self: self._vec(kn.T_F2D))
    delta3 = property(lambda self: self._vec(kn.T_DELTA3))
    Delta3 = property(lambda self: self._vec(kn.T_BDELTA3))
    u = property(lambda self: self._vec(kn.T_U), doc="(3,) eq. (38) [N/s]")

    @property
    def M3(self) -> Array:
        return self.v[..., kn.T_M3:kn.T_M3 + 9].reshape(self.v.shape[:-1] + (3, 3))

    @property
    def M3_damp(self) -> Array:
        """The ``M3`` of (38)'s nonlinear damping: low-passed (docs/derivation.md
        section 13), or this step's."""
        return self.v[..., kn.T_M3D:kn.T_M3D + 9].reshape(self.v.shape[:-1] + (3, 3))

    @property
    def rho_dot(self) -> Array | float:
        """eq. (29)"""
        r = self.v[..., kn.T_RHODOT]
        return float(r) if r.ndim == 0 else r

    @property
    def a_dot(self) -> Array | float:
        """eq. (39) corrected"""
        r = self.v[..., kn.T_ADOT]
        return float(r) if r.ndim == 0 else r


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
    """All terms of the adaptive backstepping law (see the module docstring;
    ``law_kernels.terms_k``). Vectors are (..., 3), matrices (..., 3, 3) and
    ``rho_hat``, ``a_hat`` scalars or (...). ``q``: the measurement to use instead of
    ``f.q`` (a delayed frame's, predicted to now: companion.ibvs.law.predicted_q)."""
    batch = np.shape(f.q)[:-1]
    Q = np.asarray(f.Q, dtype=float)
    Qi = (np.linalg.inv(Q) if Q_inv is None else Q_inv) if c.uses_Q_inverse else np.zeros_like(Q)
    prm = kn.pack_params(g, c)
    m = lk.pack_measurement(0.0, 0.0, np.eye(3), f, np.zeros(3))
    m = m.reshape(-1, m.shape[-1])
    n_marks = np.shape(f.p_B)[-2]
    qq = np.broadcast_to(np.asarray(f.q if q is None else q, dtype=float), batch + (3,))
    qs = np.broadcast_to(np.asarray(q_star, dtype=float), batch + (3,))
    rho = np.broadcast_to(np.asarray(rho_hat, dtype=float), batch)
    a = np.broadcast_to(np.asarray(a_hat, dtype=float), batch)
    As = [np.broadcast_to(np.asarray(Ai, dtype=float), batch + (3, 3)).reshape(-1, 9)
          for Ai in (*A, Qi)]
    x = st.x.reshape(-1, 18)
    out = np.empty((len(m), kn.NT))
    for i in range(len(m)):
        lk.terms_k(m[i], n_marks, x[i], 0, tuple(qq.reshape(-1, 3)[i]),
                   tuple(qs.reshape(-1, 3)[i]), float(rho.flat[i]), float(a.flat[i]),
                   tuple(As[0][i]), tuple(As[1][i]), tuple(As[2][i]), tuple(As[3][i]), prm,
                   out[i], 0, (0.0,) * 9, 1.0)
    return LawTerms(out.reshape(batch + (kn.NT,)))


def u_from_rates_thrust(omega_B_rad_s: Array, T_N: float, T_dot_N_s: float) -> Array:
    """The paper's input realised by body rates and thrust:
    ``u = (-Omega2 T, Omega1 T, -dT/dt)`` (eq. 5; ``kernels.u_of_rates``)."""
    om = np.asarray(omega_B_rad_s, dtype=float)
    b = om.shape[:-1]
    T = np.broadcast_to(np.asarray(T_N, dtype=float), b).ravel()
    Td = np.broadcast_to(np.asarray(T_dot_N_s, dtype=float), b).ravel()
    o = om.reshape(-1, 3)
    return np.array([kn.u_of_rates(float(o[i, 0]), float(o[i, 1]), float(T[i]), float(Td[i]))
                     for i in range(len(o))], dtype=float).reshape(b + (3,))


def rates_thrust_from_u(u: Array, T_N: Array | float) -> tuple[Array, Array, Array]:
    """Inverse of eq. (5): ``(Omega1, Omega2, dT/dt) = (u2 / T, -u1 / T, -u3)``
    (``kernels.rates_of_u``)."""
    uu = np.asarray(u, dtype=float)
    b = uu.shape[:-1]
    T = np.broadcast_to(np.asarray(T_N, dtype=float), b).ravel()
    r = np.array([kn.rates_of_u(tuple(v), float(t)) for v, t in
                  zip(uu.reshape(-1, 3), T, strict=True)], dtype=float).reshape(b + (3,))
    if not b:
        return float(r[0]), float(r[1]), float(r[2])  # type: ignore[return-value]
    return r[..., 0], r[..., 1], r[..., 2]
