"""Metrics of a closed-loop run and the Lyapunov function of Theorem 2 (eq. 41).

``L = S1 + S2 + S3 + mu L0`` with (ERRATA sec. 2-3)
``S1 = |d1|^2/2 + a rho~^2/(2 kappa_rho)``, ``S2 = a |d2|^2 / 2``,
``S3 = a (|d3|^2 + a~^2 / kappa_a) / 2`` and ``L0`` of eq. (15) as corrected, evaluated
with the true ``a``, ``W`` and ``F`` (available in simulation). ``mu`` follows (48),
with ``kappa1`` chosen to satisfy (44): ``kappa1 = 2 (1 + k1) / k1``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from companion.ibvs.features import Features
    from companion.ibvs.law import LawOutput, LawParams
    from sim_bridge.simulate import SimResult


# the times of SimMetrics.error_at_s (when the run lasts that long)
ERROR_AT_TIMES_S = (20.0, 40.0, 60.0, 120.0)


def mu_48(lp: LawParams, sigma: float) -> float:
    """A ``mu`` satisfying (48) (10 % above the bound)."""
    g, o = lp.control, lp.observer
    kappa1 = 2.0 * (1.0 + g.k1) / g.k1  # (44)
    bound = max(2.0 / (g.kappa0 * o.gamma1 * sigma), g.k1 * kappa1 * sigma / (2.0 * o.k),
                (2.0 + g.kappa0 * kappa1 * sigma) / (g.kappa0 * sigma * o.gamma1))
    return 1.1 * bound


def lyapunov_41(out: LawOutput, f: Features, W: np.ndarray, F: np.ndarray, a: float,
                lp: LawParams, sigma: float) -> float:
    t, st, g, o = out.terms, out.state, lp.control, lp.observer
    rho_t = 1.0 / a - st.rho_hat
    a_t = a - st.a_hat
    S1 = 0.5 * float(t.delta1 @ t.delta1)
    if g.kappa_rho > 0.0:
        S1 += a * rho_t**2 / (2.0 * g.kappa_rho)
    S2 = 0.5 * a * float(t.delta2 @ t.delta2)
    S3 = 0.5 * a * float(t.delta3 @ t.delta3)
    if g.kappa_a > 0.0:
        S3 += 0.5 * a * a_t**2 / g.kappa_a
    x = st.filt
    qt = f.q - (x.q1 + a * x.q2)
    Wt = W - (x.W1 + a * x.W2)
    Ft = (F - (x.F1 + a * x.F2)) / o.lam
    L0 = 0.5 * (qt @ qt + o.gamma1 * qt @ Wt + 2.0 * Wt @ Wt - o.gamma2 * Wt @ Ft + Ft @ Ft)
    return S1 + S2 + S3 + mu_48(lp, sigma) * float(L0)


@dataclass(frozen=True)
class SimMetrics:
    final_position_error_m: float
    max_position_error_m: float
    settle_time_s: float | None
    converged: bool
    final_image_error: float
    observer_error_final: float
    max_body_rate_rad_s: float
    min_thrust_N: float
    max_thrust_N: float
    duration_s: float
    error_at_s: dict[str, float]
    failsafe: str | None  # the cause, as the daemon prints it; the run ended there
    failsafe_t_s: float | None
    fault: str | None
    failsafe_monitor: str | None = None  # which monitor (companion.daemon.failsafe.MONITORS)
    failsafe_value: float | None = None  # its monitored value when it tripped
    ended_by: str = "duration"  # duration | failsafe | fault

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()}


def position_error(res: SimResult) -> np.ndarray:
    return np.linalg.norm(res.p_W_m - res.xi_star_W_m, axis=1)


def settle_time(t: np.ndarray, err: np.ndarray, thr: float) -> float | None:
    """First time after which ``err`` stays below ``thr`` (None if it ends above)."""
    above = np.flatnonzero(err >= thr)
    if len(above) == 0:
        return float(t[0])
    if above[-1] == len(err) - 1:
        return None
    return float(t[above[-1] + 1])


def compute_metrics(res: SimResult, settle_threshold_m: float = 0.1) -> SimMetrics:
    err = position_error(res)
    ts = settle_time(res.t_s, err, settle_threshold_m)
    obs = np.sqrt(np.sum((res.W - res.W_hat) ** 2, axis=1) + np.sum((res.F - res.F_hat) ** 2,
                                                                      axis=1))
    at = {}
    for tq in ERROR_AT_TIMES_S:
        if res.t_s[-1] >= tq:
            at[f"{tq:g}"] = float(err[int(np.searchsorted(res.t_s, tq))])
    ok = ts is not None and res.failsafe_cause is None and res.fault is None
    return SimMetrics(
        final_position_error_m=float(err[-1]),
        max_position_error_m=float(err.max()),
        settle_time_s=ts,
        converged=bool(ok),
        final_image_error=float(np.linalg.norm(res.delta1[-1])),
        observer_error_final=float(obs[-1]),
        max_body_rate_rad_s=float(np.linalg.norm(res.omega_B_rad_s, axis=1).max()),
        min_thrust_N=float(res.thrust_N.min()),
        max_thrust_N=float(res.thrust_N.max()),
        duration_s=float(res.t_s[-1]),
        error_at_s=at,
        failsafe=res.failsafe_cause,
        failsafe_t_s=res.failsafe_t_s,
        fault=res.fault,
        failsafe_monitor=res.failsafe_monitor,
        failsafe_value=res.failsafe_value,
        ended_by="fault" if res.fault is not None else "failsafe"
        if res.failsafe_cause is not None else "duration",
    )
