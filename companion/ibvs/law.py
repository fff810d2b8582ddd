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

Pure: the arithmetic is in ``law_kernels`` (compiled with numba when installed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

import companion.ibvs.kernels as kn
import companion.ibvs.law_kernels as lk
from companion.frames import E3
from companion.ibvs.backstepping import ControlGains, LawTerms
from companion.ibvs.features import Features
from companion.ibvs.observer import (
    FilterState,
    GainCoefficients,
    ObserverGains,
    gain_coefficients,
    initial_filter_state,
)
from companion.jit import kernel_array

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
    # the nonlinear damping of (38) takes M3 low-passed with this time constant
    # (docs/derivation.md section 13); 0: this step's M3 (the paper)
    damping_filter_s: float = 0.0
    coeffs: GainCoefficients = field(init=False, repr=False)
    packed: Array = field(init=False, repr=False)  # the kernels' P_* layout

    def __post_init__(self) -> None:
        c = gain_coefficients(self.observer)
        object.__setattr__(self, "coeffs", c)
        object.__setattr__(self, "packed", kn.pack_params(
            self.control, c, self.limits, self.projection, self.yaw_gain_1_s,
            self.yaw_sp_rad, self.max_prediction_s, self.nominal_dt_s, self.b_star_W,
            self.damping_filter_s))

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
    """Controller state between steps (body frame of the previous step), packed in the
    kernels' layout (``companion.ibvs.kernels``, ``S_*``): ``v`` is (NS,) for one
    vehicle, (..., NS) for a batch. The fields are views of it."""

    v: Array

    def _vec(self, i: int, n: int) -> Array:
        return self.v[..., i:i + n]

    def _mat(self, i: int) -> Array:
        return self.v[..., i:i + 9].reshape(self.v.shape[:-1] + (3, 3))

    @property
    def t_s(self) -> float:
        return float(self.v[..., kn.S_T].flat[0])

    @property
    def R_WB(self) -> Array:
        return self._mat(kn.S_R)

    @property
    def filt(self) -> FilterState:
        return FilterState(self.v[..., kn.S_X:kn.S_X + 18].reshape(self.v.shape[:-1] + (6, 3)))

    @property
    def rho_hat(self) -> Array | float:
        return _scalar(self.v[..., kn.S_RHO])

    @property
    def a_hat(self) -> Array | float:
        return _scalar(self.v[..., kn.S_A])

    @property
    def T_N(self) -> Array | float:
        return _scalar(self.v[..., kn.S_TN])

    @property
    def q(self) -> Array:
        """The measurement held over the next interval (zero-order hold)."""
        return self._vec(kn.S_Q, 3)

    @property
    def Q(self) -> Array:
        return self._mat(kn.S_QM)

    @property
    def q_star(self) -> Array:
        return self._vec(kn.S_QSTAR, 3)

    @property
    def M3_damp(self) -> Array:
        """The damping's low-passed ``M3`` (docs/derivation.md section 13), in this
        body frame (zeros before the first step)."""
        return self._mat(kn.S_M3F)

    @property
    def omega_applied_B_rad_s(self) -> Array:
        """The saturated rate command held over the next interval."""
        return self._vec(kn.S_OM, 3)

    @property
    def T_dot_N_s(self) -> Array | float:
        return _scalar(self.v[..., kn.S_TDOT])

    @property
    def rho_dot(self) -> Array | float:
        return _scalar(self.v[..., kn.S_RHODOT])

    @property
    def a_dot(self) -> Array | float:
        return _scalar(self.v[..., kn.S_ADOT])

    def updated(self, **fields: object) -> LawState:
        """The same state with some fields replaced (``dataclasses.replace`` of the
        unpacked fields): ``s.updated(rho_hat=1.2, filt=FilterState(x))``."""
        v = np.array(self.v)
        for name, value in fields.items():
            if name not in _SLOTS:
                raise TypeError(f"LawState has no field {name!r}")
            i, n = _SLOTS[name]
            a = np.asarray(value.x if isinstance(value, FilterState) else value, dtype=float)
            if n == 1:
                v[..., i] = a
            else:  # a vector (..., 3), a matrix (..., 3, 3) or the filter (..., 6, 3)
                v[..., i:i + n] = a.reshape(a.shape[:a.ndim - (1 if n == 3 else 2)] + (n,))
        return LawState(v)


#: the packed slots of LawState's fields: (offset, length)
_SLOTS = {"t_s": (kn.S_T, 1), "R_WB": (kn.S_R, 9), "filt": (kn.S_X, 18), "rho_hat": (kn.S_RHO, 1),
          "a_hat": (kn.S_A, 1), "T_N": (kn.S_TN, 1), "q": (kn.S_Q, 3), "Q": (kn.S_QM, 9),
          "q_star": (kn.S_QSTAR, 3), "omega_applied_B_rad_s": (kn.S_OM, 3),
          "T_dot_N_s": (kn.S_TDOT, 1), "rho_dot": (kn.S_RHODOT, 1), "a_dot": (kn.S_ADOT, 1)}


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


def _scalar(x: Array) -> Array | float:
    return float(x) if np.ndim(x) == 0 else x


def init_state(
    inp: LawInput, params: LawParams, T0_N: float, rho_hat0: float, a_hat0: float,
    v_B_m_s: Array | None = None,
) -> LawState:
    """Controller state at engage: small observer errors (paper section 4), thrust ``T0``
    (the measured hover thrust), and the initial adaptive estimates. Batched inputs
    (leading dimensions on the features and attitude) give a batched state."""
    R = np.asarray(inp.R_WB, dtype=float)
    batch = R.shape[:-2]
    RT = np.swapaxes(R, -1, -2)
    f_B = -T0_N * E3 + params.mass_kg * params.gravity_m_s2 * (RT @ E3)
    mV = None if v_B_m_s is None else params.mass_kg * np.asarray(v_B_m_s, dtype=float)
    filt = initial_filter_state(inp.features.q, f_B, mV)
    v = np.zeros(batch + (kn.NS,))
    v[..., kn.S_T] = inp.t_s
    v[..., kn.S_R:kn.S_R + 9] = R.reshape(batch + (9,))
    v[..., kn.S_X:kn.S_X + 18] = filt.x.reshape(batch + (18,))
    v[..., kn.S_RHO] = rho_hat0
    v[..., kn.S_A] = a_hat0
    v[..., kn.S_TN] = T0_N
    v[..., kn.S_Q:kn.S_Q + 3] = inp.features.q
    v[..., kn.S_QM:kn.S_QM + 9] = np.asarray(inp.features.Q).reshape(batch + (9,))
    v[..., kn.S_QSTAR:kn.S_QSTAR + 3] = RT @ params.b_star_W
    return LawState(v)


def run_step_kernel(state_v: Array, m: Array, prm: Array) -> Array:
    """:func:`companion.ibvs.law_kernels.step_k` on packed arrays (one vehicle, or a
    batch row by row): compiled, or as plain Python on lists (same numbers)."""
    n_marks = (m.shape[-1] - kn.NM0) // 4
    if lk.KERNELS.compiled:
        out = np.empty(m.shape[:-1] + (kn.NO,))
        st, pr = kernel_array(state_v), kernel_array(prm)
        if m.ndim == 1:
            lk.step_k(st, kernel_array(m), pr, n_marks, out)
        else:
            lk.step_batch_k(kernel_array(st.reshape(-1, kn.NS)),
                            kernel_array(m.reshape(-1, m.shape[-1])), pr, n_marks,
                            out.reshape(-1, kn.NO))
        return out
    if m.ndim == 1:
        o = [0.0] * kn.NO
        lk.step_k(state_v.tolist(), m.tolist(), prm.tolist(), n_marks, o)
        return np.array(o)
    rows = [[0.0] * kn.NO for _ in range(int(np.prod(m.shape[:-1])))]
    lk.step_batch_k(state_v.reshape(-1, kn.NS).tolist(), m.reshape(-1, m.shape[-1]).tolist(),
                    prm.tolist(), n_marks, rows)
    return np.array(rows).reshape(m.shape[:-1] + (kn.NO,))


def predicted_q(f: Features, filt: FilterState, a_hat: Array | float, tau_s: float
                ) -> Array:
    """The measurement ``q`` of a frame captured ``tau_s`` ago, predicted to now
    (docs/derivation.md section 9; ``law_kernels.predict_k``). The bearings are already
    in the current body frame (derotated by the attitude at capture), so only the
    translation remains: with ``dq/dt = -sk(Omega) q - Q W`` and ``dW/dt = -sk(Omega) W +
    F`` (section 2), ``q(t) = q(t - tau) - Q (tau W(t) - tau^2/2 F(t)) + O(tau^3)``, with
    the observer's estimates ``W^ = W1 + a^ W2``, ``F^ = F1 + a^ F2`` (eq. 8, at ``t``).
    ``tau_s = 0`` gives ``f.q`` itself (the paper's step, bit for bit)."""
    q, Q, x = np.asarray(f.q, dtype=float), np.asarray(f.Q, dtype=float), filt.x
    batch = q.shape[:-1]
    a_v = np.broadcast_to(np.asarray(a_hat, dtype=float), batch)
    q2, Q2, x2 = q.reshape(-1, 3), Q.reshape(-1, 9), x.reshape(-1, 18)
    out = [lk.predict_k(tuple(q2[i]), tuple(Q2[i]), x2[i], 0, float(a_v.flat[i]),
                        float(tau_s)) for i in range(len(q2))]
    return np.array(out, dtype=float).reshape(batch + (3,))


_STATUS = ((kn.BAD_ATTITUDE, "attitude contains NaN or inf"),
           (kn.BAD_FEATURES, "features contain NaN or inf"))


def step(s: LawState, inp: LawInput, p: LawParams, check: bool = True) -> LawOutput:
    """Advance the state to ``inp.t_s`` and compute the setpoint there
    (``law_kernels.step_k``; this module's docstring).

    Raises :class:`LawError` on a time step that is negative, non-finite or longer than
    ``max_dt_s``, on non-finite inputs, and (with ``check``) on a non-finite result: the
    caller must then command the safe output (:func:`safe_setpoint`) and hand over to
    the autopilot. Batch users pass ``check=False`` and screen non-finite entries.
    """
    dt = inp.t_s - s.t_s
    if not math.isfinite(dt) or dt < 0.0:
        raise LawError(f"time went backwards or is not finite (dt = {dt})")
    if dt > p.max_dt_s:
        raise LawError(f"gap of {dt:.3f} s since the last step exceeds {p.max_dt_s} s")
    f = inp.features
    m = lk.pack_measurement(inp.t_s, inp.age_s, inp.R_WB, f, inp.omega_B_rad_s)
    out = run_step_kernel(s.v, m, p.packed)
    if check:
        single = out.ndim == 1
        status = int(out[kn.O_STATUS]) if single else int(np.max(out[..., kn.O_STATUS]))
        lam = f.lambda_min_Q
        if status or not math.isfinite(inp.age_s) or not (
                lam > 0.0 if single else np.all(np.asarray(lam) > 0.0)):
            _raise_on_status(status, f, inp)
    sat = out[..., kn.O_SAT] > 0.5
    return LawOutput(
        setpoint=RateThrustSetpoint(t_s=inp.t_s, omega_B_rad_s=out[..., kn.O_OMEGA:kn.O_OMEGA + 3],
                                    thrust_N=_scalar(out[..., kn.O_TSEND])),
        state=LawState(out[..., kn.O_STATE:kn.O_STATE + kn.NS]),
        terms=LawTerms(out[..., kn.O_TERMS:kn.O_TERMS + kn.NT]),
        saturated=bool(sat) if np.ndim(sat) == 0 else sat,
        W_hat=out[..., kn.O_WHAT:kn.O_WHAT + 3],
        F_hat=out[..., kn.O_FHAT:kn.O_FHAT + 3],
    )


def _raise_on_status(status: int, f: Features, inp: LawInput) -> None:
    """The step's checks, in order: inputs first, then the result."""
    for bit, msg in _STATUS:
        if status & bit:
            raise LawError(msg)
    if not np.all(np.asarray(f.lambda_min_Q) > 0.0):
        raise LawError(f"Q is not positive definite (lambda_min = {f.lambda_min_Q:.3g})")
    if status & kn.BAD_GYRO:
        raise LawError("gyro rates contain NaN or inf")
    if not math.isfinite(inp.age_s):
        raise LawError(f"frame age is not finite ({inp.age_s})")
    if status & kn.BAD_STIFF:
        raise LawError(f"the observer is too stiff to integrate over this step (more than "
                       f"{kn.MAX_SUBSTEPS} sub-steps)")
    if status & kn.BAD_COMMAND:
        raise LawError("the law produced a non-finite command")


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
