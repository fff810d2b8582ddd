"""``sitl-fly``'s own hold in the control mode (ArduPilot GUIDED_NOGPS): "another
controller" that holds the vehicle with attitude + thrust setpoints from the SITL's truth,
until the daemon takes over (docs/sitl.md, hand-over ``takeover``).

The law is pure (:func:`attitude_hold`); :class:`DaemonLog` reads the daemon's stdout as
it grows (edge: a file). Frames: the world frame is local NED (the bridge only shifts the
SITL's NED origin), body FRD, ZYX Euler angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

G_M_S2 = 9.80665


@dataclass(frozen=True)
class HoldGains:
    """A PD position loop to a tilt, a height integral for the hover throttle's error."""

    kp_1_s2: float = 1.0  # acceleration per metre of position error
    kd_1_s: float = 1.8  # ... per m/s of velocity
    ki_1_s3: float = 0.3  # height integral (the hover throttle estimate's error)
    integral_max_m_s: float = 4.0  # |the integral| (m s): ki * 4 = 1.2 m/s^2, 12 % of g
    accel_max_m_s2: float = 2.0  # horizontal and vertical, each
    tilt_max_rad: float = 0.3
    throttle_min: float = 0.1
    throttle_max: float = 0.8


@dataclass(frozen=True)
class HoldCommand:
    roll_rad: float
    pitch_rad: float
    throttle: float  # 0..1, thrust as throttle (ArduPilot GUID_OPTIONS bit 3)
    integral_m_s: float  # the new height integral state


def attitude_hold(p_W_m: NDArray[np.float64], v_W_m_s: NDArray[np.float64],
                  target_W_m: NDArray[np.float64], yaw_rad: float, hover_throttle: float,
                  integral_m_s: float, dt_s: float,
                  g: HoldGains = HoldGains()) -> HoldCommand:
    """Roll, pitch (at heading ``yaw_rad``) and throttle that hold ``target_W_m``.

    Desired acceleration ``a = kp e - kd v`` (e = target - p; the height error's
    integral added to ``a_z``), each part clipped; the specific force ``f = a - g e3``
    (NED) is the body's -z axis direction, ``b3 = -f/|f|``; in the heading frame
    ``b3 = (cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta))`` gives roll and pitch;
    the throttle scales the hover throttle by ``|f| / g`` (thrust ~ throttle near hover).
    """
    e = np.asarray(target_W_m, dtype=float) - np.asarray(p_W_m, dtype=float)
    integ = float(np.clip(integral_m_s + e[2] * dt_s, -g.integral_max_m_s,
                          g.integral_max_m_s))
    a = g.kp_1_s2 * e - g.kd_1_s * np.asarray(v_W_m_s, dtype=float)
    a[2] += g.ki_1_s3 * integ
    h = float(np.linalg.norm(a[:2]))
    if h > g.accel_max_m_s2:
        a[:2] *= g.accel_max_m_s2 / h
    a[2] = float(np.clip(a[2], -g.accel_max_m_s2, g.accel_max_m_s2))
    f = a - np.array([0.0, 0.0, G_M_S2])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fh = np.array([c * f[0] + s * f[1], -s * f[0] + c * f[1], f[2]])  # Rz(-yaw) f
    nf = float(np.linalg.norm(fh))
    roll = math.asin(float(np.clip(fh[1] / nf, -1.0, 1.0)))
    pitch = math.atan2(-fh[0], -fh[2])
    roll = float(np.clip(roll, -g.tilt_max_rad, g.tilt_max_rad))
    pitch = float(np.clip(pitch, -g.tilt_max_rad, g.tilt_max_rad))
    thr = float(np.clip(hover_throttle * nf / G_M_S2, g.throttle_min, g.throttle_max))
    return HoldCommand(roll, pitch, thr, integ)


class DaemonLog:
    """The daemon's stdout file, read as it grows (only the new bytes each time)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.text = ""
        self._pos = 0

    def poll(self) -> str:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self._pos)
                new = fh.read()
        except OSError:
            return self.text
        self._pos += len(new)
        self.text += new.decode("utf-8", errors="replace")
        return self.text

    def said(self, *what: str) -> bool:
        text = self.poll()
        return any(w in text for w in what)

    def line_with(self, what: str) -> str | None:
        """The first line containing ``what`` (None before it appears)."""
        for ln in self.poll().splitlines():
            if what in ln:
                return ln
        return None


def line_time_s(line: str | None) -> float | None:
    """The autopilot time of a daemon line ``companion: t=12.34 ...``."""
    if not line or "t=" not in line:
        return None
    try:
        return float(line.split("t=", 1)[1].split()[0])
    except (ValueError, IndexError):
        return None
