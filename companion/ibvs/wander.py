"""How fast the autopilot's tilt error wanders, estimated in flight (pure): the gain of
the features' roll and pitch from the target (companion.ibvs.tilt) follows it.

The offset ``o = (roll, pitch)_image - (roll, pitch)_autopilot`` is the autopilot's tilt
error seen through the image fix's noise. Modelled per axis as a random walk of
intensity ``q`` (rad^2/s) measured at each new frame with the per-fix noise variance
``r`` (companion.ibvs.fix_noise), the offset filter's steady Kalman gain is

    k = sqrt(q / (r dt_frame))        (1/s; dt_frame: the frames' interval)

so an estimator whose error moves by a degree within seconds (PX4 1.15 SIH: ``q`` 9e-5
rad^2/s in roll, 2e-5 in pitch, docs/sitl.md) is corrected within a frame or two, and
one whose error is a constant bias (ArduCopter SITL, the simulator) only slowly, which
keeps the fixes' noise out of the frame (a tilt error moves the features as a position
error of distance x angle).

``q`` comes from the means of the offsets over blocks of ``block_s``: for a random
walk, two block means ``s`` apart (centre to centre) differ with variance
``q (s - block_s / 3) + r (1 / n1 + 1 / n2)``. Each pair gives the sample
``(D^2 - r (1 / n1 + 1 / n2)) / (s - block_s / 3)`` (unclipped, so that a still offset
averages to 0, not to its noise), averaged from a prior worth ``PRIOR_BLOCKS`` samples
and then exponentially over ``window_s``. The gain takes ``q`` less three times the
average's own noise (``sqrt(2) r (1 / n1 + 1 / n2) / (s - block_s / 3)`` a sample, through the
average's weight): a noisy fix (a forward camera's pitch far away, the simulator's
camera) must show a wander beyond its noise before it is trusted faster.

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

#: the prior intensity's weight, in block pairs
PRIOR_BLOCKS = 3
#: fewest new fixes in a block (fewer: the block is skipped)
MIN_FIXES = 3
#: the gain takes q less this many times the average's own noise
SD_GUARD = 3.0


@dataclass(frozen=True)
class WanderParams:
    """The blocks' length, the average's time constant, the prior intensity, and the
    gain's cap ``gain_max min(1, noise_ref^2 / r)`` (companion.ibvs.tilt.noise_rule)."""

    block_s: float
    window_s: float
    prior_q_rad2_s: float
    gain_max_1_s: float
    noise_ref_rad: float


@dataclass(frozen=True)
class Wander:
    """Each axis' random-walk intensity (rad^2/s, the average: may be slightly negative
    for a still offset), the frames' interval, the block being summed and the last
    complete block's mean, centre and count."""

    q_rad2_s: tuple[float, float]
    q_sd_rad2_s: tuple[float, float] = (0.0, 0.0)  # the average's noise (0: the prior)
    clock_s: float = 0.0  # time since the start (the sum of the ticks' dt)
    dt_frame_s: float | None = None
    t_frame_s: float | None = None  # the last new frame's clock
    t0_s: float | None = None  # the current block's first fix
    sum_rad: tuple[float, float] = (0.0, 0.0)
    n: int = 0
    last_mean_rad: tuple[float, float] | None = None
    last_centre_s: float = 0.0
    last_n: int = 0
    pairs: int = 0

    @staticmethod
    def start(p: WanderParams) -> Wander:
        return Wander((p.prior_q_rad2_s, p.prior_q_rad2_s))

    def gains_1_s(self, p: WanderParams, var_rad2: tuple[float, ...]) -> tuple[float, float]:
        """Per axis ``sqrt(q / (r dt_frame))`` for the per-fix noise variances
        ``var_rad2`` (module docstring; uncapped); 0 before the frames' interval is
        known."""
        dt = self.dt_frame_s
        if dt is None:
            return (0.0, 0.0)
        return tuple(math.sqrt(max(q - SD_GUARD * sd, 0.0) / max(r * dt, 1e-300)) for q, sd, r in
                     zip(self.q_rad2_s, self.q_sd_rad2_s, var_rad2, strict=True))  # type: ignore[return-value]

    def tick(self, dt_s: float) -> Wander:
        """Only the time passes (a frame seen before, or a fix not used)."""
        return replace(self, clock_s=self.clock_s + max(0.0, dt_s))

    def update(self, dt_s: float, o_rad: tuple[float, float], new_frame: bool,
               var_rad2: tuple[float, ...], p: WanderParams) -> Wander:
        """With this tick's offsets ``o_rad`` (a usable fix), ``dt_s`` after the last
        tick; a frame seen before adds nothing but the time."""
        if not new_frame:
            return self.tick(dt_s)
        t_s = self.clock_s + max(0.0, dt_s)
        dt = self.dt_frame_s
        if self.t_frame_s is not None and t_s > self.t_frame_s:
            step = t_s - self.t_frame_s
            # the frames' interval: an average over about a second of frames
            dt = step if dt is None else dt + min(1.0, step / p.block_s) * (step - dt)
        t0 = t_s if self.t0_s is None else self.t0_s
        s = (self.sum_rad[0] + o_rad[0], self.sum_rad[1] + o_rad[1])
        n = self.n + 1
        w = Wander(self.q_rad2_s, self.q_sd_rad2_s, t_s, dt, t_s, t0, s, n,
                   self.last_mean_rad, self.last_centre_s, self.last_n, self.pairs)
        if t_s - t0 < p.block_s:
            return w
        return w._close_block(t_s, var_rad2, p)

    def _close_block(self, t_s: float, var_rad2: tuple[float, ...], p: WanderParams
                     ) -> Wander:
        assert self.t0_s is not None
        if self.n < MIN_FIXES:  # too few fixes to be a mean: begin anew
            return Wander(self.q_rad2_s, self.q_sd_rad2_s, t_s, self.dt_frame_s,
                          self.t_frame_s, None, (0.0, 0.0), 0, self.last_mean_rad,
                          self.last_centre_s, self.last_n, self.pairs)
        mean = (self.sum_rad[0] / self.n, self.sum_rad[1] / self.n)
        centre = 0.5 * (self.t0_s + t_s)
        q, sd = self.q_rad2_s, self.q_sd_rad2_s
        pairs = self.pairs
        if self.last_mean_rad is not None:
            sep = centre - self.last_centre_s - (t_s - self.t0_s) / 3.0
            if sep > 0.0:
                pairs += 1
                wt = min(1.0, max(p.block_s / p.window_s, 1.0 / (pairs + PRIOR_BLOCKS)))
                inv_n = 1.0 / self.n + 1.0 / self.last_n
                q = tuple(qa + wt * (((m - lm) ** 2 - r * inv_n) / sep - qa) for qa, m, lm, r in
                          zip(q, mean, self.last_mean_rad, var_rad2, strict=True))  # type: ignore[assignment]
                # an exponential average's noise: a sample's times sqrt(wt / (2 - wt)),
                # times sqrt(1.5) for neighbouring samples sharing a block (their squares
                # correlate by 1/4; measured: tests/test_wander.py)
                f = math.sqrt(1.5 * wt / (2.0 - wt)) * math.sqrt(2.0) * inv_n / sep
                sd = (f * var_rad2[0], f * var_rad2[1])
        return Wander(q, sd, t_s, self.dt_frame_s, self.t_frame_s, None, (0.0, 0.0), 0,
                      mean, centre, self.n, pairs)
