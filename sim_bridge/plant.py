"""Vehicle plant: rigid body, motors and body-rate loop (pure ``f(t, x, u, params)``).

Dynamics of the paper (eq. 1b-1d, 2), written with the world-frame velocity
``v_W = R_WB V``::

    dp_W/dt  = v_W
    dv_W/dt  = (1/m) R_WB f_B + a_drag,   f_B = -T e3 + m g R_WB^T e3      (eq. 2)
    a_drag   = -drag_1_s (v_W - wind_W)
    dR_WB/dt = R_WB sk(omega_B)                                            (eq. 1c)
    I domega_B/dt = -omega_B x I omega_B + Gamma_B                         (eq. 1d)

Rate loop (``VehicleParams.rate_loop``):

- ``"ideal"`` (the paper): ``omega_B := omega_sp`` exactly; the torque is never formed.
- ``"first_order"``: ``domega_B/dt = (omega_sp - omega_B) / rate_tau_s``.
- ``"pid"``: PX4-style multicopter rate PID (P and I on the rate error, D on the measured
  angular acceleration, integrator clamp), output as a normalised torque in [-1, 1] per
  axis, PX4 quad-X mixer with airmode off (roll/pitch before thrust, thrust only
  reduced, yaw last), four motors each with a first-order lag ``motor_tau_s`` and
  saturation ``[0, max_thrust_per_motor_N]``; the rigid body (1d) then integrates. The
  controller is continuous-time (evaluated inside every RK4 stage); it needs
  ``motor_tau_s > 0`` (the D term reads the angular acceleration of the lagged motors).

The collective demand ``thrust_sp_N`` is scaled by ``thrust_scale`` (true/commanded) and
limited to ``[0, 4 max_thrust_per_motor_N]`` in every model. With ``motor_tau_s > 0`` the
ideal and first-order models also lag the (equal) motor thrusts.

:func:`step` integrates one interval with a 4th-order Runge-Kutta-Munthe-Kaas scheme: the
attitude is ``R_WB(t_k + s) = R_WB(t_k) exp(sk(phi(s)))`` with ``dphi/ds = Jr^-1(phi)
omega`` (the right-trivialised ``dexp^-1``), so ``R_WB`` stays on SO(3) to rounding and a
constant body rate is integrated exactly. The inner arithmetic (``_plant_kernels``) is
scalar code on packed float64 vectors, compiled with numba when it is installed (plain
Python otherwise, or with ``SIM_BRIDGE_JIT=0``: same numbers, 15-20x slower). The first
step of a process loads the compiled code (:func:`compile_kernels`, ~0.5 s from the
on-disk cache; call it up front to keep that out of a timed loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.frames import is_rotation
from sim_bridge import _plant_kernels as kern
from sim_bridge._plant_kernels import N_X, Derived, compile_kernels, pack_constants

Vec = NDArray[np.float64]

RATE_LOOPS = ("ideal", "first_order", "pid")
__all__ = ["RATE_LOOPS", "PlantCommand", "PlantDerivative", "PlantState", "VehicleParams",
           "compile_kernels", "derivatives", "hover_thrust_N", "initial_state", "mix_quad_x",
           "specific_force_B_m_s2", "step", "throttle_to_thrust_N", "thrust_to_throttle"]


def _finite_tuple(name: str, v: object, n: int, positive: bool = False) -> tuple[float, ...]:
    try:
        t = tuple(float(x) for x in v)  # type: ignore[union-attr]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {n} numbers, got {v!r}") from exc
    if len(t) != n:
        raise ValueError(f"{name} must have {n} elements, got {len(t)}")
    if not all(math.isfinite(x) for x in t):
        raise ValueError(f"{name} must be finite, got {t}")
    if positive and not all(x > 0.0 for x in t):
        raise ValueError(f"{name} must be > 0, got {t}")
    return t


def _finite_float(name: str, v: object, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False) -> float:
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {v!r}") from exc
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise ValueError(f"{name} must be <= {hi}, got {x}")
    return x



@dataclass(frozen=True)
class VehicleParams:
    """Physical and rate-loop parameters of the vehicle (SI units, FRD body).

    Defaults (other than mass and inertia, which have none) describe a ~5 kg quad X of
    0.6 m diagonal, thrust-to-weight about 2, PX4 rate gains, and the paper's ideal rate
    loop without motor lag. For a 1.5 kg quad set e.g. ``arm_length_m=0.25,
    max_thrust_per_motor_N=8.0``; the default rate gains suit both (tested with
    ``motor_tau_s`` 0.02-0.035 s; slower motors want lower P). ``rate_loop="pid"`` needs
    ``motor_tau_s > 0``.

    The PID gains are PX4's normalised ones (``MC_ROLLRATE_P`` ...: normalised torque per
    rad/s); a normalised torque of 1 is converted to N m by the mixer geometry, exactly as
    PX4's control allocation normalises its effectiveness matrix: roll/pitch 1 moves each
    motor by 0.707 of its range (``2 arm max_thrust`` N m), yaw 1 by its full range
    (``4 yaw_moment_coeff_m max_thrust`` N m).
    """

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    gravity_m_s2: float = 9.81
    drag_1_s: float = 0.0
    rate_loop: str = "ideal"
    rate_tau_s: float = 0.05
    # PX4 v1.14 defaults MC_{ROLL,PITCH,YAW}RATE_{P,I,D}, MC_{RR,PR,YR}_INT_LIM, except
    # MC_YAWRATE_P raised 0.2 -> 0.4 so that a 0.5 rad/s yaw step settles within 10 % in
    # 0.3 s on a 1.5-5 kg quad (0.2 takes ~0.35-0.45 s with PX4's CA_ROTORn_KM = 0.05).
    rate_kp: tuple[float, float, float] = (0.15, 0.15, 0.4)
    rate_ki: tuple[float, float, float] = (0.2, 0.2, 0.1)
    rate_kd: tuple[float, float, float] = (0.003, 0.003, 0.0)
    rate_int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)
    torque_lim: tuple[float, float, float] = (1.0, 1.0, 1.0)  # |normalised torque sp|
    arm_length_m: float = 0.3  # centre to rotor axis
    yaw_moment_coeff_m: float = 0.05  # rotor drag torque / thrust (PX4 CA_ROTORn_KM)
    motor_tau_s: float = 0.0  # thrust lag; 0 = instantaneous (not allowed with "pid")
    max_thrust_per_motor_N: float = 25.0
    thrust_expo: float = 0.0  # MOT_THST_EXPO-like curve of throttle_to_thrust_N, in [0, 1]
    thrust_scale: float = 1.0  # true thrust / commanded thrust
    _c: Derived = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "mass_kg", _finite_float("mass_kg", self.mass_kg, 0.0, lo_open=True))
        set_(self, "inertia_kg_m2",
             _finite_tuple("inertia_kg_m2", self.inertia_kg_m2, 3, positive=True))
        set_(self, "gravity_m_s2", _finite_float("gravity_m_s2", self.gravity_m_s2, 0.0))
        set_(self, "drag_1_s", _finite_float("drag_1_s", self.drag_1_s, 0.0))
        if self.rate_loop not in RATE_LOOPS:
            raise ValueError(f"rate_loop must be one of {RATE_LOOPS}, got {self.rate_loop!r}")
        set_(self, "rate_tau_s", _finite_float("rate_tau_s", self.rate_tau_s, 0.0, lo_open=True))
        for name in ("rate_kp", "rate_ki", "rate_kd", "rate_int_lim"):
            t = _finite_tuple(name, getattr(self, name), 3)
            if any(x < 0.0 for x in t):
                raise ValueError(f"{name} must be >= 0, got {t}")
            set_(self, name, t)
        set_(self, "torque_lim", _finite_tuple("torque_lim", self.torque_lim, 3, positive=True))
        set_(self, "arm_length_m",
             _finite_float("arm_length_m", self.arm_length_m, 0.0, lo_open=True))
        set_(self, "yaw_moment_coeff_m",
             _finite_float("yaw_moment_coeff_m", self.yaw_moment_coeff_m, 0.0, lo_open=True))
        set_(self, "motor_tau_s", _finite_float("motor_tau_s", self.motor_tau_s, 0.0))
        set_(self, "max_thrust_per_motor_N",
             _finite_float("max_thrust_per_motor_N", self.max_thrust_per_motor_N, 0.0,
                           lo_open=True))
        set_(self, "thrust_expo", _finite_float("thrust_expo", self.thrust_expo, 0.0, 1.0))
        set_(self, "thrust_scale",
             _finite_float("thrust_scale", self.thrust_scale, 0.0, lo_open=True))
        tm = self.motor_tau_s
        if self.rate_loop == "pid" and tm <= 0.0:
            raise ValueError("rate_loop 'pid' models the motors and needs motor_tau_s > 0 "
                             "(typically 0.02-0.05 s)")
        set_(self, "_c", pack_constants(
            RATE_LOOPS.index(self.rate_loop), self.mass_kg, self.gravity_m_s2,
            self.drag_1_s, self.inertia_kg_m2, self.rate_tau_s, tm,
            self.max_thrust_per_motor_N, self.arm_length_m, self.yaw_moment_coeff_m,
            self.rate_kp, self.rate_ki, self.rate_kd, self.rate_int_lim, self.torque_lim,
            self.thrust_scale))


def _ro(a: Vec) -> Vec:
    a.setflags(write=False)
    return a


def _vec(name: str, v: object, shape: tuple[int, ...]) -> Vec:
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape {shape}, got {v!r}") from exc
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    # a finite sum proves every element finite (fast path); an overflowing one does not
    if not math.isfinite(sum(a.ravel().tolist())) and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return _ro(a)


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class PlantState:
    """Full plant state at time ``t_s`` (arrays are read-only copies)."""

    t_s: float
    p_W_m: Vec
    v_W_m_s: Vec
    R_WB: Vec
    omega_B_rad_s: Vec
    motor_thrust_N: Vec  # (4,) actual thrust of motors 1..4 (PX4 quad X order)
    rate_int: Vec  # (3,) rate-PID integrator, normalised torque units

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "t_s", _finite_float("t_s", self.t_s))
        set_(self, "p_W_m", _vec("p_W_m", self.p_W_m, (3,)))
        set_(self, "v_W_m_s", _vec("v_W_m_s", self.v_W_m_s, (3,)))
        R = _vec("R_WB", self.R_WB, (3, 3))
        if not is_rotation(R, 1e-6):
            raise ValueError(f"R_WB is not a rotation matrix: {R.tolist()}")
        set_(self, "R_WB", R)
        set_(self, "omega_B_rad_s", _vec("omega_B_rad_s", self.omega_B_rad_s, (3,)))
        mt = _vec("motor_thrust_N", self.motor_thrust_N, (4,))
        if np.any(mt < 0.0):
            raise ValueError(f"motor_thrust_N must be >= 0, got {mt.tolist()}")
        set_(self, "motor_thrust_N", mt)
        set_(self, "rate_int", _vec("rate_int", self.rate_int, (3,)))


def _fast_state(t: float, x: Vec) -> PlantState:
    """Build a PlantState from a trusted packed state (``_plant_kernels`` layout),
    skipping validation (hot path): the fields are read-only views of ``x``, which the
    state keeps (``_x``) for the next :func:`step`."""
    x.setflags(write=False)
    s = object.__new__(PlantState)
    s.__dict__.update(
        t_s=t, p_W_m=x[0:3], v_W_m_s=x[3:6], R_WB=x[6:15].reshape(3, 3),
        omega_B_rad_s=x[15:18], motor_thrust_N=x[18:22], rate_int=x[22:25], _x=x[:N_X])
    return s


def _packed(state: PlantState) -> Vec:
    """The packed state ``[p, v, R row-major, omega, motors, rate_int]`` (read-only)."""
    x = state.__dict__.get("_x")
    if x is None:  # built by the constructor (or dataclasses.replace): pack once
        x = _ro(np.concatenate((state.p_W_m, state.v_W_m_s, state.R_WB.ravel(),
                                state.omega_B_rad_s, state.motor_thrust_N, state.rate_int)))
        state.__dict__["_x"] = x
    return x


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class PlantCommand:
    """Rate-loop input: body-rate setpoint and collective thrust demand (along -z_B)."""

    omega_sp_B_rad_s: Vec
    thrust_sp_N: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "omega_sp_B_rad_s",
                           _vec("omega_sp_B_rad_s", self.omega_sp_B_rad_s, (3,)))
        object.__setattr__(self, "thrust_sp_N", _finite_float("thrust_sp_N", self.thrust_sp_N))


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class PlantDerivative:
    """Time derivative of a :class:`PlantState` (what ``f(t, x, u, p)`` returns)."""

    p_dot_W_m_s: Vec
    v_dot_W_m_s2: Vec
    R_dot_WB_1_s: Vec  # R_WB sk(omega_B); omega_B = omega_sp for the ideal loop
    omega_dot_B_rad_s2: Vec  # 0 for the ideal loop (omega is algebraic)
    motor_thrust_dot_N_s: Vec
    rate_int_dot_1_s: Vec



def _wind3(wind_W_m_s: object) -> tuple[float, float, float]:
    try:
        w0, w1, w2 = wind_W_m_s  # type: ignore[misc]
        w0, w1, w2 = float(w0), float(w1), float(w2)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"wind_W_m_s must be 3 numbers, got {wind_W_m_s!r}") from exc
    if not (math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2)):
        raise ValueError(f"wind_W_m_s must be finite, got {(w0, w1, w2)}")
    return w0, w1, w2


def _collective(c: Derived, cmd: PlantCommand) -> float:
    T = c.tscale * cmd.thrust_sp_N
    return 0.0 if T < 0.0 else min(T, c.tot_max)


# --- public API --------------------------------------------------------------------


def hover_thrust_N(params: VehicleParams) -> float:
    """Collective thrust *command* that hovers: ``m g / thrust_scale`` [N]."""
    return params.mass_kg * params.gravity_m_s2 / params.thrust_scale


def throttle_to_thrust_N(throttle: float, params: VehicleParams) -> float:
    """Collective throttle in [0, 1] to nominal thrust [N] through the thrust curve
    ``frac = (1 - e) thr + e thr^2`` (ArduCopter ``MOT_THST_EXPO``), times the
    maximum collective thrust ``4 max_thrust_per_motor_N``. An array of throttles
    (simulated batches) is mapped entry by entry, unchecked."""
    thr = (_finite_float("throttle", throttle, 0.0, 1.0) if np.ndim(throttle) == 0
           else np.asarray(throttle, dtype=float))
    e = params.thrust_expo
    return 4.0 * params.max_thrust_per_motor_N * ((1.0 - e) * thr + e * thr * thr)


def thrust_to_throttle(thrust_N: float, params: VehicleParams) -> float:
    """Inverse of :func:`throttle_to_thrust_N`; ``thrust_N`` in [0, 4 max thrust]."""
    tot = 4.0 * params.max_thrust_per_motor_N
    f = _finite_float("thrust_N", thrust_N, 0.0, tot) / tot
    e = params.thrust_expo
    if e < 1e-9 or f <= 0.0:
        return f
    b = 1.0 - e
    # stable root of e x^2 + b x - f = 0
    return min(1.0, 2.0 * f / (b + math.sqrt(b * b + 4.0 * e * f)))


def initial_state(p_W_m: object, R_WB: object = None, v_W_m_s: object = None,
                  params: VehicleParams | None = None, t_s: float = 0.0) -> PlantState:
    """State at rest in rotation (``omega = 0``) with the motors at hover thrust
    (``m g / 4`` each, true thrust), integrator zero. ``R_WB`` defaults to identity and
    ``v_W_m_s`` to zero; ``params`` is required."""
    if params is None:
        raise ValueError("initial_state needs params (a VehicleParams)")
    R = np.eye(3) if R_WB is None else R_WB
    v = np.zeros(3) if v_W_m_s is None else v_W_m_s
    q = 0.25 * params.mass_kg * params.gravity_m_s2
    return PlantState(t_s=t_s, p_W_m=p_W_m, v_W_m_s=v, R_WB=R, omega_B_rad_s=np.zeros(3),
                      motor_thrust_N=np.full(4, q), rate_int=np.zeros(3))


def derivatives(t_s: float, state: PlantState, cmd: PlantCommand, params: VehicleParams,
                wind_W_m_s: object = (0.0, 0.0, 0.0)) -> PlantDerivative:
    """``f(t, x, u, p)``: the time derivative of ``state`` under ``cmd`` (``t_s`` is
    accepted for the standard signature; the plant is time-invariant)."""
    _finite_float("t_s", t_s)
    c = params._c
    w0, w1, w2 = _wind3(wind_W_m_s)
    compile_kernels()  # once per process; a no-op after that
    d = _ro(kern.derivative_kernel(c.k, _packed(state), cmd.omega_sp_B_rad_s,
                                   _collective(c, cmd), w0, w1, w2))
    return PlantDerivative(p_dot_W_m_s=d[0:3], v_dot_W_m_s2=d[3:6],
                           R_dot_WB_1_s=d[19:28].reshape(3, 3), omega_dot_B_rad_s2=d[9:12],
                           motor_thrust_dot_N_s=d[12:16], rate_int_dot_1_s=d[16:19])


def step(state: PlantState, cmd: PlantCommand, dt_s: float, params: VehicleParams,
         wind_W_m_s: object = (0.0, 0.0, 0.0)) -> PlantState:
    """Advance ``state`` by ``dt_s`` with ``cmd`` and ``wind_W_m_s`` held (RKMK4)."""
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    c = params._c
    if (c.mode == 1 and dt_s > 2.5 / c.inv_tau_w) or (c.tau_m > 0.0 and dt_s > 2.5 * c.tau_m):
        raise ValueError(f"dt_s={dt_s} is too large for rate_tau_s={params.rate_tau_s} / "
                         f"motor_tau_s={params.motor_tau_s} (RK4 needs dt <= 2.5 tau)")
    w0, w1, w2 = _wind3(wind_W_m_s)
    compile_kernels()  # once per process; a no-op after that
    x = kern.step_kernel(c.k, _packed(state), cmd.omega_sp_B_rad_s, _collective(c, cmd),
                         w0, w1, w2, float(dt_s))
    t = state.t_s + dt_s
    if not math.isfinite(x[N_X]):  # a NaN or inf anywhere makes the sum non-finite
        raise ValueError(f"plant state became non-finite after step to t={t}")
    return _fast_state(t, x)


def mix_quad_x(roll: float, pitch: float, yaw: float, thrust: float) -> list[float]:
    """PX4 quad-X mixer with airmode off (``MultirotorMixer::mix_airmode_disabled``).

    Inputs are normalised (torques in [-1, 1], ``thrust`` = collective / (4 max thrust));
    returns the four motor outputs in [0, 1] (motor order 1..4 of PX4's quad X). Thrust
    is only ever reduced to make room for roll and pitch, roll and pitch are then scaled
    down if they still do not fit, and yaw is added last with what is left.
    """
    compile_kernels()
    return list(kern.mix_kernel(float(roll), float(pitch), float(yaw), float(thrust)))


def specific_force_B_m_s2(state: PlantState, params: VehicleParams,
                          wind_W_m_s: object = (0.0, 0.0, 0.0)) -> Vec:
    """Accelerometer reading (non-gravitational force / mass) in FRD body axes:
    ``-T/m e3 + R_WB^T a_drag`` with ``T`` the actual motor thrust sum (about
    ``(0, 0, -g)`` in hover)."""
    w0, w1, w2 = _wind3(wind_W_m_s)
    T = float(np.sum(state.motor_thrust_N))
    dr = params.drag_1_s
    v = state.v_W_m_s
    a_W = np.array([-dr * (v[0] - w0), -dr * (v[1] - w1), -dr * (v[2] - w2)])
    f = state.R_WB.T @ a_W
    f[2] -= T / params.mass_kg
    return f


def step_ideal_batch(p_W_m: Vec, v_W_m_s: Vec, R_WB: Vec, omega_B_rad_s: Vec,
                     thrust_N: Vec, dt_s: float, params: VehicleParams,
                     n_sub: int = 2) -> tuple[Vec, Vec, Vec]:
    """Vectorised ideal-rate-loop plant (``rate_loop="ideal"``, no motor lag, calm air)
    for many vehicles at once: arrays with a leading batch dimension, rates and thrust
    held over ``dt_s``. The attitude follows ``R exp(sk(omega) t)`` exactly; position
    and velocity use RK4 on ``n_sub`` sub-steps with that attitude. For the basin map;
    tested against :func:`step`."""
    from companion.frames import exp_so3

    m, g, c = params.mass_kg, params.gravity_m_s2, params.drag_1_s
    Tm = (np.asarray(thrust_N, dtype=float) * params.thrust_scale / m)[..., None]
    h = dt_s / n_sub
    p, v, R = p_W_m, v_W_m_s, R_WB
    Rh2 = exp_so3(omega_B_rad_s * (0.5 * h))
    g3 = np.array([0.0, 0.0, g])

    def acc(Rt: Vec, vt: Vec) -> Vec:
        return g3 - Tm * Rt[..., :, 2] - c * vt

    for _ in range(n_sub):
        Rm = R @ Rh2
        R1 = Rm @ Rh2
        k1v = acc(R, v)
        k2v = acc(Rm, v + 0.5 * h * k1v)
        k3v = acc(Rm, v + 0.5 * h * k2v)
        k4v = acc(R1, v + h * k3v)
        p = p + h * v + (h * h / 6.0) * (k1v + k2v + k3v)
        v = v + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        R = R1
    return p, v, R
