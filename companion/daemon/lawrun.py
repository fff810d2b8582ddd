"""The law as the daemon runs it, one tick at a time (pure: no clocks, sockets or files).

This is the single place where a tick's logged inputs become a command, so that
``companion run`` and ``companion replay`` (companion/logs/replay.py) execute the same
code on the same numbers:

- :class:`TickInput` is exactly what a law tick consumes: the tick time (whole
  microseconds of the autopilot clock), ATTITUDE's roll/pitch/yaw and body rates as
  received (float32 values), the bearings already re-expressed in the current body frame
  (rounded to float32), the hover throttle (float32), whether the law engages at this
  tick and the frame's age (tick time - capture time, float32). The daemon rounds to
  those precisions *before* use, and logs the record (see
  :func:`companion.daemon.logmsgs.input_message`), so a replay reproduces the commands bit
  for bit: the float32 rounding is far below the sensors' noise (1e-7 rad of bearing).
- :func:`features` computes a tick's features in the features' inertial frame: roll and
  pitch from the autopilot, corrected at low frequency by the target's view of them (4
  or more marks: companion.ibvs.tilt), yaw from the target (``controller.heading.source:
  target``, the default: the compass-free heading of companion.ibvs.heading, fused with
  the gyro over the session; docs/derivation.md section 8), or the autopilot's attitude
  (``autopilot``). These estimates are functions of the session's logged inputs, so
  replay reproduces them; the autopilot's yaw is used only to pick among the symmetric
  matches of a symmetric target at the session's first tick.
- :func:`start`, :func:`step` and :func:`command` are the paper's law (companion.ibvs)
  plus the daemon's additions: the failsafe monitors, the attitude-tracking correction
  and the newtons-to-throttle map.

The simulator (``sim-bridge simulate``, ``sweep``) runs these same functions on one
vehicle, and ``sim-bridge basin`` on a batch of vehicles at once: every field of
:class:`TickInput` but ``t_s``, ``hover_throttle`` and ``init`` may then carry a leading
batch dimension (``rpy_rad`` three arrays, ``omega_B_rad_s`` (B, 3), ``p_B`` (B, N, 3));
the law's non-finite checks are then the caller's (entries are screened, not raised),
and the failsafe state is a :class:`~companion.daemon.failsafe.FailsafeBatch`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from companion.config import ControllerConfig, load_controller
from companion.configtools import ConfigError, build
from companion.daemon import failsafe
from companion.daemon.attitude import AttitudeTracker
from companion.daemon.failsafe import FailsafeBatch, FailsafeParams, FailsafeState
from companion.frames import euler_to_R_WB, wrap_pi
from companion.ibvs.features import FeatureError, Features, compute_features
from companion.ibvs.heading import (
    DesiredView,
    HeadingGains,
    HeadingState,
    heading_fix,
    heading_start,
    heading_update,
)
from companion.ibvs.law import LawError, LawInput, LawOutput, LawParams, LawState, init_state
from companion.ibvs.law import step as law_step
from companion.ibvs.law_kernels import compile_all as compile_law_kernels
from companion.ibvs.tilt import AttitudeFix, TiltState, attitude_fix, tilt_update
from companion.link.autopilot import ThrustMap

if TYPE_CHECKING:
    from companion.daemon.config import DaemonConfig

Array = NDArray[np.float64]

#: capture times this close are the same frame (the logged age is float32: 2e-9 s)
SAME_CAPTURE_S = 1e-4


def f32(x: object) -> Array:
    """Round to float32 and back (the precision the tlog keeps)."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def tick_time_s(t_s: float) -> float:
    """A tick time in whole microseconds (DEBUG_FLOAT_ARRAY.time_usec keeps it exactly)."""
    return round(t_s * 1e6) * 1e-6


@dataclass(frozen=True)
class TickInput:
    t_s: float  # autopilot clock, whole microseconds
    rpy_rad: tuple[float, float, float]  # ATTITUDE roll, pitch, yaw (ZYX, NED/FRD)
    omega_B_rad_s: tuple[float, float, float]  # ATTITUDE rollspeed, pitchspeed, yawspeed
    p_B: Array  # (n, 3) unit bearings in the current body frame, float32-rounded
    hover_throttle: float  # float32-rounded
    init: bool  # the law engages at this tick
    # the frame's age at t_s (t_s - its capture time), float32-rounded; the law predicts
    # the measurement over it (companion.ibvs.law.predicted_q); 0: a current frame
    age_s: float = 0.0

    @cached_property
    def R_WB(self) -> Array:  # once per tick: features, step and command all use it
        return euler_to_R_WB(*self.rpy_rad)

    @property
    def batched(self) -> bool:
        return self.R_WB.ndim > 2


@dataclass(frozen=True)
class SessionParams:
    """What the law needs beyond its inputs, from the run's configuration."""

    law: LawParams
    controller: ControllerConfig
    failsafe: FailsafeParams
    tracking: bool
    tracking_gain_1_s: float
    tracking_integral_1_s2: float

    @staticmethod
    def from_daemon(controller: ControllerConfig, d: DaemonConfig, attitude_stale_s: float
                    ) -> SessionParams:
        """The session parameters of a run: its controller, the daemon's failsafe and
        tracking keys, and the link's ``attitude_stale_s``."""
        return SessionParams.from_config(controller, d.failsafe, d.attitude_tracking,
                                         d.attitude_tracking_gain_1_s,
                                         d.attitude_tracking_integral_1_s2, attitude_stale_s)

    @staticmethod
    def from_config(controller: ControllerConfig, failsafe_p: FailsafeParams, tracking: bool,
                    tracking_gain_1_s: float, tracking_integral_1_s2: float,
                    attitude_stale_s: float) -> SessionParams:
        lp = controller.law_params(T_hover_N=controller.hover_thrust_N)
        # the law's kernels compiled (numba, when installed) or loaded from their cache
        # now, before the first tick; a no-op after the first session of a process
        compile_law_kernels()
        # the law may integrate over any gap the daemon tolerates without ATTITUDE (the
        # autopilot held the last setpoint meanwhile, as the law's zero-order hold assumes)
        gap = attitude_stale_s + 2.0 / controller.rate_hz
        lp = replace(lp, max_dt_s=max(lp.max_dt_s, gap))
        # the monitors' thresholds follow the desired image with the normalised gains
        sc = controller.desired_scales if controller.normalised else None
        fs = failsafe_p.resolved(sc.lambda_min_Q if sc else None,
                                 sc.lambda_max_Q0 if sc else None)
        return SessionParams(lp, controller, fs, tracking, tracking_gain_1_s,
                             tracking_integral_1_s2)

    @cached_property
    def desired_view(self) -> DesiredView | None:  # None: the autopilot's yaw
        return self.controller.desired_view()

    @cached_property
    def heading_gains(self) -> HeadingGains | None:  # None: the autopilot's yaw
        v = self.desired_view
        return None if v is None else self.controller.heading.gains(v)


@dataclass(frozen=True)
class Session:
    """The law's state while servoing."""

    law: LawState
    fs: FailsafeState | FailsafeBatch
    tracker: AttitudeTracker | None
    omega_law_prev_B_rad_s: Array
    t_start_s: float
    heading: HeadingState | None = None  # the compass-free heading (None: autopilot yaw)
    # the monitors' thresholds of this session (FailsafeParams.for_session); None: the
    # session parameters' own
    failsafe: FailsafeParams | None = None


@dataclass(frozen=True)
class TickFeatures(Features):
    """A tick's features with the inertial frame they were computed in."""

    R_WB: Array  # the features' frame: the tick's roll and pitch, yaw from the heading
    heading: HeadingState | None  # the heading estimate at this tick (None: autopilot yaw)
    heading_prev: HeadingState | None  # the estimate it advanced (None: the first fix)
    heading_offset_rad: float  # estimated heading - the autopilot's yaw, (-pi, pi]


@dataclass(frozen=True)
class Command:
    out: LawOutput
    omega_law_B_rad_s: Array
    omega_sent_B_rad_s: Array  # law + attitude-tracking correction
    tracking_corr_B_rad_s: Array
    throttle: float


_FEATURE_FIELDS = tuple(f.name for f in fields(Features))


def frame(inp: TickInput, sp: SessionParams, prev: HeadingState | None
          ) -> tuple[Array, HeadingState | None]:
    """The features' inertial frame ``R_WB`` at this tick and the heading estimate:
    advanced from ``prev`` (the session's), or started from this image alone; with the
    autopilot's yaw, ``inp.R_WB``. Raises FeatureError when a first fix is impossible."""
    view = sp.desired_view
    if view is None or inp.batched:  # a batch (basin) keeps the autopilot's yaw
        return inp.R_WB, None
    roll, pitch, yaw_ap = inp.rpy_rad
    g = sp.heading_gains
    assert g is not None  # a desired view has its gains
    off = (0.0, 0.0) if prev is None else prev.tilt_offset_rad
    # the heading is fixed and propagated in the frame's tilt: the autopilot's plus the
    # offsets estimated from the target so far (companion.ibvs.tilt)
    roll_f, pitch_f = roll + off[0], pitch + off[1]
    # a new frame (another capture time than the last fused): the fix noise's sample
    t_cap = inp.t_s - inp.age_s
    new = prev is None or not abs(t_cap - prev.t_cap_s) < SAME_CAPTURE_S
    fix = heading_fix(inp.p_B, roll_f, pitch_f, view,
                      yaw_ap if prev is None else prev.yaw_rad, g.max_misfit)
    if prev is None:
        if not fix.ok:
            raise FeatureError(f"no heading relative to the target: {fix.reason}")
        h = heading_start(inp.t_s, roll_f, pitch_f, inp.omega_B_rad_s, fix, g, t_cap, yaw_ap)
    else:
        h = heading_update(prev, inp.t_s, roll_f, pitch_f, inp.omega_B_rad_s, fix, g, new,
                           t_cap, yaw_ap)
    if g.tilt is not None:
        b_k, eta_k = view.kernel_args  # the view's arrays as the kernels take them, once
        af = attitude_fix(np.asarray(inp.p_B)[list(fix.match)], b_k, eta_k,
                          (roll_f, pitch_f, fix.yaw_rad)) \
            if fix.ok else AttitudeFix(math.nan, math.nan, math.nan, fix.reason)
        ts = TiltState.start(g.tilt) if prev is None or prev.tilt is None else prev.tilt
        dt = 0.0 if prev is None else inp.t_s - prev.t_s
        h = replace(h, tilt=tilt_update(ts, dt, af, roll, pitch, g.tilt, new))
    return h.R_WB(roll, pitch), h


def features(inp: TickInput, sp: SessionParams, sess: Session | None,
             check: bool = True) -> TickFeatures:
    """The features of a tick, in the session's frame (:func:`frame`): ``sess`` is the
    running session, None before and at engage (the frame of this tick alone). Raises
    FeatureError on a degenerate image or, without a session, no heading fix. A batch
    passes ``check=False`` and screens with :func:`companion.ibvs.features.features_valid`;
    it keeps the autopilot's yaw (the heading fix is per vehicle)."""
    prev = sess.heading if sess is not None else None
    R, h = frame(inp, sp, prev)
    n_B = np.swapaxes(R, -1, -2) @ np.asarray(sp.controller.desired.normal_W, dtype=float)
    f = compute_features(inp.p_B, n_B, check=check)
    off = 0.0 if h is None else wrap_pi(h.yaw_rad - inp.rpy_rad[2])
    return TickFeatures(**{k: getattr(f, k) for k in _FEATURE_FIELDS}, R_WB=R, heading=h,
                        heading_prev=prev, heading_offset_rad=off)


def _for_session(sp: SessionParams, s: Session | None, inp: TickInput, feats: Features
                 ) -> TickFeatures:
    """``feats`` when computed for this session's heading at this tick, else recomputed
    (a caller that passed other features gets the session's)."""
    prev = s.heading if s is not None else None
    if isinstance(feats, TickFeatures) and inp.batched:
        return feats
    if isinstance(feats, TickFeatures) and (feats.heading_prev is prev or (
            feats.heading is prev and (prev is None or prev.t_s == inp.t_s))):
        return feats
    return features(inp, sp, s)


def start(sp: SessionParams, inp: TickInput, feats: Features) -> Session:
    """Engage: the law's initial state at this tick (the heading from this image)."""
    c = sp.controller
    rho0, a0 = c.initial_estimates()
    f = _for_session(sp, None, inp, feats)
    R = f.R_WB
    law = init_state(LawInput(inp.t_s, f, R, np.asarray(inp.omega_B_rad_s)), sp.law,
                     c.hover_thrust_N, rho0, a0)
    tr = AttitudeTracker.start(R, inp.t_s, sp.tracking_gain_1_s, sp.tracking_integral_1_s2) \
        if sp.tracking else None
    fs = FailsafeBatch.start(R.shape[:-2]) if inp.batched else FailsafeState()
    return Session(law, fs, tr, np.zeros(R.shape[:-2] + (3,)), inp.t_s, f.heading,
                   sp.failsafe.for_session(f.lambda_min_Q))


def step(sp: SessionParams, s: Session, inp: TickInput, feats: Features
         ) -> tuple[LawOutput | None, str | None, Session]:
    """One law step and the failsafe monitors: ``(output, fault, session with the
    monitors and the heading advanced)``; a fault (non-finite result, bad time step) gives
    no output. The law's state advances only with :func:`command` (when the output is
    sent)."""
    batch = inp.batched
    try:
        f = _for_session(sp, s, inp, feats)
        out = law_step(s.law, LawInput(inp.t_s, f, f.R_WB, np.asarray(inp.omega_B_rad_s),
                                       inp.age_s), sp.law, check=not batch)
    except (LawError, FeatureError) as exc:
        return None, str(exc), s
    d1 = np.linalg.norm(out.terms.delta1, axis=-1)
    fp = s.failsafe or sp.failsafe
    if isinstance(s.fs, FailsafeBatch):
        fs: FailsafeState | FailsafeBatch = failsafe.update_batch(
            s.fs, fp, inp.t_s, np.asarray(f.lambda_min_Q), out.saturated, d1)
    else:
        fs = failsafe.update(s.fs, fp, inp.t_s, float(f.lambda_min_Q),
                             bool(out.saturated), float(d1))
    return out, None, replace(s, fs=fs, heading=f.heading)


def command(sp: SessionParams, s: Session, inp: TickInput, out: LawOutput
            ) -> tuple[Session, Command]:
    """The setpoint that is sent for ``out``, and the session after sending it."""
    omega_law = np.asarray(out.setpoint.omega_B_rad_s, dtype=float)
    corr = np.zeros_like(omega_law)
    tr = s.tracker
    if tr is not None:
        R = out.state.R_WB  # the step's frame (the autopilot's tilt, corrected by the target)
        tr = tr.advance(inp.t_s, s.omega_law_prev_B_rad_s, R)
        corr = tr.correction()
    tm = ThrustMap(inp.hover_throttle, sp.controller.hover_thrust_N)
    thr = tm.throttle(out.setpoint.thrust_N)
    cmd = Command(out, omega_law, omega_law + corr, corr, thr)
    return Session(out.state, s.fs, tr, omega_law, s.t_start_s, s.heading, s.failsafe), cmd


# ------------------------------------------------------------------ configuration record
def params_json(sp: SessionParams, attitude_stale_s: float) -> str:
    """The session's configuration as JSON (embedded in the tlog for replay)."""
    ctl = asdict(sp.controller)
    ctl.pop("unproven", None)
    return json.dumps({"format": 1, "controller": ctl, "failsafe": asdict(sp.failsafe),
                       "attitude_tracking": sp.tracking,
                       "attitude_tracking_gain_1_s": sp.tracking_gain_1_s,
                       "attitude_tracking_integral_1_s2": sp.tracking_integral_1_s2,
                       "attitude_stale_s": attitude_stale_s}, sort_keys=True)


def params_from_json(text: str, src: str, overrides: dict[str, Any] | None = None
                     ) -> SessionParams:
    """Inverse of :func:`params_json`; ``overrides`` maps dotted keys to values as
    ``--set`` does (``gains.k1``, ``observer.bandwidth_rad_s`` ... for the controller;
    ``failsafe.*``, ``attitude_tracking``, ``attitude_tracking_gain_1_s``,
    ``attitude_tracking_integral_1_s2``)."""
    try:
        d = json.loads(text)
    except ValueError as exc:
        raise ConfigError(src, "<embedded config>", f"not JSON: {exc}") from None
    if not isinstance(d, dict) or d.get("format") != 1:
        raise ConfigError(src, "<embedded config>", "unknown format")
    ov = dict(overrides or {})
    fs_raw = dict(d["failsafe"])
    top = {k: d[k] for k in ("attitude_tracking", "attitude_tracking_gain_1_s",
                             "attitude_stale_s")}
    # a log from before the tracking's integral term flew with none
    top["attitude_tracking_integral_1_s2"] = d.get("attitude_tracking_integral_1_s2", 0.0)
    for key in list(ov):
        head, _, rest = key.partition(".")
        if head == "failsafe" and rest:
            fs_raw[rest] = ov.pop(key)
        elif key in top:
            top[key] = ov.pop(key)
        elif head == "controller" and rest:
            ov[rest] = ov.pop(key)
    # null: the gains the log did not use (raw gains, or the normalised design)
    ctl_raw = {k: v for k, v in d["controller"].items() if v is not None or k not in
               ("gains", "tuning")}
    # a log from before the compass-free heading flew with the autopilot's yaw, and one
    # from before the frame's roll and pitch from the target with the autopilot's tilt
    hd = dict(ctl_raw.setdefault("heading", {"source": "autopilot"}))
    hd.setdefault("tilt_gain_1_s", 0.0)
    # and one from before the tilt's gain from the estimator's wander with the noise rule
    hd.setdefault("tilt_wander_adaptive", False)
    # and one from before the tilt's information-weighted start with the gains alone
    hd.setdefault("tilt_offset_prior_deg", 0.0)
    ctl_raw["heading"] = hd
    # and one from before the damping's low-passed M3 with this step's
    ctl_raw.setdefault("damping_filter_s", 0.0)
    ctl = load_controller({"controller": ctl_raw}, ov)
    fsp = build(FailsafeParams, fs_raw, src, "failsafe")
    return SessionParams.from_config(ctl, fsp, bool(top["attitude_tracking"]),
                                     float(top["attitude_tracking_gain_1_s"]),
                                     float(top["attitude_tracking_integral_1_s2"]),
                                     float(top["attitude_stale_s"]))
