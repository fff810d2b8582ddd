"""Compass-free heading: the vehicle's yaw relative to the target, from the image and the
gyro (a departure from the paper: docs/derivation.md section 8).

The paper's features need the inertial frame in the body frame: ``n = R^T eta`` and
``q* = R^T b*`` (eqs. 3 and 6). With ``R`` from the autopilot, a heading error of the
autopilot (a magnetometer, an EKF: 5-15 deg on PX4 SIH) turns the desired image about the
vertical and moves the goal by ``d sin(err)``. Here the frame takes roll and pitch from the
autopilot and yaw from the target itself: the desired image fixes it.

**Image fix** (:func:`heading_fix`). Leveled bearings ``l_i = R_tilt p_i`` (``R_tilt =
Ry(pitch) Rx(roll)``: ``R_WB = Rz(psi) R_tilt``), desired world-frame bearings ``b_i`` of
the same marks from the desired position ``xi*``, target normal ``eta``. For marks on the
plane ``eta^T (P - xi*) = d*``, ``P_i - xi = (I + tau eta^T)(P_i - xi*)`` with
``tau = (xi* - xi) / d*`` (a homography; the target's size cancels), so

    l_i  ~  Rz(-psi) (b_i + (eta^T b_i) tau)         (positive multiple)

Writing ``c = cos psi``, ``s = sin psi`` and ``sv = Rz(-psi) tau``, the right side is
``v_i = c u_i + s w_i + w0 z_i + a_i sv`` (``w0 = 1``) with ``u_i = (bx, by, 0)``,
``w_i = (by, -bx, 0)``, ``z_i = (0, 0, bz)``, ``a_i = eta^T b_i``: linear and homogeneous
in ``y = (c, s, sv, w0)``. Each mark gives two equations (the components of ``v_i`` across
``l_i``), so N >= 3 marks give ``2N >= 6`` equations. The fit minimises their sum of
squares over ``c^2 + s^2 = 1`` with the nuisance ``(sv, w0)`` eliminated: the smallest
eigenvector of a 2x2 matrix, its sign the one that puts the marks in front
(``l_i . v_i > 0``); ``psi = atan2(s, c)``. (For a horizontal target ``z_i = a_i e3``:
``w0`` and the vertical part of ``tau`` merge, which the homogeneous form leaves harmless.)

**Correspondence and disambiguation.** The marks come in any order. Both images are
sorted by angle about their mean bearing (right-handed): a convex planar polygon seen from
its front side keeps its cyclic order and orientation under any view, so the match is one
of the N cyclic shifts; each is solved and kept when it fits: its rms angular residual
within ``max_misfit`` of the image's angular radius (a size-free test), every mark in
front of the camera (``l_i . v_i > 0``) and of the target's front side
(``l_i . Rz(-psi) eta > 0``, as the features require; the homogeneous form also fits the
view from behind the plane). Of the fits as good as the best (misfit within
``2 best + max_misfit / 10``), the one nearest a prior heading is taken: the running
estimate, or the autopilot's yaw before the first fix.

**When it is unobservable.** Fewer than 3 marks, or a degenerate image (collinear marks,
the target edge-on): no fit. A target with an N-fold symmetry about the vertical (a
square pad under a downward camera) gives the heading only modulo 360/N deg: the prior
picks it, so the autopilot's yaw at the first fix must be within 180/N deg of the truth
(45 deg for a square). Non-convex mark layouts can change their angular order with the
view: not supported (the features' area assumes a convex target too). Precision: a
downward camera sees the heading as the image's rotation about the normal (well
conditioned); a forward camera facing a vertical target sees it only through perspective
(the keystone of the image: a yaw and a lateral offset differ at second order in the
target's angular size), so the fix is noisier by ``d / l`` and is averaged by the filter.

**Fusion** (:func:`heading_update`). It starts as the running mean of the fixes
(gyro-propagated: gain ``1 / n`` at the n-th fix, as a Kalman filter from an uninformed
prior) and continues, once ``k_p dt`` exceeds ``1 / n``, as a complementary filter with
gyro-bias estimation:
``dpsi/dt = psidot_gyro - b + k_p e``, ``db/dt = -k_i e``, ``e = wrap(psi_fix - psi)``,
``psidot_gyro = (q sin(roll) + r cos(roll)) / cos(pitch)`` (ZYX Euler rate from the body
rates, trapezoid between ticks). Its error obeys ``[psi~, b~]' = [[-k_p, -1], [k_i, 0]]
[psi~, b~]`` (poles of ``s^2 + k_p s + k_i``): exponentially stable, independent of the
vehicle's translation, and a constant gyro bias leaves no offset. Ticks without a usable
fix (a rejected image) only predict with the gyro. As an option
(``HeadingGains.autopilot_bias_time_s``, off by default) the propagation also subtracts
the gyro's bias taken from the autopilot's yaw rate (companion.ibvs.yaw_bias), and ``b``
learns what that misses.

Pure numpy: no I/O, no clocks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from companion.frames import euler_to_R_WB
from companion.ibvs import heading_kernels as hk
from companion.ibvs.fix_noise import FixNoise
from companion.ibvs.yaw_bias import NO_AUTOPILOT_BIAS, AutopilotBias
from companion.jit import kernel_array

if TYPE_CHECKING:  # companion.ibvs.tilt builds on this module
    from companion.ibvs.tilt import TiltParams, TiltState

Array = NDArray[np.float64]

#: cos(pitch) floor of the Euler yaw rate (pitch beyond 84 deg is not servoing)
MIN_COS_PITCH = 0.1



def leveling_R(roll_rad: float, pitch_rad: float) -> Array:
    """``R_tilt = Ry(pitch) Rx(roll)``: body to the leveled frame (``R_WB = Rz(yaw) R_tilt``)."""
    cr, sr, cp, sp = (math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad),
                      math.sin(pitch_rad))
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


def view_basis(v: Array) -> tuple[Array, Array, Array]:
    """A right-handed basis ``(e1, e2, m)`` with ``m`` the unit mean of the unit vectors
    ``v`` (N, 3)."""
    s = v.sum(axis=0).tolist()
    k = math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2)
    m0, m1, m2 = s[0] / k, s[1] / k, s[2] / k
    a = (abs(m0), abs(m1), abs(m2))
    i = a.index(min(a))  # e1 = m x (the axis least along m), normalised
    r0, r1, r2 = float(i == 0), float(i == 1), float(i == 2)
    e = (m1 * r2 - m2 * r1, m2 * r0 - m0 * r2, m0 * r1 - m1 * r0)
    k = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
    a0, a1, a2 = e[0] / k, e[1] / k, e[2] / k
    return (np.array([a0, a1, a2]),
            np.array([m1 * a2 - m2 * a1, m2 * a0 - m0 * a2, m0 * a1 - m1 * a0]),
            np.array([m0, m1, m2]))


def _angular_order(v: Array) -> Array:
    """Indices sorting the unit vectors ``v`` (N, 3) by angle about their mean direction
    (right-handed), so that two views of a convex target differ by a cyclic shift."""
    e1, e2, _m = view_basis(v)
    return np.argsort(np.arctan2(v @ e2, v @ e1), kind="stable")


@dataclass(frozen=True)
class DesiredView:
    """The desired image for the heading fix: unit world-frame bearings of the marks from
    the desired position, sorted by angle, and the target normal."""

    b_W: Array  # (N, 3) sorted desired bearings
    eta_W: Array  # (3,) target normal, camera -> target

    @property
    def n_marks(self) -> int:
        return int(self.b_W.shape[0])

    @cached_property
    def kernel_args(self) -> tuple[Array, Array]:
        """``b_W`` flat and ``eta_W``, as :func:`heading_kernels.heading_fix_k` takes
        them (once per view)."""
        return kernel_array(self.b_W.reshape(-1)), kernel_array(self.eta_W)

    @staticmethod
    def of(b_W: Array, eta_W: Array) -> DesiredView:
        """From the desired bearings (N, 3), world frame, and the target normal; raises
        ValueError for fewer than 3 marks, non-unit vectors or a mark behind the plane."""
        b = np.asarray(b_W, dtype=float)
        eta = np.asarray(eta_W, dtype=float)
        if b.ndim != 2 or b.shape[1] != 3 or b.shape[0] < 3:
            raise ValueError(f"desired bearings must have shape (N >= 3, 3), got {b.shape}")
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(eta))):
            raise ValueError("desired bearings or normal are not finite")
        if np.any(np.abs(np.linalg.norm(b, axis=1) - 1.0) > 1e-6) or \
                abs(float(np.linalg.norm(eta)) - 1.0) > 1e-6:
            raise ValueError("desired bearings and the normal must be unit vectors")
        if np.any(b @ eta <= 0.0):
            raise ValueError("a desired bearing does not point at the target plane "
                             "(eta^T b <= 0)")
        b = b[_angular_order(b)]
        return DesiredView(b, eta)


def desired_bearings_W(marks_W_m: Array, xi_star_W_m: Array) -> Array:
    """Unit world-frame bearings of the marks from the desired position."""
    d = np.asarray(marks_W_m, dtype=float) - np.asarray(xi_star_W_m, dtype=float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass(frozen=True)
class HeadingFix:
    """One image's heading relative to the target (NaN when not usable)."""

    yaw_rad: float  # heading in the desired image's world frame, (-pi, pi]
    residual_rad: float  # rms angular residual of the best match
    n_fits: int  # matches as good as the best (> 1: a symmetric target, the prior chose)
    reason: str = ""  # why not usable ("" when usable)
    # match[j]: the index into p_B of the mark matched to desired mark j (view.b_W[j])
    match: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.reason


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def heading_fix(p_B: Array, roll_rad: float, pitch_rad: float, view: DesiredView,
                prior_yaw_rad: float, max_misfit: float) -> HeadingFix:
    """The heading ``psi`` with ``R_WB = Rz(psi) Ry(pitch) Rx(roll)`` that matches the
    bearings ``p_B`` (N, 3, body frame) to the desired image (module docstring; the
    arithmetic: :func:`companion.ibvs.heading_kernels.heading_fix_k`)."""
    p = np.asarray(p_B, dtype=float)
    n = view.n_marks
    if p.shape != (n, 3):
        return HeadingFix(math.nan, math.nan, 0, f"{p.shape[0] if p.ndim == 2 else p.shape} "
                          f"marks seen, the desired image has {n}")
    b, eta = view.kernel_args
    out = np.empty(hk.NH + n)
    hk.heading_fix_k(kernel_array(np.ascontiguousarray(p).reshape(-1)), n, float(roll_rad),
                     float(pitch_rad), b, eta, float(prior_yaw_rad),
                     float(max_misfit), out)
    if out[hk.H_NFITS] == 0.0:
        best = float(out[hk.H_BEST])
        return HeadingFix(math.nan, math.nan, 0,
                          f"the image does not match the desired one (misfit {best:.3g} of "
                          f"the image's radius > {max_misfit:g})")
    return HeadingFix(float(out[hk.H_YAW]), float(out[hk.H_RMS]), int(out[hk.H_NFITS]),
                      match=tuple(int(j) for j in out[hk.NH:].tolist()))


def central_noise_gains(view: DesiredView, angles: Callable[[Array], Sequence[float]],
                        eps_rad: float = 1e-6) -> list[float]:
    """Per angle of ``angles(p)`` (a fix of body bearings ``p``), its noise per rad of
    bearing noise at the desired image (level, yaw 0: the body bearings are
    ``view.b_W``): the rms of ``d angle / d n_j`` over the two tangent components of
    every mark (independent noise of equal size), by central differences."""
    b = view.b_W
    sq: Array | None = None
    for i in range(view.n_marks):
        e1, e2, _m = view_basis(b[i:i + 1])
        for e in (e1, e2):
            vals = []
            for sgn in (1.0, -1.0):
                p = b.copy()
                p[i] = p[i] + sgn * eps_rad * e
                p[i] /= np.linalg.norm(p[i])
                vals.append(np.asarray(angles(p), dtype=float))
            d = ((vals[0] - vals[1]) / (2.0 * eps_rad)) ** 2
            sq = d if sq is None else sq + d
    assert sq is not None
    return [math.sqrt(float(v)) for v in sq]


def fix_noise_gain(view: DesiredView, eps_rad: float = 1e-6) -> float:
    """The image fix's heading noise per rad of bearing noise at the desired image
    (:func:`central_noise_gains`). 18.7 for a 1 m square seen from 3 m by a forward
    camera, 129 from 8 m (the keystone weakens about as ``(l / d)^2``), 1.5 for a 1 m pad
    2 m under a downward camera (the image's rotation: ``1 / (sin(theta) sqrt(N))``)."""
    return central_noise_gains(
        view, lambda p: (heading_fix(p, 0.0, 0.0, view, 0.0, 0.5).yaw_rad,), eps_rad)[0]


# ------------------------------------------------------------------ fusion with the gyro
@dataclass(frozen=True)
class HeadingGains:
    """Complementary filter: ``correction_gain_1_s`` (k_p) pulls the heading to the image
    fix, ``bias_gain_1_s2`` (k_i) estimates the gyro's yaw-rate bias (0: none)."""

    correction_gain_1_s: float
    bias_gain_1_s2: float
    max_misfit: float  # rms residual / the image's angular radius of a usable fix
    max_bias_rad_s: float = 0.05  # projection of the bias estimate
    # the roll and pitch from the target (companion.ibvs.tilt): the offset filter's
    # parameters (None: the autopilot's roll and pitch)
    tilt: TiltParams | None = None
    # the gains follow the fix's noise, estimated in flight (companion.ibvs.fix_noise):
    # k_p x s and k_i x s^2, s = min(max_scale, (noise_ref / sigma) ** noise_exponent);
    # noise_ref_rad 0: the gains as given
    noise_ref_rad: float = 0.0
    noise_exponent: float = 0.5
    max_scale: float = 1.0
    noise_window_s: float = 5.0
    prior_var_rad2: float = 0.0
    # the gyro's bias from the autopilot's heading (companion.ibvs.yaw_bias): the time
    # constant of its low-pass; 0: the image's integrator alone (logs from before
    # session 30)
    autopilot_bias_time_s: float = 0.0

    def scaled(self, noise: FixNoise | None) -> tuple[float, float]:
        """``(k_p, k_i)`` for the estimated fix noise (as given without an estimate)."""
        if noise is None or self.noise_ref_rad <= 0.0:
            return self.correction_gain_1_s, self.bias_gain_1_s2
        sigma = math.sqrt(max(noise.var_rad2[0], 1e-300))
        s = min(self.max_scale, (self.noise_ref_rad / sigma) ** self.noise_exponent)
        return self.correction_gain_1_s * s, self.bias_gain_1_s2 * s * s

    def for_fix_noise(self, noise_gain: float, noise_gain_ref: float,
                      exponent: float) -> HeadingGains:
        """The gains for a fix of ``noise_gain`` (:func:`fix_noise_gain`): as given up
        to ``noise_gain_ref``, beyond it ``k_p`` scaled by ``s = (ref / noise_gain) **
        exponent`` and ``k_i`` by ``s^2`` (the same damping ratio). Why the square root
        (``heading.fix_noise_exponent`` 0.5) by default: the steady Kalman gain of a gyro
        random walk against the fix's white noise falls as ``1 / noise_gain`` (exponent
        1), which rejects a gyro bias too slowly (docs/derivation.md section 10)."""
        if not (math.isfinite(noise_gain) and noise_gain > 0.0):
            raise ValueError(f"fix noise gain {noise_gain} must be finite and > 0")
        s = min(1.0, (noise_gain_ref / noise_gain) ** exponent)
        return replace(self, correction_gain_1_s=self.correction_gain_1_s * s,
                       bias_gain_1_s2=self.bias_gain_1_s2 * s * s)


@dataclass(frozen=True)
class HeadingState:
    t_s: float
    yaw_rad: float  # estimate, (-pi, pi]
    gyro_bias_rad_s: float  # estimated bias of the gyro's Euler yaw rate
    yaw_rate_rad_s: float  # the gyro's Euler yaw rate at t_s (start of the next trapezoid)
    fix: HeadingFix  # this tick's image fix
    n_fixes: int = 1  # usable fixes fused so far (the start's running mean)
    # the roll and pitch from the target (companion.ibvs.tilt; None: the autopilot's)
    tilt: TiltState | None = None
    # the heading fix's noise (from its innovations; None: fixed gains), and the capture
    # time of the frame last fused (a tick that sees it again gives no noise sample)
    noise: FixNoise | None = None
    t_cap_s: float = math.nan
    # the gyro's bias from the autopilot's heading (HeadingGains.autopilot_bias_time_s)
    ap_bias: AutopilotBias = NO_AUTOPILOT_BIAS

    @property
    def tilt_offset_rad(self) -> tuple[float, float]:
        """The frame's roll and pitch minus the autopilot's (image - autopilot, rad)."""
        return (0.0, 0.0) if self.tilt is None else self.tilt.offset_rad

    def R_WB(self, roll_rad: float, pitch_rad: float) -> Array:
        """The features' inertial frame: the autopilot's roll and pitch plus the
        estimated tilt offsets, yaw from the estimate."""
        o = self.tilt_offset_rad
        return euler_to_R_WB(roll_rad + o[0], pitch_rad + o[1], self.yaw_rad)


def euler_yaw_rate(roll_rad: float, pitch_rad: float, omega_B_rad_s: Array) -> float:
    """ZYX Euler yaw rate from the body rates: ``(q sin(roll) + r cos(roll)) / cos(pitch)``."""
    q, r = float(omega_B_rad_s[1]), float(omega_B_rad_s[2])
    cp = max(math.cos(pitch_rad), MIN_COS_PITCH)
    return (q * math.sin(roll_rad) + r * math.cos(roll_rad)) / cp


def heading_start(t_s: float, roll_rad: float, pitch_rad: float, omega_B_rad_s: Array,
                  fix: HeadingFix, g: HeadingGains | None = None,
                  t_cap_s: float = math.nan, yaw_ap_rad: float = math.nan) -> HeadingState:
    """The estimate at the first usable fix (ValueError without one), of the frame
    captured at ``t_cap_s``; with gains that follow the fix's noise, the noise estimate
    starts at its prior; with the bias from the autopilot's heading, its first anchor
    is ``yaw_ap_rad``."""
    if not fix.ok:
        raise ValueError(f"no heading relative to the target: {fix.reason}")
    noise = None
    if g is not None and g.noise_ref_rad > 0.0:
        noise = FixNoise((g.prior_var_rad2,))
    ap = NO_AUTOPILOT_BIAS
    if g is not None and g.autopilot_bias_time_s > 0.0:
        ap = AutopilotBias(yaw_prev_rad=yaw_ap_rad)
    return HeadingState(t_s, fix.yaw_rad, 0.0, euler_yaw_rate(roll_rad, pitch_rad,
                                                               omega_B_rad_s), fix,
                        noise=noise, t_cap_s=t_cap_s, ap_bias=ap)


def heading_update(s: HeadingState, t_s: float, roll_rad: float, pitch_rad: float,
                   omega_B_rad_s: Array, fix: HeadingFix, g: HeadingGains,
                   new_frame: bool = True, t_cap_s: float = math.nan,
                   yaw_ap_rad: float = math.nan) -> HeadingState:
    """Predict with the gyro over ``[s.t_s, t_s]`` (trapezoid), less the image's bias
    estimate and the bias from the autopilot's heading ``yaw_ap_rad`` (with
    ``g.autopilot_bias_time_s``: companion.ibvs.yaw_bias, the estimate before this
    tick), then correct with ``fix`` (of the frame captured at ``t_cap_s``) when it is
    usable. A negative interval predicts nothing (the law refuses that tick). With gains
    that follow the fix's noise, the innovation of a new frame updates the noise
    estimate first (companion.ibvs.fix_noise)."""
    dt = max(0.0, t_s - s.t_s)
    rate = euler_yaw_rate(roll_rad, pitch_rad, omega_B_rad_s)
    gyro = 0.5 * (s.yaw_rate_rad_s + rate)  # the gyro's Euler yaw rate (trapezoid)
    ap = s.ap_bias
    # (less 0.0 without the autopilot's bias: the old logs' arithmetic, bit for bit)
    yaw = s.yaw_rad + dt * (gyro - s.gyro_bias_rad_s - ap.bias_rad_s)
    if g.autopilot_bias_time_s > 0.0:
        ap = ap.update(dt, dt * gyro, yaw_ap_rad, g.autopilot_bias_time_s,
                       g.max_bias_rad_s)
    bias = s.gyro_bias_rad_s
    n = s.n_fixes
    noise = s.noise
    if fix.ok:
        e = _wrap(fix.yaw_rad - yaw)
        if noise is not None:
            noise = noise.update((e,), dt, g.noise_window_s, new_frame)
        k_p, k_i = g.scaled(noise)
        n += 1
        # the start: the running mean of the fixes (gyro-propagated), until the filter's
        # own gain is the larger (a Kalman gain from an uninformed prior falls as 1 / n)
        yaw += min(1.0, max(k_p * dt, 1.0 / n)) * e
        bias = min(max(bias - k_i * dt * e, -g.max_bias_rad_s), g.max_bias_rad_s)
    return HeadingState(t_s, _wrap(yaw), bias, rate, fix, n, noise=noise, t_cap_s=t_cap_s,
                        ap_bias=ap)
