"""The companion's configuration: the ``controller:`` section of a YAML file, loaded once
into frozen dataclasses and validated at load (see :mod:`companion.configtools`).

The observer gains are checked against the paper's conditions (12) for the configured
``sigma`` (the lower bound of Q assumed by the proof). A violation is refused with the
condition that failed, unless ``allow_unproven_gains: true``; then
:attr:`ControllerConfig.unproven` lists the violations so that the daemon warns at start
and logs that it runs outside the proof.

Example (the paper's section 4)::

    controller:
      vehicle_mass_kg: 5.0
      sigma: 0.3
      gains: {k1: 0.1, k2: 0.1, k3: 0.1, kappa_rho: 0.01, kappa_a: 0.01, kappa0: 0.1}
      observer: {k: 1.0, gamma1: 1.0, gamma2: 1.0, lam: 0.015}
      desired:
        normal_W: [1, 0, 0]
        marks_W_m: [[0, 0.5, -3.5], [0, -0.5, -3.5], [0, -0.5, -2.5], [0, 0.5, -2.5]]
        xi_star_W_m: [-3, 0, -3]
      heading: {source: target}    # compass-free yaw (default); autopilot: the paper's R
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from companion.configtools import ConfigError, apply_overrides, build, load_yaml
from companion.ibvs.backstepping import ControlGains
from companion.ibvs.features import FeatureError, image_length_scale
from companion.ibvs.heading import (
    DesiredView,
    HeadingGains,
    desired_bearings_W,
    fix_noise_gain,
)
from companion.ibvs.law import LawParams, Limits, Projection, b_star_from_pose
from companion.ibvs.normalise import (
    DesiredScales,
    NormalisedGains,
    desired_scales,
    normalised_control_gains,
    observer_bandwidth_rad_s,
)
from companion.ibvs.observer import ObserverGains, check_conditions_12, gain_coefficients
from companion.ibvs.tilt import MIN_MARKS as TILT_MIN_MARKS
from companion.ibvs.tilt import TiltParams
from companion.ibvs.tilt import fix_noise_gains as tilt_fix_noise_gains
from companion.ibvs.wander import WanderParams


def _positive(**kv: float) -> None:
    for k, v in kv.items():
        if not v > 0.0:
            raise ValueError(f"{k} = {v} must be > 0")


@dataclass(frozen=True)
class ObserverConfig:
    """Observer gains of eq. (11): ``k``, ``gamma1``, ``gamma2``, ``lam`` (lambda); or
    ``design: pole_placement`` with ``bandwidth_rad_s`` (all observer poles at
    ``-bandwidth``; outside the proof, see docs/derivation.md)."""

    k: float = 1.0
    gamma1: float = 1.0
    gamma2: float = 1.0
    lam: float = 0.015
    design: str = "paper"
    bandwidth_rad_s: float = 0.0

    def __post_init__(self) -> None:
        _positive(k=self.k, gamma1=self.gamma1, gamma2=self.gamma2, lam=self.lam)
        if self.gamma1**2 + self.gamma2**2 >= 8.0:
            raise ValueError("gamma1^2 + gamma2^2 must be < 8 (eq. 11's denominator)")
        if self.design not in ("paper", "pole_placement"):
            raise ValueError(f"design must be 'paper' or 'pole_placement', got {self.design!r}")
        if self.design == "pole_placement" and not self.bandwidth_rad_s > 0.0:
            raise ValueError("design pole_placement needs bandwidth_rad_s > 0")

    def gains(self) -> ObserverGains:
        return ObserverGains(k=self.k, gamma1=self.gamma1, gamma2=self.gamma2, lam=self.lam,
                             design=self.design, bandwidth_rad_s=self.bandwidth_rad_s)


@dataclass(frozen=True)
class LimitsConfig:
    """Command saturation. Rates in rad/s; thrust as a ratio of the hover thrust."""

    rate_max_rad_s: float = 1.0
    yaw_rate_max_rad_s: float = 0.5
    thrust_min_over_hover: float = 0.3
    thrust_max_over_hover: float = 1.8
    thrust_rate_max_over_hover_1_s: float = 2.0  # |dT/dt| / T_hover [1/s]

    def __post_init__(self) -> None:
        _positive(rate_max_rad_s=self.rate_max_rad_s, yaw_rate_max_rad_s=self.yaw_rate_max_rad_s,
                  thrust_min_over_hover=self.thrust_min_over_hover,
                  thrust_rate_max_over_hover_1_s=self.thrust_rate_max_over_hover_1_s)
        if not self.thrust_min_over_hover < 1.0 < self.thrust_max_over_hover:
            raise ValueError("need thrust_min_over_hover < 1 < thrust_max_over_hover")


@dataclass(frozen=True)
class EstimatesConfig:
    """Initial adaptive estimates from a guess of the target size ``l = sqrt(area)``
    (``a^0 = 1/(m l)``, ``rho^0 = m l``), with projection onto
    ``[a^0 / ratio, a^0 ratio]`` and ``[rho^0 / ratio, rho^0 ratio]``."""

    target_size_guess_m: float | None = None  # None: from desired.marks_W_m
    projection_ratio: float = 5.0

    def __post_init__(self) -> None:
        if self.target_size_guess_m is not None:
            _positive(target_size_guess_m=self.target_size_guess_m)
        if not self.projection_ratio > 1.0:
            raise ValueError("projection_ratio must be > 1")


@dataclass(frozen=True)
class DesiredConfig:
    """The desired image: ``b_star_W`` directly (e.g. from ``companion teach``), or the
    target's known geometry and the desired position ``xi_star_W_m``."""

    normal_W: tuple[float, float, float]
    marks_W_m: tuple[tuple[float, float, float], ...] | None = None
    xi_star_W_m: tuple[float, float, float] | None = None
    b_star_W: tuple[float, float, float] | None = None
    # the desired image's unit bearings in the world frame (``companion teach``); with
    # ``b_star_W`` they give the compass-free heading (``heading.source: target``)
    bearings_W: tuple[tuple[float, float, float], ...] | None = None
    yaw_deg: float | None = None  # heading to hold; None: facing the target

    def __post_init__(self) -> None:
        n = np.asarray(self.normal_W, dtype=float)
        if abs(float(np.linalg.norm(n)) - 1.0) > 1e-6:
            raise ValueError(f"normal_W = {self.normal_W} must be a unit vector")
        if self.b_star_W is None and (self.marks_W_m is None or self.xi_star_W_m is None):
            raise ValueError("give b_star_W, or marks_W_m and xi_star_W_m")
        if self.marks_W_m is not None and len(self.marks_W_m) < 3:
            raise ValueError("marks_W_m needs at least 3 marks")
        if self.bearings_W is not None and len(self.bearings_W) < 3:
            raise ValueError("bearings_W needs at least 3 marks")

    def bearings(self) -> np.ndarray | None:
        """The desired image's unit world-frame bearings: ``bearings_W``, else from the
        marks seen from ``xi_star_W_m`` when b* comes from that pose too; else None."""
        if self.bearings_W is not None:
            return np.asarray(self.bearings_W, dtype=float)
        if self.b_star_W is None and self.marks_W_m is not None and \
                self.xi_star_W_m is not None:
            return desired_bearings_W(np.asarray(self.marks_W_m, dtype=float),
                                      np.asarray(self.xi_star_W_m, dtype=float))
        return None


HEADING_SOURCES = ("target", "autopilot")


@dataclass(frozen=True)
class HeadingConfig:
    """Where the features' inertial frame takes its yaw (docs/derivation.md section 8).
    ``target`` (the default, compass-free): from the image of the target against the
    desired image, fused with the gyro (``companion.ibvs.heading``); ``autopilot``: the
    autopilot's yaw estimate, as the paper's ``R``. Gains of the complementary filter:
    ``correction_gain_1_s`` pulls the heading to the image fix, ``bias_gain_1_s2``
    estimates the gyro's yaw-rate bias (0: off); an image whose best match leaves an rms
    residual above ``max_misfit`` of the image's angular radius gives no fix (the gyro
    carries the heading). Both gains are for a fix whose noise gain
    (``companion.ibvs.heading.fix_noise_gain``) is at most ``fix_noise_gain_ref`` (a
    1 m square 3 m in front of a forward camera: 18.7); a noisier desired image (a smaller
    or farther target) scales them down (``HeadingGains.for_fix_noise``).

    With ``fix_noise_adaptive`` (the default) the scaling follows the fix's noise as
    estimated in flight instead (companion.ibvs.fix_noise; the prior is the view's noise
    gain times ``prior_bearing_noise_rad``, which gives the scaling above), up to
    ``correction_gain_max_1_s``: a sharper camera than assumed gets a faster heading.

    With ``source: target`` and 4 or more marks the frame's roll and pitch come from the
    target too (companion.ibvs.tilt): the offsets of the image's tilt from the
    autopilot's follow a first-order filter per axis, gain ``tilt_gain_1_s min(1,
    (tilt_noise_ref_deg / sigma)^2)``, raised to ``sqrt(q / (sigma^2 dt_frame))`` where
    the autopilot's tilt error wanders (``q``: companion.ibvs.wander, from
    ``tilt_wander_prior_deg2_s``), up to ``tilt_wander_gain_max_1_s min(1,
    (tilt_wander_noise_ref_deg / sigma)^2)``, for the axis' per-fix noise ``sigma``,
    estimated in flight over ``noise_window_s`` (the prior: the view's noise gain,
    ``companion.ibvs.tilt.fix_noise_gains``, times ``prior_bearing_noise_rad``);
    ``tilt_gain_1_s: 0`` keeps the autopilot's roll and pitch. Each axis' fix is weighted
    at least as a Kalman filter of a constant offset would weigh it, from the prior std
    ``tilt_offset_prior_deg`` (the autopilot's level error and the camera mount's; 0:
    the gains alone). A fix more than ``max_tilt_offset_deg`` off the autopilot's tilt
    is not used."""

    source: str = "target"
    correction_gain_1_s: float = 0.2
    bias_gain_1_s2: float = 0.01
    max_misfit: float = 0.1
    fix_noise_gain_ref: float = 20.0
    # gains x (ref / noise gain) ** this, beyond ref: 0.5, so that the image's integrator
    # rejects a gyro bias (docs/derivation.md section 10); 1, the white-noise optimum,
    # only with the bias from a stable autopilot heading (autopilot_bias_time_s)
    fix_noise_exponent: float = 0.5
    # the gains follow the fixes' noise, estimated in flight (companion.ibvs.fix_noise)
    fix_noise_adaptive: bool = True
    correction_gain_max_1_s: float = 1.0
    noise_window_s: float = 5.0
    prior_bearing_noise_rad: float = 1e-3  # the noise priors: the views' gains x this
    # roll and pitch from the target: per axis the noise rule tilt_gain_1_s min(1,
    # (tilt_noise_ref_deg / sigma)^2), raised where the autopilot's tilt error wanders
    # (companion.ibvs.wander: sqrt(q / (sigma^2 dt_frame)); PX4 SIH's EKF 20-40 1/s) up to
    # tilt_wander_gain_max_1_s min(1, (tilt_wander_noise_ref_deg / sigma)^2);
    # tilt_wander_adaptive false: the noise rule alone (session 26)
    tilt_gain_1_s: float = 10.0
    tilt_noise_ref_deg: float = 0.05
    tilt_wander_adaptive: bool = True
    tilt_wander_gain_max_1_s: float = 40.0
    tilt_wander_noise_ref_deg: float = 0.1
    tilt_wander_block_s: float = 1.0
    tilt_wander_window_s: float = 20.0
    tilt_wander_prior_deg2_s: float = 0.01
    # the information-weighted start: the prior std of a constant tilt offset (the
    # autopilot's level error); 0: the gains alone (session 28)
    tilt_offset_prior_deg: float = 1.0
    max_tilt_offset_deg: float = 10.0
    # the gyro's yaw-rate bias from the autopilot's heading (companion.ibvs.yaw_bias):
    # the low-pass time constant (e.g. 120, with fix_noise_exponent 1); 0, the default:
    # the image's integrator alone. Only for an autopilot heading whose rate is steady
    # (a GPS yaw, a settled compass): the SITL EKFs' headings still moved by 0.5-1.7
    # mrad/s in the first minute of servoing (docs/derivation.md section 8)
    autopilot_bias_time_s: float = 0.0

    def __post_init__(self) -> None:
        if self.source not in HEADING_SOURCES:
            raise ValueError(f"source must be one of {list(HEADING_SOURCES)}, got "
                             f"{self.source!r}")
        if not 0.0 < self.correction_gain_1_s <= 10.0:
            raise ValueError("correction_gain_1_s must be in (0, 10]")
        if not 0.0 <= self.bias_gain_1_s2 <= self.correction_gain_1_s**2:
            raise ValueError("bias_gain_1_s2 must be in [0, correction_gain_1_s^2] (an "
                             "underdamped filter beyond)")
        if not 0.0 < self.max_misfit <= 0.5:
            raise ValueError("max_misfit must be in (0, 0.5]")
        if not (math.isfinite(self.fix_noise_gain_ref) and self.fix_noise_gain_ref > 0.0):
            raise ValueError("fix_noise_gain_ref must be finite and > 0")
        if not 0.0 <= self.fix_noise_exponent <= 1.0:
            raise ValueError("fix_noise_exponent must be in [0, 1]")
        if not 0.0 <= self.tilt_gain_1_s <= 10.0:
            raise ValueError("tilt_gain_1_s must be in [0, 10] (0: the autopilot's roll "
                             "and pitch)")
        if not 0.0 <= self.tilt_wander_gain_max_1_s <= 50.0:
            raise ValueError("tilt_wander_gain_max_1_s must be in [0, 50] (50: each fix "
                             "taken whole at 50 Hz)")
        if not 0.0 < self.tilt_wander_noise_ref_deg <= 5.0:
            raise ValueError("tilt_wander_noise_ref_deg must be in (0, 5]")
        if not 0.0 < self.tilt_noise_ref_deg <= 5.0:
            raise ValueError("tilt_noise_ref_deg must be in (0, 5]")
        if not 0.1 <= self.tilt_wander_block_s <= 10.0:
            raise ValueError("tilt_wander_block_s must be in [0.1, 10]")
        if not self.tilt_wander_block_s <= self.tilt_wander_window_s <= 600.0:
            raise ValueError("tilt_wander_window_s must be in [tilt_wander_block_s, 600]")
        if not 0.0 <= self.tilt_wander_prior_deg2_s <= 100.0:
            raise ValueError("tilt_wander_prior_deg2_s must be in [0, 100]")
        if not 0.1 <= self.noise_window_s <= 120.0:
            raise ValueError("noise_window_s must be in [0.1, 120]")
        if not 0.0 < self.prior_bearing_noise_rad <= 0.1:
            raise ValueError("prior_bearing_noise_rad must be in (0, 0.1]")
        if not self.correction_gain_1_s <= self.correction_gain_max_1_s <= 10.0:
            raise ValueError("correction_gain_max_1_s must be in [correction_gain_1_s, 10]")
        if not 0.0 <= self.tilt_offset_prior_deg <= 10.0:
            raise ValueError("tilt_offset_prior_deg must be in [0, 10] (0: the gains alone)")
        if not 0.0 < self.max_tilt_offset_deg <= 30.0:
            raise ValueError("max_tilt_offset_deg must be in (0, 30]")
        if not (self.autopilot_bias_time_s == 0.0 or 1.0 <= self.autopilot_bias_time_s <=
                600.0):
            raise ValueError("autopilot_bias_time_s must be 0 (off) or in [1, 600] s")

    def gains(self, view: DesiredView) -> HeadingGains:
        """The filter's gains for the desired image ``view``."""
        g = HeadingGains(self.correction_gain_1_s, self.bias_gain_1_s2, self.max_misfit,
                         autopilot_bias_time_s=self.autopilot_bias_time_s)
        sb = self.prior_bearing_noise_rad
        gh = fix_noise_gain(view)
        if self.fix_noise_adaptive:
            # k_p x min(max / k_p, (ref x sb / sigma) ** exponent), sigma estimated in
            # flight from the prior (gh x sb): the prior gives for_fix_noise's gains
            # wherever gh >= ref
            g = replace(g, noise_ref_rad=self.fix_noise_gain_ref * sb,
                        noise_exponent=self.fix_noise_exponent,
                        max_scale=self.correction_gain_max_1_s / self.correction_gain_1_s,
                        noise_window_s=self.noise_window_s, prior_var_rad2=(gh * sb) ** 2)
        else:
            g = g.for_fix_noise(gh, self.fix_noise_gain_ref, self.fix_noise_exponent)
        if self.tilt_gain_1_s == 0.0 or view.n_marks < TILT_MIN_MARKS:
            return g
        gr, gp = tilt_fix_noise_gains(view)
        wander = WanderParams(self.tilt_wander_block_s, self.tilt_wander_window_s,
                              self.tilt_wander_prior_deg2_s * math.radians(1.0) ** 2,
                              self.tilt_wander_gain_max_1_s,
                              math.radians(self.tilt_wander_noise_ref_deg)) \
            if self.tilt_wander_adaptive else None
        return replace(g, tilt=TiltParams(
            self.tilt_gain_1_s, math.radians(self.tilt_noise_ref_deg), self.noise_window_s,
            math.radians(self.max_tilt_offset_deg), ((sb * gr) ** 2, (sb * gp) ** 2),
            wander, math.radians(self.tilt_offset_prior_deg) ** 2))


@dataclass(frozen=True)
class TuningConfig:
    """Scene-normalised gains (the default; docs/derivation.md section 10,
    companion.ibvs.normalise): ``k1 = depth_rate_1_s / lambda_min(Q*)``,
    ``kappa0 = (inner_rate_1_s - k3) / lambda_max(M3* M3*^T)`` at the desired image,
    ``k2``, ``k3``, ``kappa_rho``, ``kappa_a`` as given; a pole-placement observer's
    bandwidth raised by ``lambda_min(Q*) / observer_lambda_ref`` (at most
    ``observer_speedup_max`` times, never lowered). ``controller.gains`` (raw gains,
    e.g. the paper's) replaces it."""

    depth_rate_1_s: float = 0.2
    k2_1_s: float = 0.5
    k3_1_s: float = 0.5
    inner_rate_1_s: float = 40.0
    kappa_rho: float = 0.01
    kappa_a: float = 0.01
    observer_lambda_ref: float = 0.4
    observer_speedup_max: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.observer_lambda_ref) and self.observer_lambda_ref > 0.0):
            raise ValueError("observer_lambda_ref must be finite and > 0")
        if not (math.isfinite(self.observer_speedup_max) and
                1.0 <= self.observer_speedup_max <= 10.0):
            raise ValueError("observer_speedup_max must be in [1, 10]")

    def spec(self) -> NormalisedGains:
        return NormalisedGains(self.depth_rate_1_s, self.k2_1_s, self.k3_1_s,
                               self.inner_rate_1_s, self.kappa_rho, self.kappa_a)


@dataclass(frozen=True)
class ControllerConfig:
    """The ``controller:`` section. The backstepping gains are ``gains`` (raw, as the
    paper's) or, without them, the scene-normalised design of ``tuning`` (the default)."""

    vehicle_mass_kg: float
    observer: ObserverConfig
    desired: DesiredConfig
    gains: ControlGains | None = None  # raw eqs. (23), (33), (38), (29), (39)
    tuning: TuningConfig | None = None  # the normalised design (default when no gains)
    sigma: float = 0.3  # lower bound of Q assumed by (9) and (12)
    allow_unproven_gains: bool = False
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    estimates: EstimatesConfig = field(default_factory=EstimatesConfig)
    gravity_m_s2: float = 9.81
    rate_hz: float = 50.0  # setpoint tick (the law integrates at every tick)
    yaw_gain_1_s: float = 1.0
    heading: HeadingConfig = field(default_factory=HeadingConfig)
    # a frame up to this old (tick time - capture time) is predicted to the tick's time
    # (docs/derivation.md section 9); 0: frames used as if current (the paper)
    frame_prediction_max_s: float = 0.5
    # the nonlinear damping of (38) takes M3 low-passed with this time constant: the
    # camera noise of M3 and of delta3 no longer meet in its mean (docs/derivation.md
    # section 13); 0: this step's M3 (the paper)
    damping_filter_s: float = 0.3
    unproven: tuple[str, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        _positive(vehicle_mass_kg=self.vehicle_mass_kg, sigma=self.sigma,
                  gravity_m_s2=self.gravity_m_s2, rate_hz=self.rate_hz,
                  yaw_gain_1_s=self.yaw_gain_1_s)
        if not (math.isfinite(self.frame_prediction_max_s)
                and 0.0 <= self.frame_prediction_max_s <= 2.0):
            raise ValueError(f"frame_prediction_max_s must be in [0, 2] s, got "
                             f"{self.frame_prediction_max_s}")
        if not (math.isfinite(self.damping_filter_s) and 0.0 <= self.damping_filter_s <= 5.0):
            raise ValueError(f"damping_filter_s must be in [0, 5] s, got "
                             f"{self.damping_filter_s}")
        bad = check_conditions_12(self.observer.gains(), self.sigma)
        if bad and not self.allow_unproven_gains:
            raise ValueError(
                "observer gains break the paper's conditions (12): " + "; ".join(bad)
                + " (set allow_unproven_gains: true to run outside the proof)"
            )
        object.__setattr__(self, "unproven", tuple(bad))
        if self.gains is not None and self.tuning is not None:
            raise ValueError("give raw gains or tuning (the normalised design), not both")
        if self.gains is None and self.tuning is None:
            object.__setattr__(self, "tuning", TuningConfig())
        if self.tuning is not None:
            self.tuning.spec()  # validates
            if not self.tuning.inner_rate_1_s <= self.rate_hz:
                raise ValueError(f"tuning.inner_rate_1_s = {self.tuning.inner_rate_1_s} "
                                 f"exceeds rate_hz = {self.rate_hz}: the discrete inner "
                                 "loop needs inner_rate / rate_hz <= 1 (unstable beyond 2)")
            if self.desired.bearings() is None:
                raise ValueError("tuning (the normalised gains) needs the desired image's "
                                 "bearings: desired.marks_W_m with xi_star_W_m, or "
                                 "desired.bearings_W; or give raw gains")
        if self.heading.source == "target" and self.desired.bearings() is None:
            raise ValueError(
                "heading.source: target (compass-free yaw) needs the desired image's "
                "bearings: desired.marks_W_m with xi_star_W_m, or desired.bearings_W with "
                "b_star_W (`companion teach` records both); or set heading.source: "
                "autopilot")

    @property
    def normalised(self) -> bool:
        """The gains (and the monitors' thresholds) follow the desired image."""
        return self.tuning is not None

    @cached_property
    def desired_scales(self) -> DesiredScales:
        """``lambda_min(Q*)``, ``lambda_max(Q0*)`` of the desired image."""
        b = self.desired.bearings()
        if b is None:
            raise ValueError("the desired image's bearings are needed for its scales")
        return desired_scales(b, np.asarray(self.desired.normal_W, dtype=float))

    @cached_property
    def control_gains(self) -> ControlGains:
        """The backstepping gains: raw ``gains``, or the normalised design for this
        desired image, vehicle mass and target-size guess."""
        if self.gains is not None:
            return self.gains
        assert self.tuning is not None
        rho0, _a0 = self.initial_estimates()
        return normalised_control_gains(self.tuning.spec(), self.desired_scales, rho0,
                                        gain_coefficients(self.observer_gains))

    @cached_property
    def observer_gains(self) -> ObserverGains:
        """The observer's gains: as configured, or with the normalised design a
        pole-placement bandwidth that follows the desired image (TuningConfig)."""
        g = self.observer.gains()
        t = self.tuning
        if t is None or g.design != "pole_placement":
            return g
        return replace(g, bandwidth_rad_s=observer_bandwidth_rad_s(
            g.bandwidth_rad_s, self.desired_scales.lambda_min_Q, t.observer_lambda_ref,
            t.observer_speedup_max))

    def desired_view(self) -> DesiredView | None:
        """The desired image for the compass-free heading (None: the autopilot's yaw)."""
        if self.heading.source != "target":
            return None
        b = self.desired.bearings()
        assert b is not None  # validated
        return DesiredView.of(b, np.asarray(self.desired.normal_W, dtype=float))

    @property
    def hover_thrust_N(self) -> float:
        return self.vehicle_mass_kg * self.gravity_m_s2

    def target_size_m(self) -> float:
        """The guess of ``l = sqrt(area)`` used for the initial estimates."""
        if self.estimates.target_size_guess_m is not None:
            return self.estimates.target_size_guess_m
        if self.desired.marks_W_m is None:
            raise ValueError("estimates.target_size_guess_m is needed without marks_W_m")
        return image_length_scale(np.asarray(self.desired.marks_W_m, dtype=float))

    def initial_estimates(self) -> tuple[float, float]:
        """``(rho^0, a^0)``."""
        ml = self.vehicle_mass_kg * self.target_size_m()
        return ml, 1.0 / ml

    def b_star_W(self) -> np.ndarray:
        d = self.desired
        if d.b_star_W is not None:
            return np.asarray(d.b_star_W, dtype=float)
        return b_star_from_pose(np.asarray(d.marks_W_m, dtype=float),
                                np.asarray(d.normal_W, dtype=float),
                                np.asarray(d.xi_star_W_m, dtype=float))

    def law_params(self, T_hover_N: float | None = None) -> LawParams:
        """The law's parameters; thrust limits scale with the hover thrust (measured
        before engaging when given, else ``m g``)."""
        Th = self.hover_thrust_N if T_hover_N is None else T_hover_N
        rho0, a0 = self.initial_estimates()
        r = self.estimates.projection_ratio
        lim = self.limits
        eta = np.asarray(self.desired.normal_W, dtype=float)
        yaw = self.desired.yaw_deg
        yaw_sp = np.radians(yaw) if yaw is not None else float(np.arctan2(eta[1], eta[0]))
        return LawParams(
            observer=self.observer_gains,
            control=self.control_gains,
            limits=Limits(rate_max_rad_s=lim.rate_max_rad_s,
                          yaw_rate_max_rad_s=lim.yaw_rate_max_rad_s,
                          thrust_min_N=lim.thrust_min_over_hover * Th,
                          thrust_max_N=lim.thrust_max_over_hover * Th,
                          thrust_rate_max_N_s=lim.thrust_rate_max_over_hover_1_s * Th),
            projection=Projection(rho_min=rho0 / r, rho_max=rho0 * r, a_min=a0 / r,
                                  a_max=a0 * r),
            mass_kg=self.vehicle_mass_kg,
            gravity_m_s2=self.gravity_m_s2,
            b_star_W=self.b_star_W(),
            eta_W=eta,
            yaw_gain_1_s=self.yaw_gain_1_s,
            yaw_sp_rad=yaw_sp,
            nominal_dt_s=1.0 / self.rate_hz,
            max_prediction_s=self.frame_prediction_max_s,
            damping_filter_s=self.damping_filter_s,
        )


def load_controller(path_or_dict: str | os.PathLike[str] | dict[str, Any],
                    overrides: dict[str, Any] | None = None) -> ControllerConfig:
    """Load and validate the ``controller:`` section; ``overrides`` maps dotted keys
    (``gains.k1``) to values, applied before validation (``--set key=value``)."""
    if isinstance(path_or_dict, dict):
        src, data = "<dict>", path_or_dict
    else:
        src, data = os.fspath(path_or_dict), load_yaml(path_or_dict)
    raw = data.get("controller")
    if raw is None:
        raise ConfigError(src, "controller", "required section missing")
    raw = apply_overrides(raw, overrides or {}, src, "controller")
    cfg = build(ControllerConfig, raw, src, "controller")
    try:
        cfg.b_star_W()
        cfg.target_size_m()
        cfg.desired_view()
        cfg.control_gains  # noqa: B018 (the normalised design, validated at load)
    except (FeatureError, ValueError) as exc:
        raise ConfigError(src, "controller.desired", str(exc)) from None
    return cfg
