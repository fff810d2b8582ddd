"""The features' roll and pitch from the target: the image's view of gravity, fused with
the autopilot's attitude (a departure from the paper: docs/derivation.md section 8).

The features' frame takes its heading from the target (companion.ibvs.heading) and, so
far, roll and pitch from the autopilot. An estimator whose tilt is off the truth (PX4
SIH's EKF: 1-4 deg, wandering over seconds; a level offset of 0.15 deg in
``configs/realistic.yaml``) then turns gravity in the law's frame: the vehicle is flown
tilted by the error, a sideways force ``g sin(err)`` that the image sees only through
the outer loop, and the goal moves by ``d* err``.

**Image fix** (:func:`attitude_fix`). With the marks matched to the desired image (the
heading fix's match), the desired world-frame bearings ``b_i`` from ``xi*`` and the body
bearings ``p_i`` are related by the plane's homography (heading.py's docstring):
``p_i ~ R_WB^T (b_i + (eta^T b_i) tau)``, ``tau = (xi* - xi) / d*``. The residuals
``p_i x R_WB^T (b_i + (eta^T b_i) tau)`` vanish at the true rotation and ``tau``
whatever the target's size; a Gauss-Newton solve of the 6 unknowns (the rotation's
increment and ``tau``'s, two equations per mark, N >= 4 marks) from the frame's own
attitude with this image's heading converges to rounding in a few steps
(:mod:`companion.ibvs.tilt_kernels`, a scalar kernel: deterministic, so that replay
reproduces it bit for bit). It is exact for coplanar marks at any pose in front of the
target. Roll and pitch are the rotation's (ZYX); its yaw is the heading fix's business.

**Precision** is the camera's rotation about its optical axis (a forward camera's roll:
well seen, the image's rotation) against the rotations across it (a forward camera's
pitch, a downward camera's roll and pitch: a rotation and a translation differ only by
the keystone, noisier by about ``(d / l)^2``): :func:`fix_noise_gains`.

**Fusion** (:func:`tilt_update`). The estimated offsets ``o = (roll, pitch)_image -
(roll, pitch)_autopilot`` start at 0 (the autopilot's tilt is the prior) and follow each
usable fix through a first-order filter per axis, ``do/dt = k_axis (o_fix - o)``. The
gain follows the axis' per-fix noise, estimated in flight from consecutive fixes
(``k_axis = k_max min(1, noise_ref^2 / var)``; before the estimate, the view's noise gain
times an assumed bearing noise): the weak axis of a view (a forward camera's pitch) is
trusted less, and a sharp camera is trusted on every axis. Where the autopilot's tilt
error is seen to wander (companion.ibvs.wander: its random-walk intensity measured from
the offsets, the Kalman gain ``sqrt(q / (var dt_frame))``) the gain is raised, up to a
second noise rule: PX4 SIH's EKF moves by a degree within seconds. The autopilot's attitude
carries the fast part (its gyro), the image the slow part: a complementary filter, as
the heading's. The error of a constant offset decays as ``exp(-k t)``, independent of
the vehicle's translation, the observer and the law.

**Information-weighted start.** A weak axis' noise rule is slow (a forward camera's
pitch at 8 m: 0.007 1/s), so a constant offset (the autopilot's level error, the camera
mount's: a degree is common) would stay for minutes. Each axis therefore also carries
``P``, the variance of its offset as an estimate of a constant, from the prior
``prior_offset_var_rad2``: a new frame's fix is weighted by the larger of the rule's
``k dt`` and the Kalman gain ``P / (P + r)`` (``r`` the fix's estimated noise), and ``P``
follows the gain taken (Joseph form ``(1 - K)^2 P + K^2 r``). Where the rule's gain is
the smaller, the offset is the inverse-variance weighted mean of the fixes and the prior
(the filter's floor); it falls to the rule's gain once that is the larger (a sharp axis
within a second). A frame seen again adds no information and leaves ``P``.

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from companion.frames import R_WB_to_euler
from companion.ibvs import tilt_kernels as tk
from companion.ibvs.fix_noise import FixNoise, wrap
from companion.ibvs.heading import DesiredView, central_noise_gains
from companion.ibvs.wander import Wander, WanderParams
from companion.jit import kernel_array

Array = NDArray[np.float64]

#: fewest marks of an attitude fix (6 unknowns, the rotation and tau, 2 equations per
#: mark: 3 marks fix them exactly with nothing left to check the match)
MIN_MARKS = 4


@dataclass(frozen=True)
class AttitudeFix:
    """One image's attitude relative to the desired image's world frame (NaN when not
    usable)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    reason: str = ""  # why not usable ("" when usable)

    @property
    def ok(self) -> bool:
        return not self.reason


def attitude_fix(p_B: Array, b_W: Array, eta_W: Array,
                 start_rpy_rad: tuple[float, float, float]) -> AttitudeFix:
    """``R_WB``'s roll, pitch and yaw from the body bearings ``p_B`` (N, 3) matched row
    by row to the desired world-frame bearings ``b_W`` (N, 3, or flat as
    ``DesiredView.kernel_args`` holds them: no copy per call) of marks on the plane of
    normal ``eta_W``, refined from the start ``start_rpy_rad`` (ZYX; module docstring;
    the arithmetic: :func:`companion.ibvs.tilt_kernels.attitude_fix_k`)."""
    p = np.asarray(p_B, dtype=float)
    n = p.shape[0]
    if n < MIN_MARKS:
        return AttitudeFix(math.nan, math.nan, math.nan,
                           f"{n} marks: an attitude fix needs {MIN_MARKS}")
    out = np.empty(tk.NA)
    tk.attitude_fix_k(kernel_array(np.ascontiguousarray(p).reshape(-1)), n,
                      kernel_array(np.ascontiguousarray(b_W, dtype=float).reshape(-1)),
                      kernel_array(eta_W), float(start_rpy_rad[0]), float(start_rpy_rad[1]),
                      float(start_rpy_rad[2]), out)
    if out[tk.A_OK] != 1.0:
        return AttitudeFix(math.nan, math.nan, math.nan,
                           "degenerate image: the marks do not fix an attitude")
    roll, pitch, yaw = R_WB_to_euler(out[tk.A_R:tk.A_R + 9].reshape(3, 3))
    return AttitudeFix(float(roll), float(pitch), float(yaw))


def fix_noise_gains(view: DesiredView, eps_rad: float = 1e-6) -> tuple[float, float]:
    """The attitude fix's roll and pitch noise per rad of bearing noise at the desired
    image (``heading.central_noise_gains``, as ``heading.fix_noise_gain``)."""
    def rp(p: Array) -> tuple[float, float]:
        f = attitude_fix(p, view.b_W, view.eta_W, (0.0, 0.0, 0.0))
        return f.roll_rad, f.pitch_rad

    g = central_noise_gains(view, rp, eps_rad)
    return g[0], g[1]


@dataclass(frozen=True)
class TiltParams:
    """The offset filter's parameters (``HeadingConfig.gains`` builds them): the largest
    gain, the per-fix noise at which an axis gets it, the noise estimate's time
    constant, the largest usable offset, and the prior of each axis' per-fix noise
    variance (the view's noise gain times the assumed bearing noise, squared)."""

    gain_max_1_s: float
    noise_ref_rad: float
    noise_window_s: float
    max_offset_rad: float
    prior_var_rad2: tuple[float, float]
    # the gains from the estimator's measured wander (companion.ibvs.wander); None: the
    # noise rule ``gain_max min(1, noise_ref^2 / var)`` (logs from before session 27)
    wander: WanderParams | None = None
    # the prior variance of a constant offset (the autopilot's level error and the
    # camera mount's, rad^2) of the information-weighted start (:func:`tilt_update`); 0:
    # the gains alone (logs from before session 29)
    prior_offset_var_rad2: float = 0.0


@dataclass(frozen=True)
class TiltState:
    """The estimated offsets ``(roll, pitch)_image - (roll, pitch)_autopilot`` (rad), each
    axis' per-fix noise (companion.ibvs.fix_noise: the prior, then estimated), and why
    this tick's fix was not used ("" when it was)."""

    offset_rad: tuple[float, float]
    noise: FixNoise
    reason: str = ""
    wander: Wander | None = None  # with TiltParams.wander
    # each axis' variance of the offsets as an estimate of a constant offset (the
    # information-weighted start, TiltParams.prior_offset_var_rad2)
    offset_var_rad2: tuple[float, float] = (0.0, 0.0)

    @staticmethod
    def start(p: TiltParams) -> TiltState:
        v = p.prior_offset_var_rad2
        return TiltState((0.0, 0.0), FixNoise(p.prior_var_rad2), "",
                         None if p.wander is None else Wander.start(p.wander), (v, v))

    def gains_1_s(self, p: TiltParams) -> tuple[float, float]:
        """Per axis ``k_max min(1, noise_ref^2 / var)``: the filtered offset's noise is
        then at most ``noise_ref sqrt(k_max / (2 f))`` whatever the view and the
        camera, and an axis the image sees well (a forward camera's roll, any axis of
        a sharp camera) is corrected at ``k_max``. With ``p.wander``, the gain the
        estimator's measured wander asks for (companion.ibvs.wander) where it is
        larger, up to the wander's own ``k_max min(1, noise_ref^2 / var)``."""
        return _gains_1_s(self.noise, self.wander, p)


def _gains_1_s(noise: FixNoise, wd: Wander | None, p: TiltParams) -> tuple[float, float]:
    """:meth:`TiltState.gains_1_s` of a state with this noise estimate and wander."""
    v = noise.var_rad2
    k = (noise_rule(p.gain_max_1_s, p.noise_ref_rad, v[0]),
         noise_rule(p.gain_max_1_s, p.noise_ref_rad, v[1]))
    w = p.wander
    if w is None or wd is None:
        return k
    # the estimator's measured wander raises the gain, up to the wander's own noise
    # rule (a noisy axis' fix errors follow the pose and pass for wander:
    # companion.ibvs.wander)
    kw = wd.gains_1_s(w, v)
    return (max(k[0], min(kw[0], noise_rule(w.gain_max_1_s, w.noise_ref_rad, v[0]))),
            max(k[1], min(kw[1], noise_rule(w.gain_max_1_s, w.noise_ref_rad, v[1]))))


def noise_rule(k_max_1_s: float, noise_ref_rad: float, var_rad2: float) -> float:
    """``k_max min(1, noise_ref^2 / var)``: the gain for a per-fix noise variance."""
    return k_max_1_s * min(1.0, noise_ref_rad ** 2 / max(var_rad2, 1e-300))


def tilt_update(s: TiltState, dt_s: float, fix: AttitudeFix, roll_rad: float,
                pitch_rad: float, p: TiltParams, new_frame: bool = True) -> TiltState:
    """The state after a tick of ``dt_s`` with the image fix ``fix`` against the
    autopilot's ``roll_rad``, ``pitch_rad`` (module docstring). The noise estimate
    takes this fix's offsets first when the frame is new (companion.ibvs.fix_noise, time
    constant ``noise_window_s``). An unusable fix, or one whose offset exceeds ``max_offset_rad``
    on either axis (a mismatch, not an estimator error), leaves the offsets as they
    are, with the reason."""
    e = (wrap(fix.roll_rad - roll_rad), wrap(fix.pitch_rad - pitch_rad)) if fix.ok else None
    if e is None or max(abs(e[0]), abs(e[1])) > p.max_offset_rad:
        reason = fix.reason if e is None else (
            f"the image's tilt is {math.degrees(e[0]):.1f} / {math.degrees(e[1]):.1f} deg "
            f"(roll / pitch) off the autopilot's, beyond "
            f"{math.degrees(p.max_offset_rad):.1f} deg")
        # only the time passes for the wander's blocks
        return replace(s, reason=reason,
                       wander=None if s.wander is None else s.wander.tick(dt_s))
    dt = max(0.0, dt_s)
    noise = s.noise.update(e, dt, p.noise_window_s, new_frame)
    wd = s.wander
    if p.wander is not None and wd is not None:
        wd = wd.update(dt, e, new_frame, noise.var_rad2, p.wander)
    k = _gains_1_s(noise, wd, p)
    o, P = s.offset_rad, s.offset_var_rad2
    K = (min(1.0, k[0] * dt), min(1.0, k[1] * dt))
    if p.prior_offset_var_rad2 > 0.0 and new_frame:
        # the information-weighted start: a constant offset's Kalman gain P / (P + r)
        # where it is the larger, r the fix's noise; P after the gain taken (Joseph)
        r = noise.var_rad2
        K = (max(K[0], P[0] / (P[0] + r[0])), max(K[1], P[1] / (P[1] + r[1])))
        P = ((1.0 - K[0]) ** 2 * P[0] + K[0] ** 2 * r[0],
             (1.0 - K[1]) ** 2 * P[1] + K[1] ** 2 * r[1])
    return TiltState((o[0] + K[0] * (e[0] - o[0]), o[1] + K[1] * (e[1] - o[1])), noise,
                     "", wd, P)
