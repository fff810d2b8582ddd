"""Hover-throttle measurement before engaging (pure).

The throttle the autopilot really applies while the vehicle hovers (ATTITUDE_TARGET's
``thrust``, in any steady hover: Hold, POSCTL, LOITER, BRAKE, or the control mode under
another controller) over a sliding window of ``duration_s`` of the autopilot clock. A
parameter such as MOT_THST_HOVER is not trusted: on a real ArduCopter SITL it read 0.39
while the vehicle hovered at 0.361-0.369.

Robust to real gyro noise: PX4 SIH's |omega| has a median of 0.10 and a p90 of 0.20
rad/s in a hover, so single samples above a threshold are normal. The window is steady
when the *median* |omega| is below ``max_rate_rad_s`` and the throttle's p10-p90 spread is
below ``max_spread``; the hover throttle is the window's median throttle. Only an
unusable sample (non-finite, idle or full throttle, time going back) restarts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HoverParams:
    duration_s: float = 2.0  # the window
    max_rate_rad_s: float = 0.2  # median |omega| over the window
    min_samples: int = 10
    max_spread: float = 0.05  # p90 - p10 of the window's throttles

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0 or self.min_samples < 1:
            raise ValueError("hover measurement needs duration_s > 0 and min_samples >= 1")
        if not (self.max_rate_rad_s > 0.0 and self.max_spread > 0.0):
            raise ValueError("max_rate_rad_s and max_spread must be > 0")


@dataclass(frozen=True)
class HoverEstimate:
    samples: tuple[tuple[float, float, float], ...] = ()  # (t_s, throttle, |omega|)

    def add(self, t_s: float, throttle: float, rate_norm_rad_s: float,
            p: HoverParams) -> HoverEstimate:
        """Add one sample to the window (the oldest leave once the rest spans it)."""
        if not (math.isfinite(throttle) and 0.02 < throttle < 0.98
                and math.isfinite(rate_norm_rad_s)):
            return HoverEstimate()
        s = self.samples
        if s and t_s <= s[-1][0]:
            return self if t_s == s[-1][0] else HoverEstimate()  # duplicate / time back
        s = (*s, (t_s, float(throttle), float(rate_norm_rad_s)))
        k = 0
        while k + 1 < len(s) and s[k + 1][0] <= t_s - p.duration_s:
            k += 1
        return HoverEstimate(s[k:])

    def _stats(self) -> tuple[float, float, float]:
        a = np.array(self.samples)
        lo, hi = np.percentile(a[:, 1], [10.0, 90.0])
        return float(np.median(a[:, 1])), float(hi - lo), float(np.median(a[:, 2]))

    def problem(self, p: HoverParams) -> str | None:
        """Why the window is not a steady hover yet (None: done)."""
        s = self.samples
        span = s[-1][0] - s[0][0] if s else 0.0
        if len(s) < p.min_samples or span < p.duration_s:
            return (f"{span:.1f} of {p.duration_s:g} s of ATTITUDE_TARGET collected "
                    f"({len(s)} samples, daemon.hover.min_samples {p.min_samples})")
        _, spread, rate = self._stats()
        if rate > p.max_rate_rad_s:
            return (f"not steady: median |omega| {rate:.2f} rad/s > "
                    f"daemon.hover.max_rate_rad_s {p.max_rate_rad_s:g}")
        if spread > p.max_spread:
            return (f"not steady: throttle spread (p90 - p10) {spread:.3f} > "
                    f"daemon.hover.max_spread {p.max_spread:g}")
        return None

    def done(self, t_s: float, p: HoverParams) -> bool:
        return self.problem(p) is None

    @property
    def n(self) -> int:
        return len(self.samples)

    @property
    def throttle(self) -> float:
        return self._stats()[0] if self.samples else math.nan
