"""Kernels of :mod:`sim_bridge.plant` (private): PX4 quad-X mixer, rate PID, Rodrigues
helpers, the right-hand side on the flat integration vector and one whole RKMK4 step.

Written once, in the subset of Python that numba compiles (floats, tuples, float64
arrays; no dataclasses, no Python lists) and marked ``@kernel`` (``companion.jit``, the
law's kernels' mechanism). :func:`compile_kernels` (called by ``plant`` on the first
step, so that importing the plant stays cheap) replaces every kernel in this module by
``numba.njit(cache=True)`` of itself (machine code cached in ``__pycache__``; a cold
compile takes a few seconds, a cached load about 0.5 s per process). Without numba, or
with ``SIM_BRIDGE_JIT=0`` (or ``COMPANION_JIT=0``) in the environment, the very same
functions run as plain Python (same numbers, 15-20x slower). Callers look kernels up on
the module (``kern.step_kernel``) so they see the compiled ones.

Packed layouts (float64 vectors):

- constants ``c``: the ``K_*`` indices below, built by :func:`pack_constants`;
- state ``x`` (25): ``p_W (3), v_W (3), R_WB row-major (9), omega_B (3), motors (4),
  rate_int (3)``;
- integration vector ``y`` (19): ``p, v, phi (3), omega, motors, rate_int`` with the
  attitude ``R_WB = R0 exp(sk(phi))`` relative to the step's initial ``R0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.jit import KernelSet, jit_enabled

Vec = NDArray[np.float64]

KERNELS = KernelSet(globals())
kernel = KERNELS.kernel


def compile_kernels() -> bool:
    """Compile (or load from the cache) every kernel, once per process. Returns whether
    the kernels are compiled (False: the plain-Python fallback is in use).

    The step kernel gets an explicit signature with read-only arrays (what the plant
    passes): one specialisation, compiled (or loaded) here rather than inside the first
    step, and a writable array (e.g. from an unpickled state) is converted instead of
    compiling another. The other kernels compile lazily on their first call."""
    if KERNELS.tried or not jit_enabled():
        return KERNELS.compile()
    from numba import types as nt

    f8 = nt.float64
    ro = nt.Array(f8, 1, "C", readonly=True)
    out = nt.Array(f8, 1, "C")
    return KERNELS.compile({"step_kernel": out(ro, ro, ro, f8, f8, f8, f8, f8)})


S2 = math.sqrt(0.5)
# PX4 quad X, motors 1..4: front-right (CCW), rear-left (CCW), front-left (CW),
# rear-right (CW). Body FRD positions (x, y) = arm/sqrt(2) * (SX, SY); a CCW rotor (seen
# from above) reacts on the body with +yaw (nose right) in FRD.
_SX = (1.0, -1.0, 1.0, -1.0)
_SY = (1.0, -1.0, -1.0, 1.0)
_SPIN = (1.0, 1.0, -1.0, -1.0)
# normalised mixer columns (PX4 geometry normalisation: roll/pitch 0.707, yaw 1, thrust 1)
_MIX_R = (-S2 * _SY[0], -S2 * _SY[1], -S2 * _SY[2], -S2 * _SY[3])
_MIX_P = (S2 * _SX[0], S2 * _SX[1], S2 * _SX[2], S2 * _SX[3])
_MIX_Y = _SPIN
_MIX_T = (1.0, 1.0, 1.0, 1.0)
_I_FACTOR_RATE = math.radians(400.0)  # PX4: integrator weight 1 - (e / 400 deg/s)^2

# indices into the packed constants
(K_MODE, K_M, K_G, K_DRAG, K_IX, K_IY, K_IZ, K_INV_TAU_W, K_TAU_M, K_INV_TAU_M, K_TMAX,
 K_TOT_MAX, K_ARM, K_KM) = range(14)
K_KP, K_KI, K_KD, K_ILIM, K_OLIM = 14, 17, 20, 23, 26  # 3 each
N_K = 29
N_X = 25  # packed state; step_kernel returns N_X + 1 (the last: sum of the new y)


@dataclass(frozen=True)
class Derived:
    """Constants precomputed from ``VehicleParams`` (built in its ``__post_init__``);
    ``k`` packs them for the kernels."""

    mode: int
    tau_m: float
    inv_tau_w: float
    tot_max: float
    tscale: float
    k: Vec


def pack_constants(mode: int, m: float, g: float, drag: float,
                   inertia: tuple[float, float, float], rate_tau_s: float, tau_m: float,
                   tmax: float, arm: float, km: float, kp: tuple[float, ...],
                   ki: tuple[float, ...], kd: tuple[float, ...], int_lim: tuple[float, ...],
                   out_lim: tuple[float, ...], tscale: float) -> Derived:
    k = np.array([float(mode), m, g, drag, *inertia, 1.0 / rate_tau_s, tau_m,
                  (1.0 / tau_m) if tau_m > 0.0 else 0.0, tmax, 4.0 * tmax, arm * S2, km,
                  *kp, *ki, *kd, *int_lim, *out_lim], dtype=np.float64)
    assert k.shape == (N_K,)
    k.setflags(write=False)
    return Derived(mode=mode, tau_m=tau_m, inv_tau_w=1.0 / rate_tau_s, tot_max=4.0 * tmax,
                   tscale=tscale, k=k)


# --- mixer ---------------------------------------------------------------------------


@kernel
def _desat_gain(vec: tuple[float, ...], out: Vec, lo: float, hi: float) -> float:
    """PX4 ``MultirotorMixer::compute_desaturation_gain``."""
    k_min = 0.0
    k_max = 0.0
    for i in range(4):
        d = vec[i]
        o = out[i]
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


@kernel
def _min_sat(vec: tuple[float, ...], out: Vec, lo: float, hi: float,
             reduce_only: bool) -> None:
    """PX4 ``MultirotorMixer::minimize_saturation`` (in place)."""
    k1 = _desat_gain(vec, out, lo, hi)
    if reduce_only and k1 > 0.0:
        return
    for i in range(4):
        out[i] += k1 * vec[i]
    k2 = 0.5 * _desat_gain(vec, out, lo, hi)
    for i in range(4):
        out[i] += k2 * vec[i]


@kernel
def mix_kernel(roll: float, pitch: float, yaw: float, thrust: float
               ) -> tuple[float, float, float, float]:
    """PX4 quad-X mixer with airmode off (see ``plant.mix_quad_x``)."""
    out = np.empty(4)
    fits = True
    for i in range(4):
        o = roll * _MIX_R[i] + pitch * _MIX_P[i] + thrust
        out[i] = o
        f = o + yaw * _MIX_Y[i]
        if not (f >= 0.0 and f <= 1.0):
            fits = False
    if fits:  # nothing saturates: every desaturation gain below is zero
        return (out[0] + yaw * _MIX_Y[0], out[1] + yaw * _MIX_Y[1],
                out[2] + yaw * _MIX_Y[2], out[3] + yaw * _MIX_Y[3])
    _min_sat(_MIX_T, out, 0.0, 1.0, True)
    _min_sat(_MIX_R, out, 0.0, 1.0, False)
    _min_sat(_MIX_P, out, 0.0, 1.0, False)
    for i in range(4):
        out[i] += yaw * _MIX_Y[i]
    _min_sat(_MIX_Y, out, 0.0, 1.15, False)
    _min_sat(_MIX_T, out, 0.0, 1.0, True)
    for i in range(4):
        o = out[i]
        out[i] = 0.0 if o < 0.0 else 1.0 if o > 1.0 else o
    return (out[0], out[1], out[2], out[3])


# --- rotations -----------------------------------------------------------------------


@kernel
def rodrigues_ab(phi0: float, phi1: float, phi2: float) -> tuple[float, float, float]:
    """Rodrigues coefficients ``sin(t)/t`` and ``(1-cos t)/t^2`` and ``t^2``."""
    th2 = phi0 * phi0 + phi1 * phi1 + phi2 * phi2
    if th2 < 1e-8:
        return 1.0 - th2 / 6.0 + th2 * th2 / 120.0, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, th2
    th = math.sqrt(th2)
    sh = math.sin(0.5 * th)
    return math.sin(th) / th, 2.0 * sh * sh / th2, th2


@kernel
def exp_mat(phi0: float, phi1: float, phi2: float) -> tuple[float, ...]:
    """``exp(sk(phi))`` row-major (same as :func:`companion.frames.exp_so3`)."""
    A, B, th2 = rodrigues_ab(phi0, phi1, phi2)
    b01, b02, b12 = B * phi0 * phi1, B * phi0 * phi2, B * phi1 * phi2
    return (1.0 + B * (phi0 * phi0 - th2), -A * phi2 + b01, A * phi1 + b02,
            A * phi2 + b01, 1.0 + B * (phi1 * phi1 - th2), -A * phi0 + b12,
            -A * phi1 + b02, A * phi0 + b12, 1.0 + B * (phi2 * phi2 - th2))


@kernel
def matmul3_into(a: Vec, b: tuple[float, ...], out: Vec, off: int) -> None:
    """``out[off:off+9] = a @ b`` for row-major 3x3 ``a`` (array) and ``b`` (9-tuple)."""
    for i in range(3):
        a0, a1, a2 = a[3 * i], a[3 * i + 1], a[3 * i + 2]
        out[off + 3 * i] = a0 * b[0] + a1 * b[3] + a2 * b[6]
        out[off + 3 * i + 1] = a0 * b[1] + a1 * b[4] + a2 * b[7]
        out[off + 3 * i + 2] = a0 * b[2] + a1 * b[5] + a2 * b[8]


# --- rigid body and rate loop --------------------------------------------------------


@kernel
def body_torque(c: Vec, t1: float, t2: float, t3: float, t4: float
                ) -> tuple[float, float, float]:
    a = c[K_ARM]
    return (-a * (t1 - t2 - t3 + t4), a * (t1 - t2 + t3 - t4), c[K_KM] * (t1 + t2 - t3 - t4))


@kernel
def omega_dot(c: Vec, w0: float, w1: float, w2: float, tq0: float, tq1: float,
              tq2: float) -> tuple[float, float, float]:
    """Euler's equation (1d) with a diagonal inertia."""
    Ix, Iy, Iz = c[K_IX], c[K_IY], c[K_IZ]
    return (((Iy - Iz) * w1 * w2 + tq0) / Ix,
            ((Iz - Ix) * w2 * w0 + tq1) / Iy,
            ((Ix - Iy) * w0 * w1 + tq2) / Iz)


@kernel
def pid_motor_cmds(c: Vec, wsp: Vec, y: Vec, alpha: tuple[float, float, float],
                   thr_norm: float, held: Vec) -> None:
    """PX4 rate controller + mixer on ``y`` (omega ``y[9:12]``, integrator ``y[16:19]``):
    writes the motor thrust commands [N] to ``held[0:4]`` and the integrator rates to
    ``held[4:7]``."""
    u = np.empty(3)
    for i in range(3):
        e = wsp[i] - y[9 + i]
        ri = y[16 + i]
        lim = c[K_OLIM + i]
        ui = c[K_KP + i] * e + ri - c[K_KD + i] * alpha[i]
        u[i] = -lim if ui < -lim else lim if ui > lim else ui
        r = e / _I_FACTOR_RATE
        f = 1.0 - r * r
        d = c[K_KI + i] * e * (f if f > 0.0 else 0.0)
        il = c[K_ILIM + i]
        if (ri >= il and d > 0.0) or (ri <= -il and d < 0.0):
            d = 0.0
        held[4 + i] = d
    mix = mix_kernel(u[0], u[1], u[2], thr_norm)
    for i in range(4):
        held[i] = mix[i] * c[K_TMAX]


@kernel
def rhs(c: Vec, y: Vec, R0: Vec, wsp: Vec, Tc: float, wind0: float, wind1: float,
        wind2: float, held: Vec, use_held: bool, dy: Vec) -> None:
    """Derivative of the integration vector ``y`` into ``dy``.

    ``use_held``: the rate controller's motor commands and integrator rates are
    ``held[0:7]``, sampled at the start of the step and held over it (a discrete rate
    loop at the physics rate, as PX4 runs its rate controller on each gyro sample);
    otherwise (mode "pid") the PID is evaluated continuously here, into ``held``."""
    phi0, phi1, phi2 = y[6], y[7], y[8]
    mode = c[K_MODE]
    if mode == 0.0:
        w0, w1, w2 = wsp[0], wsp[1], wsp[2]
    else:
        w0, w1, w2 = y[9], y[10], y[11]
    m0, m1, m2, m3 = y[12], y[13], y[14], y[15]
    for i in (9, 10, 11, 16, 17, 18):
        dy[i] = 0.0
    if mode == 2.0:
        # D on the measured angular acceleration, from the actual (lagged) motor thrusts
        tq0, tq1, tq2 = body_torque(c, m0, m1, m2, m3)
        if not use_held:
            alpha = omega_dot(c, w0, w1, w2, tq0, tq1, tq2)
            pid_motor_cmds(c, wsp, y, alpha, Tc / c[K_TOT_MAX], held)
        for i in range(4):
            dy[12 + i] = (held[i] - y[12 + i]) * c[K_INV_TAU_M]
        dy[9], dy[10], dy[11] = omega_dot(c, w0, w1, w2, tq0, tq1, tq2)
        dy[16], dy[17], dy[18] = held[4], held[5], held[6]
        T = m0 + m1 + m2 + m3
    else:
        if mode == 1.0:
            k = c[K_INV_TAU_W]
            dy[9] = (wsp[0] - w0) * k
            dy[10] = (wsp[1] - w1) * k
            dy[11] = (wsp[2] - w2) * k
        if c[K_TAU_M] > 0.0:
            q = 0.25 * Tc
            for i in range(4):
                dy[12 + i] = (q - y[12 + i]) * c[K_INV_TAU_M]
            T = m0 + m1 + m2 + m3
        else:
            for i in range(4):
                dy[12 + i] = 0.0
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
    Tm = T / c[K_M]
    dr = c[K_DRAG]
    dy[0] = v0
    dy[1] = v1
    dy[2] = v2
    dy[3] = -Tm * z0 - dr * (v0 - wind0)
    dy[4] = -Tm * z1 - dr * (v1 - wind1)
    dy[5] = -Tm * z2 + c[K_G] - dr * (v2 - wind2)
    # dphi/dt = Jr^-1(phi) omega = w + phi x w / 2 + phi x (phi x w) / 12 + O(|phi|^3)
    # (right-trivialised: R = R0 exp(phi), dR/dt = R sk(w)); enough for 4th order
    c0 = phi1 * w2 - phi2 * w1
    c1 = phi2 * w0 - phi0 * w2
    c2 = phi0 * w1 - phi1 * w0
    d0 = phi1 * c2 - phi2 * c1
    d1 = phi2 * c0 - phi0 * c2
    d2 = phi0 * c1 - phi1 * c0
    dy[6] = w0 + 0.5 * c0 + d0 / 12.0
    dy[7] = w1 + 0.5 * c1 + d1 / 12.0
    dy[8] = w2 + 0.5 * c2 + d2 / 12.0


@kernel
def _y_of_x(x: Vec) -> Vec:
    """Integration vector at the start of a step (``phi = 0``) from the packed state."""
    y = np.zeros(19)
    y[0:6] = x[0:6]
    y[9:19] = x[15:25]
    return y


@kernel
def _axpy(y: Vec, a: float, k: Vec, out: Vec) -> None:
    """``out = y + a k`` (19 elements)."""
    for i in range(19):
        out[i] = y[i] + a * k[i]


@kernel
def derivative_kernel(c: Vec, x: Vec, wsp: Vec, Tc: float, wind0: float, wind1: float,
                      wind2: float) -> Vec:
    """``[dy (19), dR_WB/dt row-major (9)]`` of the packed state ``x`` (continuous PID)."""
    y = _y_of_x(x)
    out = np.empty(28)
    held = np.zeros(7)
    rhs(c, y, x[6:15], wsp, Tc, wind0, wind1, wind2, held, False, out)
    if c[K_MODE] == 0.0:
        w0, w1, w2 = wsp[0], wsp[1], wsp[2]
    else:
        w0, w1, w2 = y[9], y[10], y[11]
    matmul3_into(x[6:15], (0.0, -w2, w1, w2, 0.0, -w0, -w1, w0, 0.0), out, 19)
    return out


@kernel
def step_kernel(c: Vec, x: Vec, wsp: Vec, Tc: float, wind0: float, wind1: float,
                wind2: float, h: float) -> Vec:
    """One RKMK4 step of ``h`` from the packed state ``x`` with ``wsp``, ``Tc`` and the
    wind held: the new packed state (25) and, last, the sum of the new integration
    vector (non-finite iff something in it is)."""
    mode = c[K_MODE]
    R0 = x[6:15]
    y = _y_of_x(x)
    held = np.zeros(7)
    use_held = mode == 2.0
    if use_held:
        # discrete rate controller: sampled once per physics step, held over it
        tq0, tq1, tq2 = body_torque(c, y[12], y[13], y[14], y[15])
        alpha = omega_dot(c, y[9], y[10], y[11], tq0, tq1, tq2)
        pid_motor_cmds(c, wsp, y, alpha, Tc / c[K_TOT_MAX], held)
    h2 = 0.5 * h
    k1 = np.empty(19)
    k2 = np.empty(19)
    k3 = np.empty(19)
    k4 = np.empty(19)
    yt = np.empty(19)
    rhs(c, y, R0, wsp, Tc, wind0, wind1, wind2, held, use_held, k1)
    _axpy(y, h2, k1, yt)
    rhs(c, yt, R0, wsp, Tc, wind0, wind1, wind2, held, use_held, k2)
    _axpy(y, h2, k2, yt)
    rhs(c, yt, R0, wsp, Tc, wind0, wind1, wind2, held, use_held, k3)
    _axpy(y, h, k3, yt)
    rhs(c, yt, R0, wsp, Tc, wind0, wind1, wind2, held, use_held, k4)
    h6 = h / 6.0
    total = 0.0
    for i in range(19):
        yt[i] = y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        total += yt[i]
    out = np.empty(N_X + 1)
    for i in range(6):
        out[i] = yt[i]
    matmul3_into(R0, exp_mat(yt[6], yt[7], yt[8]), out, 6)
    for i in range(3):
        out[15 + i] = wsp[i] if mode == 0.0 else yt[9 + i]
        r = yt[16 + i]
        il = c[K_ILIM + i]
        out[22 + i] = -il if r < -il else il if r > il else r
    tmax = c[K_TMAX]
    q = 0.25 * Tc
    for i in range(4):
        m = yt[12 + i]
        if c[K_TAU_M] > 0.0:
            out[18 + i] = 0.0 if m < 0.0 else tmax if m > tmax else m
        else:
            out[18 + i] = q
    out[N_X] = total
    return out
