"""In-flight hover-throttle estimate (pure): the thrust map follows the thrust the
vehicle really gives.

The daemon turns the law's thrust into a throttle through the hover throttle measured
before the engage (:class:`companion.link.autopilot.ThrustMap`). The paper's law assumes
the thrust it commands is the thrust applied (section 2: ``T`` is an input). A hover
throttle 20 % too low, a battery sagging or a payload breaks that: the vehicle gets 20 %
less thrust than the law believes and sinks 2.3 m before the image feedback alone
recovers it (``tests/test_sim_one_controller.py``). The autopilot measures the vertical
speed (``VFR_HUD.climb``), which the sink monitor already reads, so the daemon estimates
the hover throttle from it while the law flies. This is a departure from the print at
the actuator edge, not in the law: docs/derivation.md section 11.

The estimate is an adaptive observer of the vertical speed (NED, down positive). With
``u = throttle cos(roll) cos(pitch)`` the thrust map predicts the downward acceleration
``g (1 - u / h)``; a prediction ``v_hat`` of the sink speed follows it, and ``h`` is a
proportional-integral correction on the prediction error ``e = v - v_hat``::

    v_hat' = g (1 - u / h) + l e                       (observer, l = leak_1_s)
    h_int' = h_int (omega^2 / g) e                     (integral part)
    h      = h_int (1 + k_p e / g),  k_p = max(0, 2 zeta omega - l)

Near hover (``u ~ h_true``) the true acceleration is ``g (1 - u / h_true)``, so the
prediction error obeys ``e'' + 2 zeta omega e' + omega^2 e = 0`` (while ``k_p > 0``) and
``h -> h_true``: ``omega`` and ``zeta`` (``damping``) set how fast the map follows a
thrust change. The proportional part also takes back the sink speed the error built up
meanwhile (``v`` returns to the law's ``v_hat``, which forgets at ``l``), so a vehicle
that starts to sink is stopped, not only kept from sinking faster. The bandwidth is
``engage_bandwidth_rad_s`` at the first sample and relaxes to ``bandwidth_rad_s``
(:func:`bandwidth_rad_s`): at the shipped 0.2 rad/s ``k_p`` is 0 and the estimate is a
slow integral of the error, little moved by the estimator's noise. A prediction error
beyond the boost threshold (a thrust step mid-flight) starts the schedule again; the
threshold is ``boost_error_m_s`` or ``boost_over_rms`` times the prediction error's rms
over ``noise_window_s``, whichever is larger (each sample counted at most at the
threshold), so an estimator whose vertical speed is rough (PX4 SIH's EKF: 0.06 m/s rms,
0.2 m/s peaks of the prediction error) does not boost the bandwidth on its own noise. A
constant bias of the estimator's vertical speed is absorbed by ``v_hat`` (it starts at
the first sample) and does not move ``h``; a drift of ``b`` m/s^2 moves ``h`` by ``b / g``
of itself. ``h`` stays within ``max_change`` of the hover throttle at the engage (and
inside the thrust map's range): what lies beyond is the sink monitor's
(:func:`bound_hover_throttle`), which then compares the vertical speed with the bound's
model, the most sinking the estimate may explain.

State in, state out: no clocks; the caller passes the autopilot time of each sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from companion.link.autopilot import HOVER_THROTTLE_MAX, HOVER_THROTTLE_MIN


@dataclass(frozen=True)
class HoverAdaptParams:
    enabled: bool = True
    # omega of the estimate's error dynamics: engage_bandwidth_rad_s at the first sample,
    # relaxing to bandwidth_rad_s with time constant engage_decay_s
    bandwidth_rad_s: float = 0.2
    engage_bandwidth_rad_s: float = 6.0
    engage_decay_s: float = 1.0
    damping: float = 0.8  # zeta: 2 zeta omega = k_p + leak_1_s
    leak_1_s: float = 0.8  # how fast v_hat forgets a velocity the estimate did not explain
    max_change: float = 0.35  # |h / h_engage - 1| at most
    max_gap_s: float = 0.5  # a longer gap between samples restarts v_hat (h is kept)
    # a prediction error beyond this restarts the engage bandwidth's schedule (a thrust
    # step mid-flight: a battery sagging at once, a payload); 5 x the 0.03 m/s of noise
    boost_error_m_s: float = 0.15
    # ... or this many times the prediction error's rms over noise_window_s, if larger
    boost_over_rms: float = 5.0
    noise_window_s: float = 10.0

    def __post_init__(self) -> None:
        for k, lo, hi in (("bandwidth_rad_s", 0.0, 20.0), ("engage_bandwidth_rad_s", 0.0, 20.0),
                          ("engage_decay_s", 0.0, 600.0), ("damping", 0.0, 5.0),
                          ("leak_1_s", 0.0, 10.0),
                          ("max_change", 0.0, 0.9), ("max_gap_s", 0.0, 5.0),
                          ("boost_error_m_s", 0.0, 10.0), ("boost_over_rms", 0.0, 100.0),
                          ("noise_window_s", 0.0, 600.0)):
            v = getattr(self, k)
            if not (math.isfinite(v) and lo < v <= hi):
                raise ValueError(f"{k} = {v} must be in ({lo}, {hi}]")


@dataclass(frozen=True)
class HoverAdaptState:
    h_engage: float  # the hover throttle the law engaged with
    h: float  # the estimate the thrust map uses: h_int (1 + k_p e / g)
    h_int: float  # its integral part
    t_s: float | None = None  # the last sample's time
    t0_s: float | None = None  # the bandwidth schedule's start: the first sample, or a boost
    v_hat_m_s: float = 0.0  # predicted sink speed (down positive)
    u_prev: float = math.nan  # the last sample's throttle cos(roll) cos(pitch)
    e_var_m2_s2: float = 0.0  # the prediction error's mean square (each sample capped)
    n_e: int = 0  # prediction errors in it so far


def start(h_engage: float) -> HoverAdaptState:
    return HoverAdaptState(h_engage, h_engage, h_engage)


def limits(s: HoverAdaptState, p: HoverAdaptParams) -> tuple[float, float]:
    """The range the estimate keeps to (only the engage value when disabled)."""
    if not p.enabled:
        return s.h_engage, s.h_engage
    return (max(HOVER_THROTTLE_MIN, s.h_engage * (1.0 - p.max_change)),
            min(HOVER_THROTTLE_MAX, s.h_engage * (1.0 + p.max_change)))


def bound_hover_throttle(s: HoverAdaptState, p: HoverAdaptParams) -> float:
    """The largest hover throttle the estimate may reach: the sink monitor's model uses
    it, so that it trips only on a thrust deficit the estimate cannot absorb."""
    return limits(s, p)[1]


def update(s: HoverAdaptState, p: HoverAdaptParams, t_s: float, sink_m_s: float,
           throttle: float, roll_rad: float, pitch_rad: float, gravity_m_s2: float
           ) -> HoverAdaptState:
    """One vertical-speed sample (down positive) with the throttle last sent and the
    attitude then. A non-finite sample is skipped; a gap or time going back restarts
    the prediction at the sample."""
    if not p.enabled:
        return s
    u = throttle * math.cos(roll_rad) * math.cos(pitch_rad)
    if not (math.isfinite(t_s) and math.isfinite(sink_m_s) and math.isfinite(u)):
        return s
    if s.t_s is None or not 0.0 < t_s - s.t_s <= p.max_gap_s:
        return replace(s, t_s=t_s, t0_s=t_s if s.t0_s is None else s.t0_s,
                       v_hat_m_s=sink_m_s, u_prev=u)
    assert s.t0_s is not None
    dt = t_s - s.t_s
    u_mean = 0.5 * (s.u_prev + u)  # the throttle between the two samples
    v_pred = s.v_hat_m_s + gravity_m_s2 * (1.0 - u_mean / s.h) * dt
    e = sink_m_s - v_pred
    thr = max(p.boost_error_m_s, p.boost_over_rms * math.sqrt(s.e_var_m2_s2))
    t0 = t_s if abs(e) > thr else s.t0_s
    n_e = s.n_e + 1  # a running mean, then an average over the window
    w_e = min(1.0, max(dt / p.noise_window_s, 1.0 / n_e))
    e_var = s.e_var_m2_s2 + w_e * (min(e * e, thr * thr) - s.e_var_m2_s2)
    w = bandwidth_rad_s(p, t_s - t0)
    v_hat = v_pred + min(1.0, p.leak_1_s * dt) * e
    lo, hi = limits(s, p)
    g = gravity_m_s2
    h_int = min(hi, max(lo, s.h_int * (1.0 + w * w / g * e * dt)))
    k_p = max(0.0, 2.0 * p.damping * w - p.leak_1_s)
    h = min(hi, max(lo, h_int * (1.0 + k_p / g * e)))
    return HoverAdaptState(s.h_engage, h, h_int, t_s, t0, v_hat, u, e_var, n_e)


def bandwidth_rad_s(p: HoverAdaptParams, since_first_s: float) -> float:
    """omega, ``since_first_s`` after the schedule's start: fast at the engage, where the
    hover error is largest (a hover throttle set 20 % off, sinking at once), and slow
    after, where the estimator's noise would move the thrust map (docs/derivation.md
    section 11: with 0.03 m/s of vertical-speed noise the height's std over 40-120 s
    was 5.5 mm at 1 rad/s with a 0.3 1/s leak, 1.7 mm at 0.5 rad/s and 0.8 1/s, 0.4 mm
    with the estimate off; PX4 SIH's EKF, whose vertical speed is 0.3 m/s off for
    seconds, wandered the height by 3-6 cm at 0.5 rad/s, 1.1-1.2 cm at the shipped 0.2)."""
    return p.bandwidth_rad_s + (p.engage_bandwidth_rad_s - p.bandwidth_rad_s) \
        * math.exp(-max(0.0, since_first_s) / p.engage_decay_s)
