"""Partial nonlinear observer of the paper's section 2 (eqs. 8, 10a-f, 11, 12, 14-17).

The filter states ``(q1, q2, W1, W2, F1, F2)`` give the partial estimates
``q^ = q1 + a q2``, ``W^ = W1 + a W2``, ``F^ = F1 + a F2`` (eq. 8) of ``(q, W, F)`` for
the unknown scale ``a``.

Gains: eq. (11) as corrected in ERRATA.md section 2 (denominator
``D = 2 (8 - gamma1^2 - gamma2^2)``, and ``k`` replaced by ``2k``), so that with
``A_i = alpha_i I + beta_i Q`` the Lyapunov derivative (16) collapses to (17) for the
Lyapunov function ``L0 = 1/2(|q~|^2 + g1 q~.W~ + 2|W~|^2 - g2 W~.F~ + |F~|^2)`` (ERRATA
eq. 15).

Integration: the rotation terms ``-sk(Omega) x`` are handled by a frame change (the
caller re-expresses the states in the new body frame from the measured attitude), and
the remaining dynamics over one step, with ``Q``, ``q`` and ``u`` held, are linear and
time invariant: ``d/dt X = M X + B`` with ``M = [[A1, -Q, 0], [A2, 0, I], [A3, 0, 0]]``
for both filter halves. We step them with the 4th-order Taylor polynomial of
``expm(M h)`` (equal to RK4 on a linear system), sub-stepping so that ``|M| h <= 0.25``:
accurate to ~1e-7 per step and unconditionally stable from 20 Hz to 500 Hz and with
irregular ``dt``.

The arithmetic of the gains, the propagation and the held input is in
``companion.ibvs.kernels`` (one copy; these functions wrap it for numpy arrays).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

import companion.ibvs.kernels as kn
from companion.ibvs.features import mv

Array = NDArray[np.float64]


#: observer gain designs: the paper's eq. (11), or pole placement (outside the proof)
DESIGNS = ("paper", "pole_placement")


@dataclass(frozen=True)
class ObserverGains:
    """Observer gains: ``k`` (rate of ``q~``), ``gamma1``, ``gamma2``, ``lam`` (lambda)
    for the paper's design (11); for ``design="pole_placement"`` only
    ``bandwidth_rad_s`` (omega) matters.

    Pole placement (our departure from the paper, docs/derivation.md): the error
    dynamics (14) are linear in ``(q~, W~, F - F^)`` for any gain matrices; along each
    eigen-direction of ``Q`` (eigenvalue ``s``) their characteristic polynomial is
    ``p^3 - a1 p^2 + s a2 p + s a3``. ``A1 = -3 omega I``, ``A2 = 3 omega^2 Q^-1``,
    ``A3 = omega^3 Q^-1`` place all three poles at ``-omega`` whatever ``Q``, where (11)
    leaves the depth direction with poles near -0.01..-0.1 1/s (minutes).
    """

    k: float
    gamma1: float
    gamma2: float
    lam: float
    design: str = "paper"
    bandwidth_rad_s: float = 0.0


@dataclass(frozen=True)
class GainCoefficients:
    """``A_i = alpha_i I + beta_i Q + c_i Q^-1`` (eq. 11 corrected has ``c_i = 0``)."""

    alpha1: float
    beta1: float
    alpha2: float
    beta2: float
    alpha3: float
    beta3: float
    c1: float = 0.0
    c2: float = 0.0
    c3: float = 0.0

    @property
    def uses_Q_inverse(self) -> bool:
        return self.c1 != 0.0 or self.c2 != 0.0 or self.c3 != 0.0


def gain_coefficients(g: ObserverGains) -> GainCoefficients:
    """Coefficients of eq. (11) as corrected (ERRATA section 2), or of the
    pole-placement design (see :class:`ObserverGains`)."""
    if g.design == "pole_placement":
        w = g.bandwidth_rad_s
        if not w > 0.0:
            raise ValueError("pole_placement needs bandwidth_rad_s > 0")
        return GainCoefficients(alpha1=-3.0 * w, beta1=0.0, alpha2=0.0, beta2=0.0,
                                alpha3=0.0, beta3=0.0, c2=3.0 * w * w, c3=w**3)
    if g.design != "paper":
        raise ValueError(f"observer design must be one of {DESIGNS}, got {g.design!r}")
    g1, g2, lam, k = g.gamma1, g.gamma2, g.lam, g.k
    D = 2.0 * (8.0 - g1 * g1 - g2 * g2)
    if D <= 0.0:
        raise ValueError(f"gamma1^2 + gamma2^2 = {g1 * g1 + g2 * g2:.4g} must be < 8")
    return GainCoefficients(
        alpha1=(2.0 * k * (g2 * g2 - 8.0) + lam * g1 * g1 * g2) / D,
        beta1=-4.0 * g1 / D,
        alpha2=(4.0 * k * g1 - 2.0 * lam * g1 * g2) / D,
        beta2=8.0 / D,
        alpha3=lam * (lam * g1**3 + 2.0 * k * g1 * g2 - 8.0 * lam * g1) / D,
        beta3=lam * 4.0 * g2 / D,
    )


def gain_matrices(c: GainCoefficients, Q: Array,
                  Q_inv: Array | None = None) -> tuple[Array, Array, Array]:
    """``(A1, A2, A3)`` for the current ``Q`` (``Q_inv``: its inverse, if at hand);
    ``kernels.gain_k``."""
    Q = np.asarray(Q, dtype=float)
    batch = Q.shape[:-2]
    Q2 = Q.reshape(-1, 9)
    if c.uses_Q_inverse:
        Qi = (np.linalg.inv(Q) if Q_inv is None else np.asarray(Q_inv)).reshape(-1, 9)
    else:
        Qi = np.zeros_like(Q2)
    prm = kn.pack_params(None, c)
    A = np.array([[kn.gain_k(prm, j, tuple(Q2[i]), tuple(Qi[i])) for i in range(len(Q2))]
                  for j in range(3)], dtype=float)
    return tuple(A[j].reshape(batch + (3, 3)) for j in range(3))  # type: ignore[return-value]


def check_conditions_12(g: ObserverGains, sigma: float) -> list[str]:
    """Return the list of violated conditions of eq. (12) (empty when all hold).

    (12): ``(gamma1, gamma2) in (0, 2)^2``, ``lambda < sigma / 4`` and
    ``16 lambda - gamma1 gamma2 sigma < 0``; plus ``k > 0``, ``lambda > 0`` and
    ``sigma > 0``, which the proof assumes.
    """
    bad: list[str] = []
    if g.design != "paper":
        return [f"observer design {g.design!r} is not the paper's (11): outside the proof"]
    if not g.k > 0.0:
        bad.append(f"k = {g.k} must be > 0")
    if not 0.0 < g.gamma1 < 2.0:
        bad.append(f"gamma1 = {g.gamma1} is not in (0, 2)")
    if not 0.0 < g.gamma2 < 2.0:
        bad.append(f"gamma2 = {g.gamma2} is not in (0, 2)")
    if not sigma > 0.0:
        bad.append(f"sigma = {sigma} must be > 0")
    if not g.lam > 0.0:
        bad.append(f"lambda = {g.lam} must be > 0")
    if not g.lam < sigma / 4.0:
        bad.append(f"lambda = {g.lam} is not < sigma/4 = {sigma / 4.0:.4g}")
    if not 16.0 * g.lam - g.gamma1 * g.gamma2 * sigma < 0.0:
        bad.append(
            f"16 lambda - gamma1 gamma2 sigma = "
            f"{16.0 * g.lam - g.gamma1 * g.gamma2 * sigma:.4g} is not < 0"
        )
    return bad


@dataclass(frozen=True)
class FilterState:
    """The six filter vectors of eq. (10), body frame, stacked as rows:
    ``x[0..5] = q1, q2, W1, W2, F1, F2``."""

    x: Array  # (..., 6, 3)

    @property
    def q1(self) -> Array:
        return self.x[..., 0, :]

    @property
    def q2(self) -> Array:
        return self.x[..., 1, :]

    @property
    def W1(self) -> Array:
        return self.x[..., 2, :]

    @property
    def W2(self) -> Array:
        return self.x[..., 3, :]

    @property
    def F1(self) -> Array:
        return self.x[..., 4, :]

    @property
    def F2(self) -> Array:
        return self.x[..., 5, :]

    def rotated(self, R_new_old: Array) -> FilterState:
        """The same vectors expressed in another body frame (``v_new = R v_old``)."""
        return FilterState(self.x @ np.swapaxes(R_new_old, -1, -2))


def filter_derivative(
    st: FilterState, q: Array, Q: Array, A: tuple[Array, Array, Array], u: Array,
    omega: Array,
) -> FilterState:
    """Right-hand side of eqs. (10a-f) (with the rotation terms)."""
    A1, A2, A3 = A
    q1, q2, W1, W2, F1, F2 = st.q1, st.q2, st.W1, st.W2, st.F1, st.F2
    e = q - q1
    d = np.stack([
        -np.cross(omega, q1) - mv(A1, e) - mv(Q, W1),  # (10a)
        -np.cross(omega, q2) + mv(A1, q2) - mv(Q, W2),  # (10b)
        -np.cross(omega, W1) - mv(A2, e) + F1,  # (10c)
        -np.cross(omega, W2) + mv(A2, q2) + F2,  # (10d)
        -np.cross(omega, F1) - mv(A3, e),  # (10e)
        -np.cross(omega, F2) + mv(A3, q2) + u,  # (10f)
    ], axis=-2)
    return FilterState(d)


def propagate_filter(
    st: FilterState, q: Array, Q: Array, A: tuple[Array, Array, Array], u: Array,
    dt_s: float,
) -> FilterState:
    """Advance the non-rotational part of (10a-f) by ``dt_s`` with ``q``, ``Q`` and ``u``
    held, in a frame fixed over the step (see the module docstring; each vehicle of a
    batch sub-steps by its own ``|M|``): ``kernels.propagate_k``."""
    x = st.x
    batch = x.shape[:-2]

    def rows(a: Array, n: int) -> Array:
        return np.broadcast_to(np.asarray(a, dtype=float),
                               batch + ((3,) if n == 3 else (3, 3))).reshape(-1, n)

    x2, q2, Q2, u2 = x.reshape(-1, 18), rows(q, 3), rows(Q, 9), rows(u, 3)
    A2 = [rows(Ai, 9) for Ai in A]
    out = np.empty_like(x2)
    for i in range(len(x2)):
        kn.propagate_k(x2[i], 0, tuple(q2[i]), tuple(Q2[i]), tuple(A2[0][i]), tuple(A2[1][i]),
                      tuple(A2[2][i]), tuple(u2[i]), float(dt_s), out[i], 0)
    return FilterState(out.reshape(batch + (6, 3)))


def held_body_input(u_B: Array, omega_B_rad_s: Array, dt_s: float) -> Array:
    """The body-fixed input ``u`` (thrust along body z) held over a step, expressed in
    the frame fixed at the step's start: it turns with the body, so its average over the
    step is ``exp(sk(Omega) dt/2) u`` to O(dt^2) (holding it fixed would leave an O(dt)
    drift in F2); ``kernels.rodrigues_apply``."""
    u = np.asarray(u_B, dtype=float)
    om = np.broadcast_to(np.asarray(omega_B_rad_s, dtype=float), u.shape)
    out = [kn.rodrigues_apply(tuple(0.5 * dt_s * w), tuple(v))
           for w, v in zip(om.reshape(-1, 3), u.reshape(-1, 3), strict=True)]
    return np.array(out, dtype=float).reshape(u.shape)


def initial_filter_state(q: Array, f_B_N: Array, m_V_B: Array | None = None) -> FilterState:
    """Filter initialisation with small estimation errors (paper section 4):
    ``q1 = q, q2 = 0`` so ``q~ = 0``; ``W1 = 0, W2 = m V`` so ``W^ = a m V = W``;
    ``F1 = 0, F2 = f`` (the body-frame force ``-T e3 + m g R^T e3`` that the controller
    commands), so ``F^ = a f = F`` whatever the unknown ``a``."""
    x = np.zeros(np.shape(q)[:-1] + (6, 3))
    x[..., 0, :] = q
    if m_V_B is not None:
        x[..., 3, :] = m_V_B
    x[..., 5, :] = f_B_N
    return FilterState(x)
