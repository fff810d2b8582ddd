"""The law as the daemon runs it, one tick at a time (pure: no clocks, sockets or files).

This is the single place where a tick's logged inputs become a command, so that
``companion run`` and ``companion replay`` (companion/logs/replay.py) execute the same
code on the same numbers:

- :class:`TickInput` is exactly what a law tick consumes: the tick time (whole
  microseconds of the autopilot clock), ATTITUDE's roll/pitch/yaw and body rates as
  received (float32 values), the bearings already re-expressed in the current body frame
  (rounded to float32), the hover throttle (float32) and whether the law engages at this
  tick. The daemon rounds to those precisions *before* use, and logs the record (see
  :func:`companion.daemon.logmsgs.input_message`), so a replay reproduces the commands bit
  for bit: the float32 rounding is far below the sensors' noise (1e-7 rad of bearing).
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
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import ControllerConfig, load_controller
from companion.configtools import ConfigError, build
from companion.daemon import failsafe
from companion.daemon.attitude import AttitudeTracker
from companion.daemon.failsafe import FailsafeBatch, FailsafeParams, FailsafeState
from companion.frames import euler_to_R_WB
from companion.ibvs.features import FeatureError, Features, compute_features
from companion.ibvs.law import LawError, LawInput, LawOutput, LawParams, LawState, init_state
from companion.ibvs.law import step as law_step
from companion.link.autopilot import ThrustMap

Array = NDArray[np.float64]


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

    @staticmethod
    def from_config(controller: ControllerConfig, failsafe_p: FailsafeParams, tracking: bool,
                    tracking_gain_1_s: float, attitude_stale_s: float) -> SessionParams:
        lp = controller.law_params(T_hover_N=controller.hover_thrust_N)
        # the law may integrate over any gap the daemon tolerates without ATTITUDE (the
        # autopilot held the last setpoint meanwhile, as the law's zero-order hold assumes)
        gap = attitude_stale_s + 2.0 / controller.rate_hz
        lp = replace(lp, max_dt_s=max(lp.max_dt_s, gap))
        return SessionParams(lp, controller, failsafe_p, tracking, tracking_gain_1_s)


@dataclass(frozen=True)
class Session:
    """The law's state while servoing."""

    law: LawState
    fs: FailsafeState | FailsafeBatch
    tracker: AttitudeTracker | None
    omega_law_prev_B_rad_s: Array
    t_start_s: float


@dataclass(frozen=True)
class Command:
    out: LawOutput
    omega_law_B_rad_s: Array
    omega_sent_B_rad_s: Array  # law + attitude-tracking correction
    tracking_corr_B_rad_s: Array
    throttle: float


def features(inp: TickInput, sp: SessionParams, check: bool = True) -> Features:
    """The features of a tick (raises FeatureError on a degenerate image; a batch
    passes ``check=False`` and screens with :func:`companion.ibvs.features.features_valid`)."""
    n_B = np.swapaxes(inp.R_WB, -1, -2) @ np.asarray(sp.controller.desired.normal_W,
                                                     dtype=float)
    return compute_features(inp.p_B, n_B, check=check)


def start(sp: SessionParams, inp: TickInput, feats: Features) -> Session:
    """Engage: the law's initial state at this tick."""
    c = sp.controller
    rho0, a0 = c.initial_estimates()
    R = inp.R_WB
    law = init_state(LawInput(inp.t_s, feats, R, np.asarray(inp.omega_B_rad_s)), sp.law,
                     c.hover_thrust_N, rho0, a0)
    tr = AttitudeTracker.start(R, inp.t_s, sp.tracking_gain_1_s) if sp.tracking else None
    fs = FailsafeBatch.start(R.shape[:-2]) if inp.batched else FailsafeState()
    return Session(law, fs, tr, np.zeros(R.shape[:-2] + (3,)), inp.t_s)


def step(sp: SessionParams, s: Session, inp: TickInput, feats: Features
         ) -> tuple[LawOutput | None, str | None, Session]:
    """One law step and the failsafe monitors: ``(output, fault, session with the
    monitors advanced)``; a fault (non-finite result, bad time step) gives no output. The
    law's state advances only with :func:`command` (when the output is sent)."""
    batch = inp.batched
    try:
        out = law_step(s.law, LawInput(inp.t_s, feats, inp.R_WB,
                                       np.asarray(inp.omega_B_rad_s)), sp.law,
                       check=not batch)
    except (LawError, FeatureError) as exc:
        return None, str(exc), s
    d1 = np.linalg.norm(out.terms.delta1, axis=-1)
    if isinstance(s.fs, FailsafeBatch):
        fs: FailsafeState | FailsafeBatch = failsafe.update_batch(
            s.fs, sp.failsafe, inp.t_s, np.asarray(feats.lambda_min_Q), out.saturated, d1)
    else:
        fs = failsafe.update(s.fs, sp.failsafe, inp.t_s, float(feats.lambda_min_Q),
                             bool(out.saturated), float(d1))
    return out, None, replace(s, fs=fs)


def command(sp: SessionParams, s: Session, inp: TickInput, out: LawOutput
            ) -> tuple[Session, Command]:
    """The setpoint that is sent for ``out``, and the session after sending it."""
    omega_law = np.asarray(out.setpoint.omega_B_rad_s, dtype=float)
    corr = np.zeros_like(omega_law)
    tr = s.tracker
    if tr is not None:
        R = inp.R_WB
        tr = tr.advance(inp.t_s, s.omega_law_prev_B_rad_s, R)
        corr = tr.correction(R)
    tm = ThrustMap(inp.hover_throttle, sp.controller.hover_thrust_N)
    thr = tm.throttle(out.setpoint.thrust_N)
    cmd = Command(out, omega_law, omega_law + corr, corr, thr)
    return Session(out.state, s.fs, tr, omega_law, s.t_start_s), cmd


# ------------------------------------------------------------------ configuration record
def params_json(sp: SessionParams, attitude_stale_s: float) -> str:
    """The session's configuration as JSON (embedded in the tlog for replay)."""
    ctl = asdict(sp.controller)
    ctl.pop("unproven", None)
    return json.dumps({"format": 1, "controller": ctl, "failsafe": asdict(sp.failsafe),
                       "attitude_tracking": sp.tracking,
                       "attitude_tracking_gain_1_s": sp.tracking_gain_1_s,
                       "attitude_stale_s": attitude_stale_s}, sort_keys=True)


def params_from_json(text: str, src: str, overrides: dict[str, Any] | None = None
                     ) -> SessionParams:
    """Inverse of :func:`params_json`; ``overrides`` maps dotted keys to values as
    ``--set`` does (``gains.k1``, ``observer.bandwidth_rad_s`` ... for the controller;
    ``failsafe.*``, ``attitude_tracking``, ``attitude_tracking_gain_1_s``)."""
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
    for key in list(ov):
        head, _, rest = key.partition(".")
        if head == "failsafe" and rest:
            fs_raw[rest] = ov.pop(key)
        elif key in top:
            top[key] = ov.pop(key)
        elif head == "controller" and rest:
            ov[rest] = ov.pop(key)
    ctl = load_controller({"controller": d["controller"]}, ov)
    fsp = build(FailsafeParams, fs_raw, src, "failsafe")
    return SessionParams.from_config(ctl, fsp, bool(top["attitude_tracking"]),
                                     float(top["attitude_tracking_gain_1_s"]),
                                     float(top["attitude_stale_s"]))
