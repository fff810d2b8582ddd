"""Sink monitor (pure): the vehicle going down faster than the law's thrust explains.

The paper's law measures neither velocity nor thrust (section 2): a thrust the law
overestimates (a configured hover throttle 20 % too low, a battery sagging, a payload
picked up) makes the vehicle sink at up to 2 m/s^2 for seconds before the image shows
it. Flown in the fault matrix before this monitor existed, a 20 % thrust loss lost
2.0 m (after convergence) and 3.0 m (from the engage: the ground) of height before the
target left the view and the target-lost monitor handed over. The autopilot does
measure the vertical speed (its estimator, baro + IMU: ``VFR_HUD.climb``), so while the
law flies, the daemon compares it with the thrust it sends. Either condition trips:

- **thrust deficit**: over the last ``window_s`` the measured downward acceleration
  exceeds the thrust model's by more than ``deficit_m_s2`` while the vehicle sinks
  faster than ``min_sink_m_s``. The model is the daemon's thrust map
  (:class:`companion.link.autopilot.ThrustMap`, linear through the hover point):
  ``a_model = g (1 - (throttle / hover_throttle) cos(roll) cos(pitch))`` (NED, down
  positive), integrated over the window against the measured change of the sink speed.
  With the in-flight hover estimate on (companion.daemon.hover_adapt, :func:`sample`),
  the hover point is the estimate's upper bound (1.35 x the engage value: the most
  sinking the estimate may explain, 2.5 m/s^2 more than normal flight shows) and the
  limit ``estimate_deficit_m_s2`` (0.8 m/s^2, 8 % of g): what is left beyond the bound
  is the law's to absorb, and the law alone absorbs about 10 % (the sweep of
  configs/realistic.yaml converged from -10 % without the estimate). Measured in
  simulation (tests/test_sim_one_controller.py): -40 % and -45 % trip at the first
  window, 0.15 s (-40 % took 0.3 s, sinking at 0.89 m/s, with the 1.5 limit); -30 %
  (0.55 m/s^2 beyond the bound in the linear model) trips at 0.65 s.
- **sink speed**: faster than ``max_sink_m_s`` at ``consecutive`` samples in a row (a
  backstop that needs no model).

The thresholds without the estimate and what they rest on (the fault matrix's bounds were
written first and not changed; the deficit limit was 1.0 m/s^2 in a first trial, raised
to 1.5 before the committed runs so that a 10 % model error stays well inside it):

- **what it must not trip on**: the intended flights (the scene table's converging runs,
  docs/figures/bench_scenes.txt) and a thrust-model error the law still absorbs: the
  hover measurement's 1-2 %, an uncompensated battery sag or thrust-curve error of up to
  10 % (the sweep of configs/realistic.yaml converges at -10 %, with a sink of 0.85 m/s
  and a largest window deficit of 1.15 m/s^2). ``deficit_m_s2`` 1.5 m/s^2 is 15 % of g
  (and 7 standard deviations of the window's deficit under 0.03 m/s of estimator noise,
  ``tests/test_sink.py``). Beyond, the law sinks the vehicle by metres before the image
  shows it (2.3 m in two seconds at 20 %, ``tests/test_sim_one_controller.py``): -15 %
  passes the 1 m/s backstop 0.8 s after the engage, -20 % trips the deficit at 0.15 s;
- **how fast**: a failsafe loses at most 0.3 m of height (tests/fault_matrix_rows.py
  ``FS_SINK_M``). At a 20 % thrust loss (1.96 m/s^2) the mean deficit of a 0.2 s window
  passes 1.5 m/s^2 once about 3/4 of the window follows the onset, when the vehicle sinks
  at ~0.3 m/s (past ``min_sink_m_s`` 0.2 m/s at 0.1 s) and has lost ~0.02 m: the trip
  comes 0.15-0.2 s after the onset (the sample's phase); the autopilot's hold brakes from
  there. VFR_HUD is asked for at 20 Hz (:data:`companion.link.autopilot.SINK_SAMPLE_HZ`)
  so that a window holds 4 samples;
- **the backstop**: ``max_sink_m_s`` 1.0 m/s is PX4's default descent limit
  (MPC_Z_VEL_MAX_DN) and 1.5 x the largest sink of any converging run of the scene
  table (0.68 m/s, the forward 1 m target at 8 m, with the hover estimate; 0.55 m/s
  before it; docs/figures/bench_scenes.txt).

State in, state out: no clocks; the caller passes the autopilot time of each sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

from companion.daemon import hover_adapt


@dataclass(frozen=True)
class SinkParams:
    enabled: bool = True
    deficit_m_s2: float = 1.5  # measured downward acceleration beyond the thrust model's
    # the same, with the hover estimate on, beyond the model at the estimate's bound
    estimate_deficit_m_s2: float = 0.8
    window_s: float = 0.2
    min_sink_m_s: float = 0.2  # the deficit counts only while sinking faster than this
    max_sink_m_s: float = 1.0  # sinking faster than this trips, model or not
    consecutive: int = 2  # samples in a row beyond max_sink_m_s
    stale_s: float = 1.0  # no vertical speed for this long: an engage waits

    def __post_init__(self) -> None:
        for k in ("deficit_m_s2", "estimate_deficit_m_s2", "window_s", "min_sink_m_s",
                  "max_sink_m_s", "stale_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{k} = {v} must be > 0")
        if self.consecutive < 1:
            raise ValueError("consecutive must be >= 1")
        if not self.min_sink_m_s < self.max_sink_m_s:
            raise ValueError("min_sink_m_s must be below max_sink_m_s")


def model_accel_down_m_s2(throttle: float, hover_throttle: float, roll_rad: float,
                          pitch_rad: float, gravity_m_s2: float) -> float:
    """The downward (NED z) acceleration the thrust map predicts for a throttle."""
    return gravity_m_s2 * (1.0 - throttle / hover_throttle
                           * math.cos(roll_rad) * math.cos(pitch_rad))


@dataclass(frozen=True)
class SinkState:
    # (t_s, sink_m_s, a_model_m_s2) over the window, oldest first
    samples: tuple[tuple[float, float, float], ...] = ()
    over: int = 0  # consecutive samples beyond max_sink_m_s
    tripped: str | None = None  # cause, once tripped (latched)
    deficit_m_s2: float = math.nan  # the window's last deficit (logged)


def update(s: SinkState, p: SinkParams, t_s: float, sink_m_s: float,
           a_model_m_s2: float, limit_m_s2: float | None = None) -> SinkState:
    """One vertical-speed sample (down positive) and the model's acceleration then;
    ``limit_m_s2``: the deficit that trips (default ``p.deficit_m_s2``). A non-finite
    sample or time going back restarts the window (it is the caller's to count); once
    tripped the state stays tripped."""
    lim = p.deficit_m_s2 if limit_m_s2 is None else limit_m_s2
    if s.tripped is not None or not p.enabled:
        return s
    if not (math.isfinite(t_s) and math.isfinite(sink_m_s) and math.isfinite(a_model_m_s2)):
        return SinkState()
    if s.samples and t_s <= s.samples[-1][0]:
        return s if t_s == s.samples[-1][0] else SinkState()
    smp = (*s.samples, (t_s, sink_m_s, a_model_m_s2))
    k = 0
    while k + 1 < len(smp) and smp[k + 1][0] <= t_s - p.window_s:
        k += 1
    smp = smp[k:]
    over = s.over + 1 if sink_m_s > p.max_sink_m_s else 0
    if over >= p.consecutive:
        return SinkState(smp, over, f"sinking at {sink_m_s:.2f} m/s > daemon.sink."
                         f"max_sink_m_s {p.max_sink_m_s:g} (the autopilot's vertical speed)")
    span = t_s - smp[0][0]
    deficit = math.nan
    if len(smp) >= 3 and span >= 0.5 * p.window_s - 1e-9:  # (float rounding of the times)
        model_dv = sum(0.5 * (a0 + a1) * (t1 - t0)
                       for (t0, _, a0), (t1, _, a1) in pairwise(smp))
        deficit = (sink_m_s - smp[0][1] - model_dv) / span
        if deficit > lim and sink_m_s > p.min_sink_m_s:
            key = "deficit_m_s2" if limit_m_s2 is None else "estimate_deficit_m_s2"
            return SinkState(smp, over, (
                f"thrust below the model: sinking at {sink_m_s:.2f} m/s, accelerating "
                f"{deficit:.2f} m/s^2 faster than the thrust sent explains (> daemon.sink."
                f"{key} {lim:g}; a hover throttle set too low, a battery sagging or a "
                "payload?)"), deficit)
    return SinkState(smp, over, None, deficit)


def sample(sk: SinkState, p: SinkParams, ha: hover_adapt.HoverAdaptState,
           hp: hover_adapt.HoverAdaptParams, t_s: float, sink_m_s: float, throttle: float,
           roll_rad: float, pitch_rad: float, gravity_m_s2: float
           ) -> tuple[SinkState, hover_adapt.HoverAdaptState]:
    """One vertical-speed sample for the hover estimate and then the monitor, as the
    daemon and the simulator take it: the estimate moves first; the monitor's model is
    the thrust map at the estimate's bound (the most sinking the estimate may explain),
    and its limit ``estimate_deficit_m_s2`` (``deficit_m_s2`` with the estimate off, the
    bound then being the engage value)."""
    ha = hover_adapt.update(ha, hp, t_s, sink_m_s, throttle, roll_rad, pitch_rad,
                            gravity_m_s2)
    a = model_accel_down_m_s2(throttle, hover_adapt.bound_hover_throttle(ha, hp), roll_rad,
                              pitch_rad, gravity_m_s2)
    return update(sk, p, t_s, sink_m_s, a, p.estimate_deficit_m_s2 if hp.enabled
                  else None), ha
