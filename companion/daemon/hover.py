"""Hover-throttle measurement before engaging (pure).

The throttle the autopilot really applies while it holds the vehicle (ATTITUDE_TARGET's
``thrust`` in Hold / LOITER) is averaged over ``duration_s`` of the autopilot clock, with
the vehicle nearly still (small body rates). A parameter such as MOT_THST_HOVER is not
trusted: on a real ArduCopter SITL it read 0.39 while the vehicle hovered at 0.361-0.369.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class HoverParams:
    duration_s: float = 2.0
    max_rate_rad_s: float = 0.2  # samples with faster body rates are discarded
    min_samples: int = 10
    max_spread: float = 0.05  # max - min of the accepted throttles

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0 or self.min_samples < 1:
            raise ValueError("hover measurement needs duration_s > 0 and min_samples >= 1")


@dataclass(frozen=True)
class HoverEstimate:
    t_first_s: float | None = None
    total: float = 0.0
    n: int = 0
    lo: float = math.inf
    hi: float = -math.inf

    def add(self, t_s: float, throttle: float, rate_norm_rad_s: float,
            p: HoverParams) -> HoverEstimate:
        """Add one sample; a bad sample (moving, out of range) restarts the average."""
        if not (math.isfinite(throttle) and 0.02 < throttle < 0.98
                and rate_norm_rad_s <= p.max_rate_rad_s):
            return HoverEstimate()
        lo, hi = min(self.lo, throttle), max(self.hi, throttle)
        if hi - lo > p.max_spread:  # not a steady hover: start again from this sample
            return HoverEstimate(t_s, throttle, 1, throttle, throttle)
        t0 = t_s if self.t_first_s is None else self.t_first_s
        return HoverEstimate(t0, self.total + throttle, self.n + 1, lo, hi)

    def done(self, t_s: float, p: HoverParams) -> bool:
        return (self.t_first_s is not None and self.n >= p.min_samples
                and t_s - self.t_first_s >= p.duration_s)

    @property
    def throttle(self) -> float:
        return self.total / self.n if self.n else math.nan
