"""Attitude history and attitude-tracking feedback (pure, no clocks).

- :func:`attitude_problem`: why an ATTITUDE's values are unusable (non-finite, angles
  outside their MAVLink ranges, body rates beyond any gyro's full scale).
- :class:`AttitudeHistory`: a ring buffer of ``(t_s, R_WB)`` in the autopilot clock;
  :meth:`AttitudeHistory.at` interpolates by slerp at a frame's capture time (clamped
  extrapolation of at most ``max_extrapolation_s`` past the newest sample).
- :class:`AttitudeTracker`: the autopilot holds each rate setpoint until the next
  arrives, so delivery jitter makes the attitude drift from the integral of the
  commanded rates that the law's model assumes, and its rate loop flies a slowly
  wandering few 0.01 rad/s off the rates sent (PX4 SIH: docs/sitl.md). The tracker
  integrates the law's rate commands from the engage attitude and feeds back the
  roll/pitch part of the body-frame error ``e = log(R_est^T R_int)``, proportional and
  integral (docs/derivation.md section 12)::

      corr = k e + i,    i' = k_i e  (|i| <= max_integral_rad_s)

  The integral takes over the rate loop's steady error, which the proportional term
  alone leaves as a tilt ``d / k`` that pushes the vehicle with ``g sin(d / k)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from companion.frames import exp_so3, log_so3, rot_z, slerp_R

Array = NDArray[np.float64]

ANGLE_SLACK_RAD = 1e-3  # float32 rounding of +-pi, +-pi/2
MAX_BODY_RATE_RAD_S = 50.0  # beyond a 2000 deg/s gyro's full scale (34.9 rad/s)


def attitude_problem(roll: float, pitch: float, yaw: float, rollspeed: float,
                     pitchspeed: float, yawspeed: float) -> str:
    """"" if an ATTITUDE's fields are usable, else why not: "non-finite" or "out of range"
    (roll and yaw in [-pi, pi], pitch in [-pi/2, pi/2], rates within 50 rad/s)."""
    vals = (roll, pitch, yaw, rollspeed, pitchspeed, yawspeed)
    if not all(math.isfinite(v) for v in vals):
        return "non-finite"
    if abs(roll) > math.pi + ANGLE_SLACK_RAD or abs(yaw) > math.pi + ANGLE_SLACK_RAD or \
            abs(pitch) > 0.5 * math.pi + ANGLE_SLACK_RAD or \
            max(abs(rollspeed), abs(pitchspeed), abs(yawspeed)) > MAX_BODY_RATE_RAD_S:
        return "out of range"
    return ""


class AttitudeHistory:
    def __init__(self, horizon_s: float = 2.0, max_extrapolation_s: float = 0.05) -> None:
        if not horizon_s > 0.0:
            raise ValueError("horizon_s must be > 0")
        self.horizon_s = horizon_s
        self.max_extrapolation_s = max_extrapolation_s
        self._t: deque[float] = deque()
        self._R: deque[Array] = deque()

    def __len__(self) -> int:
        return len(self._t)

    @property
    def newest_t_s(self) -> float | None:
        return self._t[-1] if self._t else None

    def newest(self) -> Array:
        if not self._R:
            raise ValueError("no attitude received yet")
        return self._R[-1]

    def add(self, t_s: float, R_WB: Array) -> None:
        if self._t and t_s <= self._t[-1]:
            if t_s < self._t[-1] - 1.0:  # autopilot clock restarted
                self._t.clear()
                self._R.clear()
            else:
                return  # duplicate / out of order
        self._t.append(t_s)
        self._R.append(np.asarray(R_WB, dtype=float))
        while self._t and self._t[0] < t_s - self.horizon_s:
            self._t.popleft()
            self._R.popleft()

    def at(self, t_s: float) -> Array:
        """R_WB at ``t_s``: slerp between the neighbouring samples; ``ValueError`` if
        ``t_s`` is older than the history or too far past its newest sample."""
        if not self._t:
            raise ValueError("no attitude received yet")
        ts = self._t
        if t_s >= ts[-1]:
            if t_s - ts[-1] > self.max_extrapolation_s:
                raise ValueError(f"frame time {t_s:.3f} s is {t_s - ts[-1]:.3f} s past the "
                                 "newest attitude")
            return self._R[-1]
        if t_s < ts[0]:
            raise ValueError(f"frame time {t_s:.3f} s is older than the attitude history "
                             f"({ts[0]:.3f} s)")
        t_arr = np.fromiter(ts, dtype=float, count=len(ts))
        k = int(np.searchsorted(t_arr, t_s, side="right"))  # t_arr[k-1] <= t_s < t_arr[k]
        t0, t1 = t_arr[k - 1], t_arr[k]
        return slerp_R(self._R[k - 1], self._R[k], (t_s - t0) / (t1 - t0))


@dataclass(frozen=True)
class AttitudeTracker:
    R_int: Array
    t_s: float
    k_1_s: float = 2.0
    ki_1_s2: float = 0.0
    max_correction_rad_s: float = 0.3
    max_integral_rad_s: float = 0.05
    # at t_s: the roll/pitch error e (yaw 0) and the integral term i, body frame
    e_B_rad: Array = field(default_factory=lambda: np.zeros(3))
    i_B_rad_s: Array = field(default_factory=lambda: np.zeros(3))

    @staticmethod
    def start(R_WB: Array, t_s: float, k_1_s: float = 2.0, ki_1_s2: float = 0.0
              ) -> AttitudeTracker:
        R = np.asarray(R_WB, dtype=float).copy()
        z = np.zeros(R.shape[:-2] + (3,))
        return AttitudeTracker(R, t_s, k_1_s, ki_1_s2, e_B_rad=z, i_B_rad_s=z)

    def correction(self) -> Array:
        """Body-rate correction (rad/s) at ``t_s`` driving the roll/pitch of the estimate
        to the integral; yaw is left to the law's yaw loop. A batch of trackers (``R_int``
        (..., 3, 3)) gives (..., 3)."""
        c = self.k_1_s * self.e_B_rad + self.i_B_rad_s
        return _clip_norm(c, self.max_correction_rad_s)

    def advance(self, t_s: float, omega_law_B_rad_s: Array, R_est: Array) -> AttitudeTracker:
        """Integrate the law's held command over ``[self.t_s, t_s]`` (the integral's yaw
        re-aligned to the estimate: only roll/pitch are tracked), then the error against
        ``R_est`` and the integral term over the same interval (rectangle rule on the
        new error)."""
        dt = max(0.0, t_s - self.t_s)
        R = self.R_int @ exp_so3(np.asarray(omega_law_B_rad_s, dtype=float) * dt)
        yaw_int = np.arctan2(R[..., 1, 0], R[..., 0, 0])
        yaw_est = np.arctan2(R_est[..., 1, 0], R_est[..., 0, 0])
        R = rot_z(yaw_est - yaw_int) @ R
        e = log_so3(np.swapaxes(np.asarray(R_est), -1, -2) @ R) * _ROLL_PITCH
        i = _clip_norm(self.i_B_rad_s + self.ki_1_s2 * dt * e, self.max_integral_rad_s)
        return replace(self, R_int=R, t_s=t_s, e_B_rad=e, i_B_rad_s=i)


_ROLL_PITCH = np.array([1.0, 1.0, 0.0])


def _clip_norm(v: Array, max_norm: float) -> Array:
    """``v`` (..., 3) scaled down where its norm exceeds ``max_norm``."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, max_norm / np.maximum(n, 1e-300))
