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

from dataclasses import dataclass


@dataclass(frozen=True)
class FailsafeParams:
    sigma_min: float = 0.15  # trip when lambda_min(Q) < sigma_min for q_low_max_s
    q_low_max_s: float = 0.5
    saturation_max_s: float = 2.0
    delta1_max: float = 2.5  # m_delta of the paper's basin (eq. 45)

    def __post_init__(self) -> None:
        for k in ("sigma_min", "q_low_max_s", "saturation_max_s", "delta1_max"):
            if not getattr(self, k) > 0.0:
                raise ValueError(f"{k} = {getattr(self, k)} must be > 0")


@dataclass(frozen=True)
class FailsafeState:
    q_low_since_s: float | None = None
    saturated_since_s: float | None = None
    tripped: str | None = None  # cause, once tripped (latched)
    tripped_at_s: float | None = None


def update(s: FailsafeState, p: FailsafeParams, t_s: float, lambda_min_Q: float,
           saturated: bool, delta1_norm: float) -> FailsafeState:
    """Advance the monitors; once tripped the state stays tripped (latched)."""
    if s.tripped is not None:
        return s
    q_since = s.q_low_since_s
    q_since = (t_s if q_since is None else q_since) if lambda_min_Q < p.sigma_min else None
    sat_since = (t_s if s.saturated_since_s is None else s.saturated_since_s) if saturated \
        else None
    cause = None
    if not delta1_norm < p.delta1_max:
        cause = f"image error |delta1| = {delta1_norm:.3g} beyond {p.delta1_max}"
    elif q_since is not None and t_s - q_since >= p.q_low_max_s:
        cause = (f"Q > sigma I lost: lambda_min(Q) = {lambda_min_Q:.3g} < {p.sigma_min} "
                 f"for {t_s - q_since:.2f} s")
    elif sat_since is not None and t_s - sat_since >= p.saturation_max_s:
        cause = f"command saturated for {t_s - sat_since:.2f} s"
    return FailsafeState(q_low_since_s=q_since, saturated_since_s=sat_since, tripped=cause,
                         tripped_at_s=t_s if cause is not None else None)
