"""One step of the IBVS law: measurement + state -> rate/thrust setpoint + new state.

Sections 2-3 of the paper: the partial observer (``observer.py``) and the adaptive
backstepping law (``backstepping.py``), closed by the input mapping of eq. (5)
``u = (-Omega2 T, Omega1 T, -dT/dt)`` with the thrust ``T`` a controller state.

Timing (see docs/derivation.md, "Discrete implementation"): each call first advances the
controller states over ``[t_prev, t]`` with the previous measurement and the previously
*applied* input held (zero-order hold, as the autopilot holds a setpoint until the next
one), in the previous body frame; it then re-expresses them in the current body frame
with the measured attitude change ``R_WB(t)^T R_WB(t_prev)`` (this realises the
``-sk(Omega) x`` terms exactly), and finally evaluates the law at ``t``.

Saturation and anti-windup: body rates and thrust (and its rate) are limited. The filter
always integrates the input that was really applied (eq. 5 evaluated at the saturated
commands), so it stays consistent with the vehicle; ``T`` integrates the applied ``dT/dt``
and stays inside its limits; the adaptation of ``rho^`` and ``a^`` is frozen while a
command saturates; parameter projection keeps ``rho^`` and ``a^`` in configured positive
intervals (``a^`` crossing zero was seen to break the law on a realistic plant).

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.frames import E3
from companion.ibvs.backstepping import (
    ControlGains,
    LawTerms,
    law_terms,
    rates_thrust_from_u,
    u_from_rates_thrust,
)
from companion.ibvs.features import Features, mv
from companion.ibvs.observer import (
    FilterState,
    GainCoefficients,
    ObserverGains,
    gain_coefficients,
    gain_matrices,
    held_body_input,
    initial_filter_state,
    propagate_filter,
)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Limits:
    """Command limits. Rates in rad/s, thrust in N, thrust rate in N/s."""

    rate_max_rad_s: float  # |Omega1|, |Omega2| (the pair is scaled together)
    yaw_rate_max_rad_s: float
    thrust_min_N: float
    thrust_max_N: float
    thrust_rate_max_N_s: float


@dataclass(frozen=True)
class Projection:
    """Parameter projection intervals for the adaptive estimates."""

    rho_min: float
    rho_max: float
    a_min: float
    a_max: float


@dataclass(frozen=True)
class LawParams:
    """Everything the law needs, already validated (see companion.config)."""

    observer: ObserverGains
    control: ControlGains
    limits: Limits
    projection: Projection
    mass_kg: float
    gravity_m_s2: float
    b_star_W: Array  # desired feature vector in the world frame (q* = R^T b*)
    eta_W: Array  # target normal in the world frame, camera -> target
    yaw_gain_1_s: float = 1.0
    yaw_sp_rad: float | None = None  # None: no yaw loop (Omega3 = 0)
    max_dt_s: float = 0.25  # a longer gap between steps is a fault, not a step
    # a measurement up to this old is predicted to the step's time (docs/derivation.md
    # section 9); 0: used as if current (the paper)
    max_prediction_s: float = 0.0
    nominal_dt_s: float = 0.02  # expected setpoint period (the thrust is sent mid-ramp)
    coeffs: GainCoefficients = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "coeffs", gain_coefficients(self.observer))

    @property
    def hover_thrust_N(self) -> float:
        return self.mass_kg * self.gravity_m_s2


@dataclass(frozen=True)
class LawInput:
    """One measurement for the law (body frame)."""

    t_s: float
    features: Features
    R_WB: Array  # attitude estimate
    omega_B_rad_s: Array  # gyro (used only for the yaw loop's damping and diagnostics)
    age_s: float = 0.0  # the measurement was captured at t_s - age_s


@dataclass(frozen=True)
class RateThrustSetpoint:
    """Body-rate and collective-thrust setpoint (SET_ATTITUDE_TARGET, attitude ignored)."""

    t_s: float
    omega_B_rad_s: Array  # (3,) FRD body rates
    thrust_N: float  # collective thrust along -body z


@dataclass(frozen=True)
class LawState:
    """Controller state between steps (body frame of the previous step)."""

    t_s: float
    R_WB: Array
    filt: FilterState
    rho_hat: float
    a_hat: float
    T_N: float
    # held over the next interval (zero-order hold)
    q: Array
    Q: Array
    A: tuple[Array, Array, Array]  # observer gains (11) at Q
    q_star: Array
    omega_applied_B_rad_s: Array  # saturated rate command held over the next interval
    T_dot_N_s: float
    rho_dot: float
    a_dot: float


@dataclass(frozen=True)
class LawOutput:
    setpoint: RateThrustSetpoint
    state: LawState
    terms: LawTerms
    saturated: bool
    W_hat: Array  # W1 + a^ W2
    F_hat: Array  # F1 + a^ F2


class LawError(ValueError):
    """The step cannot produce a valid command (the reason is named)."""


def _T(R: Array) -> Array:
    return np.swapaxes(R, -1, -2)


def _scalar(x: Array) -> Array | float:
    return float(x) if np.ndim(x) == 0 else x


def _frozen(sat: Array | bool, rate: Array | float) -> Array | float:
    """The adaptation rate, frozen (zero) while a command saturates."""
    if np.ndim(sat) == 0:
        return 0.0 if sat else float(rate)
    return np.where(sat, 0.0, rate)


def _saturate(om1: Array, om2: Array, T_dot: Array, T: Array,
              lim: Limits) -> tuple[Array, Array, Array, Array]:
    """Limit the rate pair (scaled together), |dT/dt| and T at its bounds; returns the
    limited commands and the saturation flag. Plain floats for one vehicle (fast)."""
    if np.ndim(T) == 0:
        o1, o2, td, t = float(om1), float(om2), float(T_dot), float(T)
        n = math.hypot(o1, o2)
        sat = n > lim.rate_max_rad_s
        if sat:
            o1, o2 = o1 * lim.rate_max_rad_s / n, o2 * lim.rate_max_rad_s / n
        if abs(td) > lim.thrust_rate_max_N_s:
            td, sat = math.copysign(lim.thrust_rate_max_N_s, td), True
        if (t >= lim.thrust_max_N and td > 0.0) or (t <= lim.thrust_min_N and td < 0.0):
            td, sat = 0.0, True
        return o1, o2, td, sat  # type: ignore[return-value]
    rate_norm = np.hypot(om1, om2)
    sat_rate = rate_norm > lim.rate_max_rad_s
    scale = np.where(sat_rate, lim.rate_max_rad_s / np.maximum(rate_norm, 1e-300), 1.0)
    sat_trate = np.abs(T_dot) > lim.thrust_rate_max_N_s
    T_dot = np.clip(T_dot, -lim.thrust_rate_max_N_s, lim.thrust_rate_max_N_s)
    at_bound = ((lim.thrust_max_N <= T) & (T_dot > 0.0)) | ((lim.thrust_min_N >= T)
                                                           & (T_dot < 0.0))
    return (om1 * scale, om2 * scale, np.where(at_bound, 0.0, T_dot),
            sat_rate | sat_trate | at_bound)


def _clip(x: Array | float, lo: float, hi: float) -> Array | float:
    if np.ndim(x) == 0:
        return min(max(float(x), lo), hi)
    return np.clip(x, lo, hi)


def init_state(
    inp: LawInput, params: LawParams, T0_N: float, rho_hat0: float, a_hat0: float,
    v_B_m_s: Array | None = None,
) -> LawState:
    """Controller state at engage: small observer errors (paper section 4), thrust ``T0``
    (the measured hover thrust), and the initial adaptive estimates. Batched inputs
    (leading dimensions on the features and attitude) give a batched state."""
    R = inp.R_WB
    batch = R.shape[:-2]
    f_B = -T0_N * E3 + params.mass_kg * params.gravity_m_s2 * (_T(R) @ E3)
    mV = None if v_B_m_s is None else params.mass_kg * np.asarray(v_B_m_s, dtype=float)
    filt = initial_filter_state(inp.features.q, f_B, mV)
    full = (lambda v: _scalar(np.full(batch, v, dtype=float)))  # noqa: E731
    return LawState(
        t_s=inp.t_s, R_WB=R.copy(), filt=filt, rho_hat=full(rho_hat0), a_hat=full(a_hat0),
        T_N=full(T0_N), q=inp.features.q, Q=inp.features.Q,
        A=gain_matrices(params.coeffs, inp.features.Q), q_star=_T(R) @ params.b_star_W,
        omega_applied_B_rad_s=np.zeros(batch + (3,)), T_dot_N_s=full(0.0), rho_dot=full(0.0),
        a_dot=full(0.0),
    )


def _propagate(s: LawState, dt: float, p: LawParams) -> tuple[FilterState, Array, Array, Array]:
    """Advance the controller states over ``dt`` in the previous body frame."""
    A = s.A
    # the input really applied over the interval (eq. 5): held rates, thrust ramping at
    # the held dT/dt, taken at the interval's midpoint (exact for u3, O(dt^2) for u1, u2)
    u = u_from_rates_thrust(s.omega_applied_B_rad_s, s.T_N + 0.5 * dt * s.T_dot_N_s,
                            s.T_dot_N_s)
    u = held_body_input(u, s.omega_applied_B_rad_s, dt)
    filt = propagate_filter(s.filt, s.q, s.Q, A, u, dt)
    # rho^: Heun (trapezoid) with delta1 held, eps1 at both ends (eq. 29)
    delta1 = s.q - s.q_star
    eps1_end = filt.W1 - p.control.k1 * (filt.q1 - s.q_star)
    rho_dot_end = -p.control.kappa_rho * np.einsum("...i,...i->...", delta1,
                                                   mv(s.Q, eps1_end))
    rho_dot_end = np.where(np.asarray(s.rho_dot) != 0.0, rho_dot_end, 0.0)  # frozen stays
    if np.ndim(rho_dot_end) == 0:
        rho_dot_end = float(rho_dot_end)
    rho = s.rho_hat + 0.5 * dt * (s.rho_dot + rho_dot_end)
    a = s.a_hat + dt * s.a_dot  # eq. (39), slow: explicit Euler
    pr = p.projection
    rho = _clip(rho, pr.rho_min, pr.rho_max)
    a = _clip(a, pr.a_min, pr.a_max)
    T = _clip(s.T_N + dt * s.T_dot_N_s, p.limits.thrust_min_N, p.limits.thrust_max_N)
    return filt, rho, a, T


def prediction_horizon_s(age_s: float, p: LawParams) -> float:
    """How far a measurement of age ``age_s`` is predicted: its age, clipped to
    ``[0, max_prediction_s]`` (0 turns the prediction off)."""
    return min(max(float(age_s), 0.0), p.max_prediction_s) if math.isfinite(age_s) else 0.0


def predicted_q(f: Features, filt: FilterState, a_hat: Array | float, tau_s: float
                ) -> Array:
    """The measurement ``q`` of a frame captured ``tau_s`` ago, predicted to now
    (docs/derivation.md section 9). The bearings are already in the current body frame
    (derotated by the attitude at capture), so only the translation remains: with
    ``dq/dt = -sk(Omega) q - Q W`` and ``dW/dt = -sk(Omega) W + F`` (section 2),
    ``q(t) = q(t - tau) - Q (tau W(t) - tau^2/2 F(t)) + O(tau^3)``, with the observer's
    estimates ``W^ = W1 + a^ W2``, ``F^ = F1 + a^ F2`` (eq. 8, at ``t``). ``tau_s = 0``
    gives ``f.q`` itself (the paper's step, bit for bit)."""
    if tau_s <= 0.0:
        return f.q
    c = 0.5 * tau_s * tau_s
    if np.ndim(a_hat) == 0:  # one vehicle: the rows W1, W2, F1, F2 weighted at once
        a = float(a_hat)
        return f.q - f.Q @ (np.array([tau_s, tau_s * a, -c, -c * a]) @ filt.x[2:6])
    a_v = np.asarray(a_hat, dtype=float)[..., None]
    d = tau_s * (filt.W1 + a_v * filt.W2) - c * (filt.F1 + a_v * filt.F2)
    return f.q - mv(f.Q, d)


def step(s: LawState, inp: LawInput, p: LawParams, check: bool = True) -> LawOutput:
    """Advance the state to ``inp.t_s`` and compute the setpoint there.

    Raises :class:`LawError` on a time step that is negative, non-finite or longer than
    ``max_dt_s``, on non-finite inputs, and (with ``check``) on a non-finite result: the
    caller must then command the safe output (:func:`safe_setpoint`) and hand over to
    the autopilot. Batch users pass ``check=False`` and screen non-finite entries.
    """
    dt = inp.t_s - s.t_s
    if not np.isfinite(dt) or dt < 0.0:
        raise LawError(f"time went backwards or is not finite (dt = {dt})")
    if dt > p.max_dt_s:
        raise LawError(f"gap of {dt:.3f} s since the last step exceeds {p.max_dt_s} s")
    R = inp.R_WB
    if check and not np.all(np.isfinite(R)):
        raise LawError("attitude contains NaN or inf")
    f = inp.features
    if check:
        if not (np.all(np.isfinite(f.q)) and np.all(np.isfinite(f.Q))):
            raise LawError("features contain NaN or inf")
        if not np.all(np.asarray(f.lambda_min_Q) > 0.0):
            raise LawError(f"Q is not positive definite (lambda_min = {f.lambda_min_Q:.3g})")
        if not np.all(np.isfinite(inp.omega_B_rad_s)):
            raise LawError("gyro rates contain NaN or inf")
        if not math.isfinite(inp.age_s):
            raise LawError(f"frame age is not finite ({inp.age_s})")
    if dt > 0.0:
        filt, rho, a, T = _propagate(s, dt, p)
        filt = filt.rotated(_T(R) @ s.R_WB)
    else:
        filt, rho, a, T = s.filt, s.rho_hat, s.a_hat, s.T_N

    # a delayed frame's measurement, predicted to t (docs/derivation.md section 9): the
    # observer's innovation and the law both use it, and the filter holds it next
    q = predicted_q(f, filt, a, prediction_horizon_s(inp.age_s, p))
    q_star = _T(R) @ p.b_star_W
    Q_inv = np.linalg.inv(f.Q) if p.coeffs.uses_Q_inverse else None
    A = gain_matrices(p.coeffs, f.Q, Q_inv)
    terms = law_terms(f, filt, q_star, rho, a, A, p.coeffs, p.control, Q_inv, q=q)

    # input mapping (eq. 5) and saturation (the rate pair is scaled together)
    om1, om2, T_dot, sat = _saturate(*rates_thrust_from_u(terms.u, T), T, p.limits)
    lim = p.limits
    if p.yaw_sp_rad is not None and np.ndim(T) == 0:
        err = (p.yaw_sp_rad - math.atan2(R[1, 0], R[0, 0]) + math.pi) % (2.0 * math.pi) - math.pi
        om3 = min(max(p.yaw_gain_1_s * err, -lim.yaw_rate_max_rad_s), lim.yaw_rate_max_rad_s)
    elif p.yaw_sp_rad is not None:
        yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
        err = (p.yaw_sp_rad - yaw + np.pi) % (2.0 * np.pi) - np.pi
        om3 = np.clip(p.yaw_gain_1_s * err, -lim.yaw_rate_max_rad_s, lim.yaw_rate_max_rad_s)
    else:
        om3 = np.zeros_like(om1)
    if np.ndim(T) == 0:
        omega_sp = np.array([om1, om2, om3])
    else:
        omega_sp = np.stack(np.broadcast_arrays(om1, om2, om3), axis=-1)
    if check and not (np.all(np.isfinite(omega_sp)) and np.all(np.isfinite(T))
                      and np.all(np.isfinite(terms.u))):
        raise LawError("the law produced a non-finite command")

    new_state = LawState(
        t_s=inp.t_s, R_WB=R, filt=filt, rho_hat=_scalar(rho), a_hat=_scalar(a),
        T_N=_scalar(T), q=q, Q=f.Q, A=A, q_star=q_star, omega_applied_B_rad_s=omega_sp,
        T_dot_N_s=_scalar(T_dot), rho_dot=_frozen(sat, terms.rho_dot),
        a_dot=_frozen(sat, terms.a_dot),
    )
    # The autopilot holds the thrust until the next setpoint while the law's T ramps at
    # dT/dt: sending the ramp's midpoint over the coming period makes the thrust that
    # acts match the model's on average (the filter integrates the ramp).
    T_send = _clip(T + 0.5 * p.nominal_dt_s * T_dot, lim.thrust_min_N, lim.thrust_max_N)
    a_v = np.asarray(a)[..., None]
    return LawOutput(
        setpoint=RateThrustSetpoint(t_s=inp.t_s, omega_B_rad_s=omega_sp,
                                    thrust_N=_scalar(T_send)),
        state=new_state,
        terms=terms,
        saturated=bool(sat) if np.ndim(sat) == 0 else sat,
        W_hat=filt.W1 + a_v * filt.W2,
        F_hat=filt.F1 + a_v * filt.F2,
    )


def safe_setpoint(t_s: float, hover_thrust_N: float) -> RateThrustSetpoint:
    """The defined safe output: zero body rates, hover thrust."""
    return RateThrustSetpoint(t_s=t_s, omega_B_rad_s=np.zeros(3), thrust_N=hover_thrust_N)


def b_star_from_pose(marks_W_m: Array, eta_W: Array, xi_star_W_m: Array) -> Array:
    """Desired feature vector in the world frame for a desired position ``xi*``:
    ``b* = sum_i (P_i - xi*)/|P_i - xi*| - eta ln L*`` (then ``q* = R^T b*``)."""
    from companion.ibvs.features import compute_features

    d = np.asarray(marks_W_m, dtype=float) - np.asarray(xi_star_W_m, dtype=float)
    p = d / np.linalg.norm(d, axis=1, keepdims=True)
    f = compute_features(p, np.asarray(eta_W, dtype=float))
    return f.q
