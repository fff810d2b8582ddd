"""A real SITL's ground truth as the synthetic camera's pose (pure: values in, values out).

Sources (what the firmware sends, measured and read in its code; docs/sitl.md):

- ArduCopter SITL ``SIM_STATE`` (#108, on SET_MESSAGE_INTERVAL): the true attitude
  quaternion, body rates and NED velocity as floats, but the position through
  ``Location``: latitude / longitude in integer 1e-7 deg (``lat_int`` / ``lon_int``;
  about 1.1 cm) and the altitude in integer cm. No timestamp.
- PX4 ``HIL_STATE_QUATERNION`` (#115, on SET_MESSAGE_INTERVAL; SIH's and Gazebo's ground
  truth): quaternion and body rates as floats, lat / lon in 1e-7 deg, altitude in mm,
  velocity in cm/s. ``time_usec`` is left 0 by PX4's stream.

So each sample is stamped with the autopilot clock at its arrival (the caller's
:class:`companion.link.clock.ClockMap`), and the position is a complementary filter
(:func:`filter_step`): the velocity is integrated exactly (trapezoid), and the
integrated position is pulled to the quantised fix with time constant ``tau_s``, so
quantisation steps (1.3 px at 3 m for 1 cm) are averaged out while the vehicle moves.
A still vehicle's fix does not change, so there the estimate settles within half a
quantum of the truth.

The scene: the config's world frame (``configs/realistic.yaml``'s marks and start pose)
is placed in the SITL's local NED frame with the SITL's origin (the vehicle's fix on the
ground before arming) at ``origin_W_m`` of the world; by default below the config's
start position (:func:`default_origin_W_m`), so that take-off goes straight up to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.frames import (
    EARTH_RADIUS_ARDUPILOT_M,
    EARTH_RADIUS_PX4_M,
    exp_so3,
    geodetic_from_ned,
    ned_from_geodetic,
    quat_wxyz_to_R,
    slerp_R,
)

F64 = NDArray[np.float64]
AUTOPILOTS = ("ardupilot", "px4")
#: the ground-truth message per autopilot (requested with SET_MESSAGE_INTERVAL)
TRUTH_MSG_ID = {"ardupilot": 108, "px4": 115}  # SIM_STATE, HIL_STATE_QUATERNION
TRUTH_MSG_NAME = {"ardupilot": "SIM_STATE", "px4": "HIL_STATE_QUATERNION"}
EARTH_RADIUS_M = {"ardupilot": EARTH_RADIUS_ARDUPILOT_M, "px4": EARTH_RADIUS_PX4_M}
#: filter time constant: ArduPilot's velocity is exact (float), PX4's in 1 cm/s steps,
#: whose bias b would leave b * tau of position error
DEFAULT_TAU_S = {"ardupilot": 2.0, "px4": 0.5}


class TruthError(ValueError):
    """A ground-truth message with unusable values (non-finite, impossible)."""


@dataclass(frozen=True, eq=False)
class TruthSample:
    """One ground-truth message, decoded: geodetic position, NED velocity, attitude and
    body rates, stamped in the autopilot clock (seconds since its boot)."""

    t_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    v_ned_m_s: F64
    q_wxyz: F64
    omega_B_rad_s: F64


def _finite(name: str, *vals: float) -> None:
    if not all(math.isfinite(v) for v in vals):
        raise TruthError(f"{name}: non-finite field in {vals}")


def _sample(name: str, t_boot_s: float, lat: float, lon: float, alt: float,
            v: tuple[float, float, float], q: tuple[float, float, float, float],
            w: tuple[float, float, float]) -> TruthSample:
    _finite(name, t_boot_s, lat, lon, alt, *v, *q, *w)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise TruthError(f"{name}: lat/lon {lat}, {lon} out of range")
    qa = np.array(q, dtype=np.float64)
    n = float(np.linalg.norm(qa))
    if not 0.9 < n < 1.1:
        raise TruthError(f"{name}: quaternion norm {n:.3f} is not 1")
    return TruthSample(float(t_boot_s), float(lat), float(lon), float(alt),
                       np.array(v, dtype=np.float64), qa / n, np.array(w, dtype=np.float64))


def _untrunc(q: float) -> float:
    """The unbiased value of a C float -> int conversion (truncation towards zero): the
    true value lies in [q, q + 1) for q > 0, (q - 1, q] for q < 0, (-1, 1) for 0."""
    return q + 0.5 * float(np.sign(q))


#: ArduPilot's ``lat_int = (int32)(lat_e7 * 1e-7 * 1e7)`` lands one short of the
#: Location's integer (towards zero) for about 31 % of values (the double product falls
#: just below it; measured over 2000 values each around CMAC's latitude and longitude)
ARDUPILOT_E7_SHORT = 0.31


def _ardupilot_e7(v_int: int) -> float:
    """The mean Location integer behind a SIM_STATE ``lat_int`` / ``lon_int``."""
    return v_int + ARDUPILOT_E7_SHORT * float(np.sign(v_int))


def sample_from_sim_state(msg: Any, t_boot_s: float,
                          origin_deg: tuple[float, float, float] | None = None) -> TruthSample:
    """ArduPilot ``SIM_STATE``: ``lat_int`` / ``lon_int`` (degE7) when set, else the float
    ``lat`` / ``lon`` fields (which ArduPilot fills with degE7 as well; degrees when
    they are in range). With the SITL's origin, the Location's truncations are undone
    on average: its offsets from the origin (1e-7 deg) and its altitude (cm) are
    truncated towards zero, so half a quantum is added away from zero."""
    lat_i, lon_i = int(getattr(msg, "lat_int", 0)), int(getattr(msg, "lon_int", 0))
    if lat_i or lon_i:
        lat_e7, lon_e7 = _ardupilot_e7(lat_i), _ardupilot_e7(lon_i)
    else:
        lat_e7, lon_e7 = float(msg.lat), float(msg.lon)
        if abs(lat_e7) <= 90.0 and abs(lon_e7) <= 180.0:
            lat_e7, lon_e7 = lat_e7 * 1e7, lon_e7 * 1e7
    alt = float(msg.alt)
    if origin_deg is not None:  # E[offset | truncated offset d] = d + sign(d) / 2
        lat_e7 += 0.5 * float(np.sign(round(lat_e7) - round(origin_deg[0] * 1e7)))
        lon_e7 += 0.5 * float(np.sign(round(lon_e7) - round(origin_deg[1] * 1e7)))
        alt = _untrunc(round(alt * 100.0)) / 100.0
    return _sample("SIM_STATE", t_boot_s, lat_e7 * 1e-7, lon_e7 * 1e-7, alt,
                   (float(msg.vn), float(msg.ve), float(msg.vd)),
                   (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4)),
                   (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro)))


def sample_from_hil_state_quaternion(msg: Any, t_boot_s: float) -> TruthSample:
    """PX4 ``HIL_STATE_QUATERNION``: lat/lon degE7, alt mm, velocity cm/s, each a C
    truncation of the double (half a quantum added back away from zero)."""
    q = tuple(float(x) for x in msg.attitude_quaternion)
    u = _untrunc
    return _sample("HIL_STATE_QUATERNION", t_boot_s, u(msg.lat) * 1e-7, u(msg.lon) * 1e-7,
                   u(msg.alt) * 1e-3, (u(msg.vx) * 1e-2, u(msg.vy) * 1e-2, u(msg.vz) * 1e-2),
                   (q[0], q[1], q[2], q[3]),
                   (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)))


def sample_from_message(msg: Any, t_boot_s: float,
                        origin_deg: tuple[float, float, float] | None = None
                        ) -> TruthSample | None:
    """The sample of a SIM_STATE / HIL_STATE_QUATERNION message, None for other types."""
    kind = msg.get_type()
    if kind == "SIM_STATE":
        return sample_from_sim_state(msg, t_boot_s, origin_deg)
    if kind == "HIL_STATE_QUATERNION":
        return sample_from_hil_state_quaternion(msg, t_boot_s)
    return None


# --- the scene: SITL local NED <-> the config's world frame ------------------------------

@dataclass(frozen=True)
class Scene:
    """The SITL's origin (geodetic) and where it sits in the config's world frame."""

    lat0_deg: float
    lon0_deg: float
    alt0_m: float
    origin_W_m: tuple[float, float, float]
    radius_m: float

    def world_of(self, lat_deg: float, lon_deg: float, alt_m: float) -> F64:
        """World position (the config's frame) of a geodetic point."""
        return np.asarray(self.origin_W_m) + ned_from_geodetic(
            lat_deg, lon_deg, alt_m, self.lat0_deg, self.lon0_deg, self.alt0_m, self.radius_m)

    def geodetic_of(self, p_W_m: F64) -> tuple[float, float, float]:
        return geodetic_from_ned(np.asarray(p_W_m, dtype=np.float64)
                                 - np.asarray(self.origin_W_m), self.lat0_deg,
                                 self.lon0_deg, self.alt0_m, self.radius_m)

    def local_of(self, p_W_m: F64) -> F64:
        """SITL local NED (relative to the origin) of a world point."""
        return np.asarray(p_W_m, dtype=np.float64) - np.asarray(self.origin_W_m)


def default_origin_W_m(start_p_W_m: F64) -> tuple[float, float, float]:
    """The SITL origin below the config's start position, on the world's ground z = 0."""
    s = np.asarray(start_p_W_m, dtype=np.float64).reshape(3)
    return float(s[0]), float(s[1]), 0.0


# --- the pose filter -------------------------------------------------------------------

@dataclass(frozen=True)
class FilterParams:
    tau_s: float = 2.0  # pull of the integrated position to the fix
    max_gap_s: float = 0.5  # longer without a sample: restart on the fix
    reset_m: float = 0.5  # the fix this far from the prediction: restart on it

    def __post_init__(self) -> None:
        if not (self.tau_s > 0.0 and self.max_gap_s > 0.0 and self.reset_m > 0.0):
            raise ValueError(f"FilterParams must be positive, got {self}")


@dataclass(frozen=True, eq=False)
class Pose:
    """The filtered pose in the world frame at ``t_boot_s`` (autopilot clock)."""

    t_boot_s: float
    p_W_m: F64
    v_W_m_s: F64
    R_WB: F64
    omega_B_rad_s: F64
    restarts: int = 0
    # fixes averaged since the (re)start while the filter's memory is still growing
    # (:func:`filter_step`); None: settled, the tau pull alone
    fixes: int | None = None

    def at(self, t_boot_s: float, max_dt_s: float = 0.2) -> Pose:
        """Extrapolated to ``t_boot_s`` (constant velocity and body rates), at most
        ``max_dt_s`` either way."""
        dt = float(np.clip(t_boot_s - self.t_boot_s, -max_dt_s, max_dt_s))
        return replace(self, t_boot_s=self.t_boot_s + dt, p_W_m=self.p_W_m + self.v_W_m_s * dt,
                       R_WB=self.R_WB @ exp_so3(self.omega_B_rad_s * dt))


def interpolate(a: Pose, b: Pose, t_boot_s: float) -> Pose:
    """The pose at ``t_boot_s`` between two consecutive poses (linear position and
    velocity, slerped attitude, ``b``'s body rates); beyond them, extrapolated."""
    if not a.t_boot_s < b.t_boot_s or not a.t_boot_s <= t_boot_s <= b.t_boot_s:
        return (b if t_boot_s >= b.t_boot_s else a).at(t_boot_s)
    s = (t_boot_s - a.t_boot_s) / (b.t_boot_s - a.t_boot_s)
    return Pose(t_boot_s, a.p_W_m + s * (b.p_W_m - a.p_W_m),
                a.v_W_m_s + s * (b.v_W_m_s - a.v_W_m_s), slerp_R(a.R_WB, b.R_WB, s),
                b.omega_B_rad_s, b.restarts)


def filter_step(prev: Pose | None, s: TruthSample, scene: Scene,
                params: FilterParams = FilterParams()) -> Pose:
    """One complementary-filter step: ``p = p_pred + k (fix - p_pred)`` with
    ``p_pred = p + (v_prev + v) dt / 2`` and ``k = dt / (tau + dt)``; restarts on the fix
    after a gap, a backwards stamp or a fix far from the prediction.

    After a (re)start the memory grows: ``k = max(1 / n, dt / (tau + dt))`` for the n-th
    fix, so the estimate is the mean of the velocity-compensated fixes until the memory
    reaches ``tau`` (a start on one quantised fix kept its error, up to 1.1 cm, decaying
    only with ``tau``: 0.7 px at 4.5 m in the first seconds of frames)."""
    fix = scene.world_of(s.lat_deg, s.lon_deg, s.alt_m)
    R = quat_wxyz_to_R(s.q_wxyz)
    if prev is None:
        return Pose(s.t_boot_s, fix, s.v_ned_m_s, R, s.omega_B_rad_s, 0, 1)
    dt = s.t_boot_s - prev.t_boot_s
    if not 0.0 <= dt <= params.max_gap_s:
        return Pose(s.t_boot_s, fix, s.v_ned_m_s, R, s.omega_B_rad_s, prev.restarts + 1, 1)
    pred = prev.p_W_m + 0.5 * (prev.v_W_m_s + s.v_ned_m_s) * dt
    if float(np.linalg.norm(fix - pred)) > params.reset_m:
        return Pose(s.t_boot_s, fix, s.v_ned_m_s, R, s.omega_B_rad_s, prev.restarts + 1, 1)
    k = dt / (params.tau_s + dt)
    n = None if prev.fixes is None else prev.fixes + 1
    if n is not None and 1.0 / n > k:
        k = 1.0 / n  # a running mean: p_n = p_pred + (fix - p_pred) / n
    else:
        n = None  # the memory has reached tau
    return Pose(s.t_boot_s, pred + k * (fix - pred), s.v_ned_m_s, R, s.omega_B_rad_s,
                prev.restarts, n)
