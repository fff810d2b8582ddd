"""The per-fix noise of an image fix, estimated in flight (pure): the features' frame
takes its heading (companion.ibvs.heading) and its roll and pitch (companion.ibvs.tilt)
from the target, through filters whose gains follow how much each fix scatters.

What is averaged is half the squared difference of a quantity the vehicle's motion
cancels in, taken at consecutive frames: for roll and pitch the fix minus the
autopilot's estimate of the same angle (whose error moves far slower than a frame), for
the heading the fix minus the gyro-propagated estimate (the innovation; the
autopilot's yaw is not used). The difference is then the fix's noise twice. A tick
faster than the camera sees the same frame again (the same capture time): no sample.
The average starts at a prior (the view's noise gain times an assumed bearing noise)
worth ``PRIOR_DIFFS`` samples, runs as the mean of the samples, and continues as an
exponential average over ``window_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.frames import wrap_pi as wrap

#: the prior variance's weight, in samples
PRIOR_DIFFS = 3


@dataclass(frozen=True)
class FixNoise:
    """Each axis' per-fix noise variance (rad^2), the last new frame's values (None
    before one) and the samples averaged so far."""

    var_rad2: tuple[float, ...]
    last_rad: tuple[float, ...] | None = None
    n: int = 0

    def update(self, x_rad: tuple[float, ...], dt_s: float, window_s: float,
               new_frame: bool) -> FixNoise:
        """With this tick's values ``x_rad``, ``dt_s`` after the last tick; a frame seen
        before gives no sample (module docstring)."""
        if not new_frame:
            return self
        last = self.last_rad
        if last is None:
            return FixNoise(self.var_rad2, x_rad, self.n)
        n = self.n + 1
        w = min(1.0, max(max(0.0, dt_s) / window_s, 1.0 / (n + PRIOR_DIFFS)))
        var = tuple(v + w * (0.5 * wrap(o - p) ** 2 - v)
                    for v, o, p in zip(self.var_rad2, x_rad, last, strict=True))
        return FixNoise(var, x_rad, n)
