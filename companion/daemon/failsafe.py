"""Law-level failsafe monitors (pure): the conditions under which the daemon stops
commanding and hands the vehicle back to the autopilot.

- ``Q > sigma I`` (eq. 9): the proof of the observer holds only while the smallest
  eigenvalue of ``Q`` stays above ``sigma``. A dip shorter than ``q_low_max_s`` is
  tolerated (noise); a longer one trips.
- Saturation timers: a rate or thrust command pinned at its limit for longer than
  ``saturation_max_s`` means the law has lost authority (anti-windup keeps the states
  sane, but the vehicle is no longer following the law).
- A large image error ``|delta1|`` beyond ``delta1_max`` (outside the basin, eq. 45)
  trips at once.

State in, state out: no clocks; the caller passes the time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


#: the thresholds of raw (unnormalised) gains when none is configured: the paper's
#: section 4 (``m_delta`` = 2.5) and the Q bound used with it
RAW_SIGMA_MIN = 0.15
RAW_DELTA1_MAX = 2.5


@dataclass(frozen=True)
class FailsafeParams:
    """The monitors' thresholds. ``sigma_min`` and ``delta1_max`` absolute when given;
    when None (the default) they follow the desired image as the gains do
    (:meth:`resolved`, :meth:`for_session`; docs/derivation.md section 10) with the
    normalised gains, and are :data:`RAW_SIGMA_MIN`, :data:`RAW_DELTA1_MAX` with raw gains:

    - ``delta1_max = delta1_max_over_star x lambda_max(Q0*)``;
    - ``sigma_min``, per session: ``sigma_min_over_engage`` x ``lambda_min(Q)`` at engage
      (the image may not shrink by more than that fraction below the one the session
      started from), capped at ``sigma_min_over_star x lambda_min(Q*)`` and never below
      ``sigma_min_floor_over_star x lambda_min(Q*)``."""

    sigma_min: float | None = None  # trip when lambda_min(Q) < sigma_min for q_low_max_s
    q_low_max_s: float = 0.5
    saturation_max_s: float = 2.0
    delta1_max: float | None = None  # m_delta of the paper's basin (eq. 45)
    sigma_min_over_star: float = 0.37
    sigma_min_over_engage: float = 0.8
    sigma_min_floor_over_star: float = 0.2
    delta1_max_over_star: float = 0.66
    # resolved: the absolute floor of the per-session threshold (None: sigma_min is fixed)
    sigma_min_floor: float | None = None

    def __post_init__(self) -> None:
        for k in ("sigma_min", "q_low_max_s", "saturation_max_s", "delta1_max",
                  "sigma_min_over_star", "sigma_min_over_engage",
                  "sigma_min_floor_over_star", "delta1_max_over_star", "sigma_min_floor"):
            v = getattr(self, k)  # sigma_min is an array for a batch's sessions
            if v is not None and not np.all(np.asarray(v) > 0.0):
                raise ValueError(f"{k} = {v} must be > 0")
        if not self.sigma_min_floor_over_star <= self.sigma_min_over_star:
            raise ValueError("sigma_min_floor_over_star must not exceed sigma_min_over_star")

    def resolved(self, lambda_min_Q_star: float | None,
                 lambda_max_Q0_star: float | None) -> FailsafeParams:
        """The absolute thresholds: the configured ones, else the normalised ones from
        the desired image's scales (None: raw gains, the raw defaults); a normalised
        ``sigma_min`` is the cap, refined per session by :meth:`for_session`."""
        sig, d1, floor = self.sigma_min, self.delta1_max, self.sigma_min_floor
        if sig is None:
            if lambda_min_Q_star is None:
                sig = RAW_SIGMA_MIN
            else:
                sig = self.sigma_min_over_star * lambda_min_Q_star
                floor = self.sigma_min_floor_over_star * lambda_min_Q_star
        if d1 is None:
            d1 = RAW_DELTA1_MAX if lambda_max_Q0_star is None else \
                self.delta1_max_over_star * lambda_max_Q0_star
        return replace(self, sigma_min=sig, delta1_max=d1, sigma_min_floor=floor)

    def for_session(self, lambda_min_Q_engage: Any) -> FailsafeParams:
        """The thresholds of a session engaged at ``lambda_min(Q)`` (an array for a
        batch): ``max(floor, min(cap, sigma_min_over_engage x lambda_engage))``, or the
        fixed ``sigma_min`` (configured, or raw gains)."""
        if self.sigma_min_floor is None or self.sigma_min is None:
            return self
        lam = np.asarray(lambda_min_Q_engage, dtype=float)
        sig = np.maximum(self.sigma_min_floor,
                         np.minimum(self.sigma_min, self.sigma_min_over_engage * lam))
        return replace(self, sigma_min=float(sig) if sig.ndim == 0 else sig)


_EPS_S = 1e-9

#: the monitors, in the order they are checked; a trip names one of them
MONITORS = ("delta1", "q_low", "saturation")


@dataclass(frozen=True)
class FailsafeState:
    q_low_since_s: float | None = None
    saturated_since_s: float | None = None
    tripped: str | None = None  # cause, once tripped (latched)
    tripped_at_s: float | None = None
    monitor: str | None = None  # which of MONITORS tripped
    value: float | None = None  # its monitored value then (|delta1|, lambda_min, seconds)


@dataclass(frozen=True)
class FailsafeBatch:
    """The monitors of many simulated vehicles at once (arrays over the batch; NaN where
    a timer is not running; ``code`` 0 = not tripped, else 1 + index in MONITORS)."""

    q_low_since_s: Array
    saturated_since_s: Array
    code: Array
    tripped_at_s: Array
    value: Array

    @staticmethod
    def start(shape: tuple[int, ...]) -> FailsafeBatch:
        nan = np.full(shape, np.nan)
        return FailsafeBatch(nan, nan, np.zeros(shape, dtype=int), nan, nan)

    @property
    def tripped(self) -> Array:
        return self.code > 0


class _Ops:
    """Elementwise operations for :func:`_advance`: plain Python for one vehicle (the
    daemon's tick, microseconds), numpy for a batch; the monitors' logic is written once."""

    def __init__(self, batch: bool) -> None:
        if batch:
            self.where, self.isnan, self.not_ = np.where, np.isnan, np.logical_not
        else:
            self.where = lambda c, a, b: a if c else b
            self.isnan, self.not_ = math.isnan, (lambda x: not x)


_ONE, _BATCH = _Ops(False), _Ops(True)


def _advance(p: FailsafeParams, t_s: float, lam: Any, sat: Any, d1: Any, q_since: Any,
             sat_since: Any, o: _Ops) -> tuple[Any, Any, Any, Any]:
    """The monitors' logic, on scalars or arrays alike (NaN: a timer not running):
    ``(q_low_since, saturated_since, code, value)``."""
    w, nan = o.where, math.nan
    q_since = w(lam < p.sigma_min, w(o.isnan(q_since), t_s, q_since), nan)
    sat_since = w(sat, w(o.isnan(sat_since), t_s, sat_since), nan)
    # tick times are whole microseconds: float rounding of the difference must not cost
    # a tick (NaN compares False below)
    q_for, sat_for = t_s - q_since + _EPS_S, t_s - sat_since + _EPS_S
    t1, t2, t3 = (o.not_(d1 < p.delta1_max), q_for >= p.q_low_max_s,
                  sat_for >= p.saturation_max_s)
    code = w(t1, 1, w(t2, 2, w(t3, 3, 0)))
    value = w(t1, d1, w(t2, lam, w(t3, sat_for - _EPS_S, nan)))
    return q_since, sat_since, code, value


def _absolute(p: FailsafeParams) -> FailsafeParams:
    """``p`` with absolute thresholds (unresolved ones: the raw defaults)."""
    return p if p.sigma_min is not None and p.delta1_max is not None else \
        p.resolved(None, None)


def _opt(x: float | None) -> float:
    return math.nan if x is None else x


def update(s: FailsafeState, p: FailsafeParams, t_s: float, lambda_min_Q: float,
           saturated: bool, delta1_norm: float) -> FailsafeState:
    """Advance the monitors; once tripped the state stays tripped (latched)."""
    if s.tripped is not None:
        return s
    p = _absolute(p)
    q_since, sat_since, code, value = _advance(
        p, t_s, float(lambda_min_Q), bool(saturated), float(delta1_norm),
        _opt(s.q_low_since_s), _opt(s.saturated_since_s), _ONE)
    qs = None if math.isnan(q_since) else float(q_since)
    ss = None if math.isnan(sat_since) else float(sat_since)
    if code == 0:
        return FailsafeState(q_low_since_s=qs, saturated_since_s=ss)
    v = float(value)
    cause = {
        1: lambda: f"image error |delta1| = {v:.3g} beyond {p.delta1_max:.3g}",
        2: lambda: (f"Q > sigma I lost: lambda_min(Q) = {v:.3g} < {p.sigma_min:.3g} "
                    f"for {t_s - float(q_since):.2f} s"),
        3: lambda: f"command saturated for {v:.2f} s",
    }[int(code)]()
    return FailsafeState(q_low_since_s=qs, saturated_since_s=ss, tripped=cause,
                         tripped_at_s=t_s, monitor=MONITORS[int(code) - 1], value=v)


def update_batch(s: FailsafeBatch, p: FailsafeParams, t_s: float, lambda_min_Q: Array,
                 saturated: Array, delta1_norm: Array) -> FailsafeBatch:
    """:func:`update` for a batch (the same monitors; a trip is latched per entry)."""
    p = _absolute(p)
    q_since, sat_since, code, value = _advance(
        p, t_s, np.asarray(lambda_min_Q, dtype=float), np.asarray(saturated, dtype=bool),
        np.asarray(delta1_norm, dtype=float), s.q_low_since_s, s.saturated_since_s, _BATCH)
    new = (code > 0) & (s.code == 0)
    return FailsafeBatch(q_since, sat_since, np.where(s.code > 0, s.code, code),
                         np.where(new, t_s, s.tripped_at_s), np.where(new, value, s.value))
