"""Pure-float kernels of :mod:`sim_bridge.plant` (private): PX4 quad-X mixer, rate PID,
Rodrigues helpers and the right-hand side on the flat integration vector. Split out of
``plant.py`` only to keep modules short; everything public is re-exported there."""

from __future__ import annotations

import math
from dataclasses import dataclass

S2 = math.sqrt(0.5)
# PX4 quad X, motors 1..4: front-right (CCW), rear-left (CCW), front-left (CW),
# rear-right (CW). Body FRD positions (x, y) = arm/sqrt(2) * (SX, SY); a CCW rotor (seen
# from above) reacts on the body with +yaw (nose right) in FRD.
_SX = (1.0, -1.0, 1.0, -1.0)
_SY = (1.0, -1.0, -1.0, 1.0)
_SPIN = (1.0, 1.0, -1.0, -1.0)
# normalised mixer columns (PX4 geometry normalisation: roll/pitch 0.707, yaw 1, thrust 1)
_MIX_R = tuple(-S2 * s for s in _SY)
_MIX_P = tuple(S2 * s for s in _SX)
_MIX_Y = _SPIN
_MIX_T = (1.0, 1.0, 1.0, 1.0)
_I_FACTOR_RATE = math.radians(400.0)  # PX4: integrator weight 1 - (e / 400 deg/s)^2


@dataclass(frozen=True)
class Derived:
    """Constants precomputed from ``VehicleParams`` (built in its ``__post_init__``)."""

    mode: int
    m: float
    g: float
    drag: float
    Ix: float
    Iy: float
    Iz: float
    inv_tau_w: float
    tau_m: float
    inv_tau_m: float
    tmax: float
    tot_max: float
    arm_xy: float  # arm / sqrt(2): |x| = |y| of each rotor
    km: float
    kp: tuple[float, float, float]
    ki: tuple[float, float, float]
    kd: tuple[float, float, float]
    int_lim: tuple[float, float, float]
    out_lim: tuple[float, float, float]
    expo: float
    tscale: float



def _desat_gain(vec: tuple[float, ...], out: list[float], lo: float, hi: float) -> float:
    """PX4 ``MultirotorMixer::compute_desaturation_gain``."""
    k_min = 0.0
    k_max = 0.0
    for d, o in zip(vec, out, strict=True):
        if abs(d) < 1e-7:
            continue
        if o < lo:
            k = (lo - o) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if o > hi:
            k = (hi - o) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


def _min_sat(vec: tuple[float, ...], out: list[float], lo: float = 0.0, hi: float = 1.0,
             reduce_only: bool = False) -> None:
    """PX4 ``MultirotorMixer::minimize_saturation`` (in place)."""
    k1 = _desat_gain(vec, out, lo, hi)
    if reduce_only and k1 > 0.0:
        return
    for i in range(4):
        out[i] += k1 * vec[i]
    k2 = 0.5 * _desat_gain(vec, out, lo, hi)
    for i in range(4):
        out[i] += k2 * vec[i]


def mix_quad_x(roll: float, pitch: float, yaw: float, thrust: float) -> list[float]:
    """PX4 quad-X mixer with airmode off (``MultirotorMixer::mix_airmode_disabled``).

    Inputs are normalised (torques in [-1, 1], ``thrust`` = collective / (4 max thrust));
    returns the four motor outputs in [0, 1] (motor order 1..4 of PX4's quad X). Thrust
    is only ever reduced to make room for roll and pitch, roll and pitch are then scaled
    down if they still do not fit, and yaw is added last with what is left.
    """
    out = [roll * _MIX_R[i] + pitch * _MIX_P[i] + thrust for i in range(4)]
    full = [o + yaw * _MIX_Y[i] for i, o in enumerate(out)]
    if min(full) >= 0.0 and max(full) <= 1.0:
        return full  # nothing saturates: every desaturation gain below is zero
    _min_sat(_MIX_T, out, reduce_only=True)
    _min_sat(_MIX_R, out)
    _min_sat(_MIX_P, out)
    for i in range(4):
        out[i] += yaw * _MIX_Y[i]
    _min_sat(_MIX_Y, out, 0.0, 1.15)
    _min_sat(_MIX_T, out, reduce_only=True)
    return [0.0 if o < 0.0 else 1.0 if o > 1.0 else o for o in out]


def rodrigues_ab(phi0: float, phi1: float, phi2: float) -> tuple[float, float, float]:
    """Rodrigues coefficients ``sin(t)/t`` and ``(1-cos t)/t^2`` and ``t^2``."""
    th2 = phi0 * phi0 + phi1 * phi1 + phi2 * phi2
    if th2 < 1e-8:
        return 1.0 - th2 / 6.0 + th2 * th2 / 120.0, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, th2
    th = math.sqrt(th2)
    sh = math.sin(0.5 * th)
    return math.sin(th) / th, 2.0 * sh * sh / th2, th2


def exp_mat(phi0: float, phi1: float, phi2: float) -> tuple[float, ...]:
    """``exp(sk(phi))`` row-major (same as :func:`companion.frames.exp_so3`)."""
    A, B, th2 = rodrigues_ab(phi0, phi1, phi2)
    b01, b02, b12 = B * phi0 * phi1, B * phi0 * phi2, B * phi1 * phi2
    return (1.0 + B * (phi0 * phi0 - th2), -A * phi2 + b01, A * phi1 + b02,
            A * phi2 + b01, 1.0 + B * (phi1 * phi1 - th2), -A * phi0 + b12,
            -A * phi1 + b02, A * phi0 + b12, 1.0 + B * (phi2 * phi2 - th2))


def matmul3(a: tuple[float, ...] | list[float], b: tuple[float, ...]) -> list[float]:
    return [a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]
            for i in range(3) for j in range(3)]


def body_torque(c: Derived, mt: list[float] | tuple[float, ...]) -> tuple[float, float, float]:
    t1, t2, t3, t4 = mt
    a = c.arm_xy
    return (-a * (t1 - t2 - t3 + t4), a * (t1 - t2 + t3 - t4), c.km * (t1 + t2 - t3 - t4))


def omega_dot(c: Derived, w: list[float] | tuple[float, ...],
               tq: tuple[float, float, float]) -> tuple[float, float, float]:
    """Euler's equation (1d) with a diagonal inertia."""
    w0, w1, w2 = w
    return (((c.Iy - c.Iz) * w1 * w2 + tq[0]) / c.Ix,
            ((c.Iz - c.Ix) * w2 * w0 + tq[1]) / c.Iy,
            ((c.Ix - c.Iy) * w0 * w1 + tq[2]) / c.Iz)


def pid_motor_cmds(c: Derived, wsp: tuple[float, ...], w: list[float], ri: list[float],
         alpha: tuple[float, float, float], thr_norm: float
         ) -> tuple[list[float], list[float]]:
    """PX4 rate controller + mixer: motor thrust commands [N] and integrator rates."""
    u = [0.0, 0.0, 0.0]
    dri = [0.0, 0.0, 0.0]
    for i in range(3):
        e = wsp[i] - w[i]
        lim = c.out_lim[i]
        ui = c.kp[i] * e + ri[i] - c.kd[i] * alpha[i]
        u[i] = -lim if ui < -lim else lim if ui > lim else ui
        f = 1.0 - (e / _I_FACTOR_RATE) ** 2
        d = c.ki[i] * e * (f if f > 0.0 else 0.0)
        il = c.int_lim[i]
        if (ri[i] >= il and d > 0.0) or (ri[i] <= -il and d < 0.0):
            d = 0.0
        dri[i] = d
    out = mix_quad_x(u[0], u[1], u[2], thr_norm)
    return [o * c.tmax for o in out], dri


def rhs(c: Derived, y: list[float], R0: tuple[float, ...] | list[float],
         wsp: tuple[float, ...], Tc: float, wind: tuple[float, ...],
         held: tuple[list[float], list[float]] | None = None) -> list[float]:
    """Derivative of the integration vector ``y = [p, v, phi, omega, motors, rate_int]``.

    ``held``: the rate controller's motor commands and integrator rates, sampled at the
    start of the step and held over it (a discrete rate loop at the physics rate, as
    PX4 runs its rate controller on each gyro sample); ``None`` evaluates the PID
    continuously inside the stage."""
    phi0, phi1, phi2 = y[6], y[7], y[8]
    mode = c.mode
    if mode == 0:
        w = wsp
        dw: tuple[float, ...] = (0.0, 0.0, 0.0)
    else:
        w = y[9:12]
    mt = y[12:16]
    dri: list[float] | tuple[float, ...] = (0.0, 0.0, 0.0)
    if mode == 2:
        # D on the measured angular acceleration, from the actual (lagged) motor thrusts
        tq = body_torque(c, mt)
        if held is None:
            alpha = omega_dot(c, w, tq)
            mcmd, dri = pid_motor_cmds(c, wsp, w, y[16:19], alpha, Tc / c.tot_max)
        else:
            mcmd, dri = held
        dmt = [(mc - m) * c.inv_tau_m for mc, m in zip(mcmd, mt, strict=True)]
        dw = omega_dot(c, w, tq)
        T = mt[0] + mt[1] + mt[2] + mt[3]
    else:
        if mode == 1:
            k = c.inv_tau_w
            dw = ((wsp[0] - w[0]) * k, (wsp[1] - w[1]) * k, (wsp[2] - w[2]) * k)
        if c.tau_m > 0.0:
            q = 0.25 * Tc
            k = c.inv_tau_m
            dmt = [(q - mt[0]) * k, (q - mt[1]) * k, (q - mt[2]) * k, (q - mt[3]) * k]
            T = mt[0] + mt[1] + mt[2] + mt[3]
        else:
            dmt = [0.0, 0.0, 0.0, 0.0]
            T = Tc
    # thrust axis z_B in W: R0 exp(phi) e3
    A, B, th2 = rodrigues_ab(phi0, phi1, phi2)
    b0 = A * phi1 + B * phi0 * phi2
    b1 = -A * phi0 + B * phi1 * phi2
    b2 = 1.0 + B * (phi2 * phi2 - th2)
    z0 = R0[0] * b0 + R0[1] * b1 + R0[2] * b2
    z1 = R0[3] * b0 + R0[4] * b1 + R0[5] * b2
    z2 = R0[6] * b0 + R0[7] * b1 + R0[8] * b2
    v0, v1, v2 = y[3], y[4], y[5]
    Tm = T / c.m
    dr = c.drag
    a0 = -Tm * z0 - dr * (v0 - wind[0])
    a1 = -Tm * z1 - dr * (v1 - wind[1])
    a2 = -Tm * z2 + c.g - dr * (v2 - wind[2])
    # dphi/dt = Jr^-1(phi) omega = w + phi x w / 2 + phi x (phi x w) / 12 + O(|phi|^3)
    # (right-trivialised: R = R0 exp(phi), dR/dt = R sk(w)); enough for 4th order
    w0, w1, w2 = w
    c0 = phi1 * w2 - phi2 * w1
    c1 = phi2 * w0 - phi0 * w2
    c2 = phi0 * w1 - phi1 * w0
    d0 = phi1 * c2 - phi2 * c1
    d1 = phi2 * c0 - phi0 * c2
    d2 = phi0 * c1 - phi1 * c0
    return [v0, v1, v2, a0, a1, a2,
            w0 + 0.5 * c0 + d0 / 12.0, w1 + 0.5 * c1 + d1 / 12.0, w2 + 0.5 * c2 + d2 / 12.0,
            dw[0], dw[1], dw[2], dmt[0], dmt[1], dmt[2], dmt[3], dri[0], dri[1], dri[2]]

