"""Scene-normalised gains (issue 11 part 2; docs/derivation.md section 10, a departure
from the paper, which gives raw gains for one scene).

The linearisation of the closed loop at the set point, with exact observer estimates and
along an eigen-direction of ``Q* = Q(xi*)`` (eigenvalue ``s``), in physical coordinates
(``delta1 = (s / l) y1``, ``delta2 = m y2``, ``delta3 = m y3``: metres, m/s, m/s^2) is

    y1' = -k1 s y1 - y2
    y2' = a s^2 y1 - k2 y2 + y3
    y3' = -y2 - c3 y3,        c3 = k3 + kappa0 m3^2

with ``m3`` the eigenvalue of ``M3* = Q*^2 - rho (k1 A1* - A2*) Q*`` (eq. 55 at the set
point, where every ``M1`` term and the ``kappa_rho`` term vanish). So the rate that the
scene sets is ``k1 s`` (``s`` scales as ``l / d`` and as the number of marks laterally)
and the inner rate ``c3`` (``m3`` grows as ``Q*^2`` and as ``rho = m l``); ``k2`` is a
rate already. The normalised design fixes:

- ``k1 = depth_rate_1_s / lambda_min(Q*)``: the weakest (depth) direction converges at
  ``depth_rate_1_s`` in every scene (the others faster, by ``s / lambda_min``);
- ``kappa0 = (inner_rate_1_s - k3) / lambda_max(M3* M3*^T)``: the nonlinear damping's
  fastest inner rate is ``inner_rate_1_s`` whatever ``Q*`` and ``rho``; with the raw
  ``kappa0 = 0.1`` it ranged from 3 to 460 1/s over the scene table, and beyond
  ``2 / dt`` (100 1/s at 50 Hz) the discrete law's inner loop is unstable;
- ``k2``, ``k3`` as given (rates);

- the pole-placement observer's bandwidth ``omega`` as configured up to
  ``lambda_min(Q*) = lambda_ref``, raised in proportion beyond it, up to
  ``speedup_max x omega`` (:func:`observer_bandwidth_rad_s`): a near or large target
  measures depth with less noise, and there a thrust error along the depth axis (a
  downward camera) drove the image out of the monitors' bounds before a 1 rad/s
  observer had estimated the force;

and the monitors' scales: ``lambda_min(Q*)`` (``Q > sigma I``) and
``lambda_max(Q0*)`` (``|delta1|``, which is ``Q0* (xi - xi*) / d`` near the set point).

Pure numpy: no I/O, no clocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.ibvs.backstepping import ControlGains
from companion.ibvs.features import compute_features
from companion.ibvs.observer import GainCoefficients, gain_matrices

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DesiredScales:
    """The desired image's scales (frame-independent eigenvalues)."""

    Q_star: Array  # Q at the set point, in the frame of the given bearings
    lambda_min_Q: float  # weakest direction of Q* (the depth axis)
    lambda_max_Q: float
    lambda_max_Q0: float  # largest eigenvalue of Q0* = Q* / L*


def desired_scales(bearings_W: Array, normal_W: Array) -> DesiredScales:
    """Scales of the desired image from its unit bearings and the target normal (both in
    one frame, e.g. the world's: eigenvalues do not depend on it)."""
    f = compute_features(np.asarray(bearings_W, dtype=float),
                         np.asarray(normal_W, dtype=float))
    ev = np.linalg.eigvalsh(f.Q)
    return DesiredScales(Q_star=f.Q, lambda_min_Q=float(ev[0]), lambda_max_Q=float(ev[-1]),
                         lambda_max_Q0=float(np.linalg.eigvalsh(f.Q0)[-1]))


@dataclass(frozen=True)
class NormalisedGains:
    """The scene-independent targets of the design (see the module docstring)."""

    depth_rate_1_s: float  # k1 lambda_min(Q*)
    k2_1_s: float
    k3_1_s: float
    inner_rate_1_s: float  # k3 + kappa0 lambda_max(M3* M3*^T)
    kappa_rho: float
    kappa_a: float

    def __post_init__(self) -> None:
        for k in ("depth_rate_1_s", "k2_1_s", "k3_1_s", "inner_rate_1_s"):
            if not getattr(self, k) > 0.0:
                raise ValueError(f"{k} = {getattr(self, k)} must be > 0")
        if not self.inner_rate_1_s > self.k3_1_s:
            raise ValueError(f"inner_rate_1_s = {self.inner_rate_1_s} must exceed k3_1_s = "
                             f"{self.k3_1_s} (kappa0 > 0)")


def M3_at_set_point(Q_star: Array, k1: float, rho: float, c: GainCoefficients) -> Array:
    """``M3`` of eq. (37) at the set point (filter at rest, ``q1 = q = q*``): the ``M1``
    terms and the ``kappa_rho`` term of the re-derived (55) vanish there, leaving
    ``Q*^2 - rho (k1 A1 - A2) Q*``."""
    A1, A2, _ = gain_matrices(c, Q_star)
    return Q_star @ Q_star - rho * ((k1 * A1 - A2) @ Q_star)


def normalised_control_gains(n: NormalisedGains, scales: DesiredScales, rho0: float,
                             c: GainCoefficients) -> ControlGains:
    """The backstepping gains of the normalised design for one scene: ``rho0 = m l`` (the
    initial ``rho^``), ``c`` the observer's gain coefficients."""
    k1 = n.depth_rate_1_s / scales.lambda_min_Q
    M3 = M3_at_set_point(scales.Q_star, k1, rho0, c)
    m3_sq = float(np.linalg.eigvalsh(M3 @ M3.T)[-1])
    kappa0 = (n.inner_rate_1_s - n.k3_1_s) / m3_sq
    return ControlGains(k1=k1, k2=n.k2_1_s, k3=n.k3_1_s, kappa_rho=n.kappa_rho,
                        kappa_a=n.kappa_a, kappa0=kappa0)


def linear_closed_loop(k1: float, k2: float, c3: float, s: float, a: float) -> Array:
    """The linearised closed loop of one eigen-direction (module docstring), the matrix
    of ``(y1, y2, y3)``: its eigenvalues are the closed-loop poles along it."""
    return np.array([[-k1 * s, -1.0, 0.0], [a * s * s, -k2, 1.0], [0.0, -1.0, -c3]])


def observer_bandwidth_rad_s(bandwidth_rad_s: float, lambda_min_Q_star: float,
                             lambda_ref: float, speedup_max: float) -> float:
    """The pole-placement observer's bandwidth for a desired image (module docstring):
    ``omega x min(max(lambda_min(Q*) / lambda_ref, 1), speedup_max)``."""
    r = min(max(lambda_min_Q_star / lambda_ref, 1.0), speedup_max)
    return bandwidth_rad_s * r
