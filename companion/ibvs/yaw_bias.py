"""The gyro's yaw-rate bias from the autopilot's heading (a departure from the paper:
docs/derivation.md section 8, "The gyro's bias from the autopilot's heading").

The compass-free heading (companion.ibvs.heading) propagates with the gyro and learns
the gyro's bias from the image's fixes alone. Where the target gives the heading only
through perspective (a forward camera 8 m from a 1 m square: fixes of 7 deg), that
bias is learnt from noise, and the filter's gains must stay high enough to reject it
(``heading.fix_noise_exponent``). The autopilot's own heading does not share the bias:
its estimator removes it (PX4's EKF2 and ArduPilot's EKF3 carry delta-angle biases, fixed
by the compass or GPS yaw). Its offset from the target's heading is what the compass
gets wrong, and is left to the image; its rate is what this module takes.

Per tick, the gyro's Euler yaw increment (the heading's trapezoid) minus the
autopilot's yaw increment is one sample of the bias times ``dt``. The estimate is their
time-weighted mean against a prior of zero bias worth :data:`PRIOR_S` of samples
(``sum d / (sum dt + PRIOR_S)``: the difference of the two headings' ends over the
time) until the low-pass's time constant ``time_s`` is the larger weight, then that
low-pass. A tick whose difference exceeds what a bias within the projection
``max_bias`` and the estimators' jitter (:data:`JITTER_RAD`) can give is not a rate
sample: an estimator reset (EKF yaw reset, a compass switch), an attitude repeated by a
stale tick, or a yaw that is noise; it is left out, and the anchor moves on, so the sums
stay consistent. A garbage yaw therefore passes a sample only by chance (about 0.2 % of
uniform noise), each worth ``dt / (sum dt + PRIOR_S)``.

What it needs: an autopilot heading whose error is steady, so that its rate is
bias-free (a GPS yaw, a compass long settled). It is therefore an option, off by
default (``heading.autopilot_bias_time_s: 0``): both SITL EKFs' headings moved by
0.5-1.7 mrad/s in the first minute of flight, the size of the gyro biases, and a
heading that wanders costs a far target more than this gives (docs/derivation.md
section 8). An estimator without yaw aiding drifts at its own residual bias: never
with it. Used with ``heading.fix_noise_exponent: 1`` (the white-noise gains).

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.frames import wrap_pi

#: the gyro's and the autopilot's yaw increments may differ by this within a tick
#: beyond the bias (their estimators' jitter; ATTITUDE's yaw is a float)
JITTER_RAD = math.radians(0.2)
#: the prior of zero bias, worth this many seconds of samples
PRIOR_S = 1.0


@dataclass(frozen=True)
class AutopilotBias:
    """The estimate: ``bias_rad_s`` (gyro's Euler yaw rate - the autopilot's), the
    autopilot's yaw at the last tick (NaN before one), the sample time so far, and how
    many ticks were left out (resets, stale or noisy yaw)."""

    bias_rad_s: float = 0.0
    yaw_prev_rad: float = math.nan
    time_s: float = 0.0
    left_out: int = 0

    def update(self, dt_s: float, gyro_inc_rad: float, yaw_ap_rad: float,
               time_const_s: float, max_bias_rad_s: float) -> AutopilotBias:
        """After a tick of ``dt_s`` in which the gyro turned by ``gyro_inc_rad`` and the
        autopilot reports ``yaw_ap_rad`` (module docstring); a non-finite yaw leaves the
        estimate and the anchor as they are."""
        if not math.isfinite(yaw_ap_rad):
            return self
        b, t, n = self.bias_rad_s, self.time_s, self.left_out
        if math.isfinite(self.yaw_prev_rad) and dt_s > 0.0:
            d = gyro_inc_rad - wrap_pi(yaw_ap_rad - self.yaw_prev_rad)
            if abs(d) > max_bias_rad_s * dt_s + JITTER_RAD:
                n += 1
            else:
                t += dt_s
                w = min(1.0, max(dt_s / time_const_s, dt_s / (t + PRIOR_S)))
                b = min(max(b + w * (d / dt_s - b), -max_bias_rad_s), max_bias_rad_s)
        return AutopilotBias(b, yaw_ap_rad, t, n)


#: the estimate before any sample (and without the autopilot's bias: zero throughout)
NO_AUTOPILOT_BIAS = AutopilotBias()
