"""Rotations, quaternions and frame conventions: the one place for them.

Conventions (the PX4 / ArduPilot / MAVLink ones):

- World frame ``W`` is NED (x north, y east, z down). Body frame ``B`` is FRD
  (x forward, y right, z down).
- ``R_WB`` maps body-frame vectors to world-frame vectors: ``v_W = R_WB @ v_B``. The
  paper's ``R`` is ``R_WB``.
- Quaternions are Hamilton, scalar first ``(w, x, y, z)``, exactly as MAVLink's
  ``ATTITUDE_QUATERNION.q1..q4`` and ``SET_ATTITUDE_TARGET.q``; they rotate body to
  world (``q_WB``). Conversions to and from SciPy's scalar-last order live here too.
- Euler angles are the aerospace ZYX sequence (yaw, then pitch, then roll), as in
  MAVLink ``ATTITUDE``: ``R_WB = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
- Camera frame ``C`` is OpenCV's: x right, y down, z along the optical axis.
  ``R_BC`` maps camera vectors to body vectors.

Everything here is pure numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Vec3 = NDArray[np.float64]
Mat3 = NDArray[np.float64]

E3: Vec3 = np.array([0.0, 0.0, 1.0])


def sk(w: Vec3) -> Mat3:
    """Skew-symmetric matrix: ``sk(w) @ x == np.cross(w, x)`` (``w`` may be (..., 3))."""
    w = np.asarray(w, dtype=float)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -w[..., 2], w[..., 1]
    K[..., 1, 0], K[..., 1, 2] = w[..., 2], -w[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -w[..., 1], w[..., 0]
    return K


def vee(S: Mat3) -> Vec3:
    """Inverse of :func:`sk` (takes the skew part of ``S``; ``S`` may be (..., 3, 3))."""
    return 0.5 * np.stack([S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0],
                           S[..., 1, 0] - S[..., 0, 1]], axis=-1)


def _mat3(rows: list[list[object]]) -> Mat3:
    """A 3x3 matrix from entries of which some are arrays of one shape (..., 3, 3)."""
    shape = np.broadcast_shapes(*(np.shape(e) for r in rows for e in r))
    out = np.empty(shape + (3, 3))
    for i, r in enumerate(rows):
        for j, e in enumerate(r):
            out[..., i, j] = e
    return out


def rot_x(a_rad: float) -> Mat3:
    c, s = np.cos(a_rad), np.sin(a_rad)
    rows = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    return np.array(rows) if np.ndim(c) == 0 else _mat3(rows)


def rot_y(a_rad: float) -> Mat3:
    c, s = np.cos(a_rad), np.sin(a_rad)
    rows = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return np.array(rows) if np.ndim(c) == 0 else _mat3(rows)


def rot_z(a_rad: float) -> Mat3:
    c, s = np.cos(a_rad), np.sin(a_rad)
    rows = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    return np.array(rows) if np.ndim(c) == 0 else _mat3(rows)


def euler_to_R_WB(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Mat3:
    """ZYX Euler angles (MAVLink ATTITUDE) to ``R_WB = Rz(yaw) Ry(pitch) Rx(roll)``
    (angles may be arrays of one shape: then (..., 3, 3))."""
    if np.ndim(roll_rad) == 0 and np.ndim(pitch_rad) == 0 and np.ndim(yaw_rad) == 0:
        # one attitude (each ATTITUDE message): the product written out
        cr, sr = math.cos(roll_rad), math.sin(roll_rad)
        cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                         [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                         [-sp, cp * sr, cp * cr]])
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def R_WB_to_euler(R_WB: Mat3) -> tuple[float, float, float]:
    """``R_WB`` to ZYX Euler ``(roll_rad, pitch_rad, yaw_rad)`` (arrays for (..., 3, 3))."""
    R = np.asarray(R_WB, dtype=float)
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    if R.ndim == 2:
        return float(roll), float(pitch), float(yaw)
    return roll, pitch, yaw  # type: ignore[return-value]


def exp_so3(phi: Vec3) -> Mat3:
    """Rodrigues: rotation matrix ``exp(sk(phi))`` (``phi`` may be (..., 3))."""
    phi = np.asarray(phi, dtype=float)
    if phi.shape == (3,):  # one rotation: the same formula on floats
        x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
        th2 = x * x + y * y + z * z
        th = math.sqrt(th2)
        if th < 1e-4:
            a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
        else:
            a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
        return np.array([[1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
                         [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
                         [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)]])
    th2 = np.einsum("...i,...i->...", phi, phi)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    # series below 1e-4 rad (error < th^4 / 120 < 1e-18)
    A = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    B = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    K = sk(phi)
    return np.eye(3) + A[..., None, None] * K + B[..., None, None] * (K @ K)


def log_so3(R: Mat3) -> Vec3:
    """Inverse of :func:`exp_so3` (rotation vector, angle in [0, pi]); ``R`` may be
    (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    if R.ndim > 2:
        return _log_so3_batch(R)
    c = min(max(0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0), -1.0), 1.0)
    th = math.acos(c)
    if th < 1e-8:
        return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.pi - th < 1e-6:
        # near pi: axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[:, i] / np.sqrt(B[i, i])
        return th * axis / np.linalg.norm(axis)
    return th / (2.0 * math.sin(th)) * np.array(
        [R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]
    )


def _log_so3_batch(R: Mat3) -> Vec3:
    """:func:`log_so3` over leading dimensions (the same formula; entries near pi go
    through the one-matrix form)."""
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    small = th < 1e-8
    f = np.where(small, 0.5, th / (2.0 * np.sin(np.where(small, 1.0, th))))
    out = f[..., None] * (2.0 * vee(R))
    near_pi = np.pi - th < 1e-6
    if np.any(near_pi):
        out[near_pi] = [log_so3(r) for r in R[near_pi]]
    return out


def quat_wxyz_to_R(q_wxyz: NDArray[np.float64]) -> Mat3:
    """Hamilton quaternion ``(w, x, y, z)`` (normalised here) to rotation matrix."""
    q = np.asarray(q_wxyz, dtype=float)
    n = float(np.sqrt(q @ q))
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q!r} has no valid norm")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def R_to_quat_wxyz(R: Mat3) -> NDArray[np.float64]:
    """Rotation matrix to Hamilton quaternion ``(w, x, y, z)`` with ``w >= 0``."""
    tr = float(np.trace(R))
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s,
                      (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s,
                      (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s,
                      (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quat_wxyz_to_xyzw(q_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """MAVLink/Hamilton scalar-first to SciPy scalar-last order."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def quat_xyzw_to_wxyz(q_xyzw: NDArray[np.float64]) -> NDArray[np.float64]:
    """SciPy scalar-last to MAVLink/Hamilton scalar-first order."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def slerp_R(R0: Mat3, R1: Mat3, s: float) -> Mat3:
    """Geodesic interpolation ``R0 -> R1``, ``s`` in [0, 1] (extrapolates outside)."""
    return R0 @ exp_so3(s * log_so3(R0.T @ R1))


def wrap_pi(a_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return float((a_rad + np.pi) % (2.0 * np.pi) - np.pi)


def is_rotation(R: Mat3, tol: float = 1e-6) -> bool:
    """True when ``R`` is finite, orthonormal and right-handed (to ``tol``):
    ``|R^T R - I| <= tol + 1e-5 I`` entrywise (``np.allclose``'s test against ``I``) and
    ``|det R - 1| < tol``; scalar arithmetic (it runs on every camera frame)."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        return False
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    if not all(math.isfinite(x) for x in (a, b, c, d, e, f, g, h, i)):
        return False
    cols = ((a, d, g), (b, e, h), (c, f, i))
    for j in range(3):
        for k in range(j, 3):
            dot = cols[j][0] * cols[k][0] + cols[j][1] * cols[k][1] + cols[j][2] * cols[k][2]
            if abs(dot - (1.0 if j == k else 0.0)) > tol + (1e-5 if j == k else 0.0):
                return False
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return abs(det - 1.0) < tol


# --- camera mounting -------------------------------------------------------------

#: Forward-looking camera (the paper's): optical axis along body x, image right along
#: body y, image down along body z. Columns are the camera axes in the body frame.
R_BC_FORWARD: Mat3 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

#: Downward-looking camera: optical axis along body z (down), image right along body
#: y, image down along body -x (image top points forward).
R_BC_DOWNWARD: Mat3 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def camera_mount_R_BC(mount: str, roll_deg: float = 0.0, pitch_deg: float = 0.0,
                      yaw_deg: float = 0.0) -> Mat3:
    """``R_BC`` for a named mount (``forward`` or ``downward``), optionally followed by
    a small extra body-frame rotation (ZYX Euler, degrees) for a tilted mount."""
    base = {"forward": R_BC_FORWARD, "downward": R_BC_DOWNWARD}.get(mount)
    if base is None:
        raise ValueError(f"camera mount {mount!r} is not 'forward' or 'downward'")
    extra = euler_to_R_WB(np.radians(roll_deg), np.radians(pitch_deg), np.radians(yaw_deg))
    return extra @ base


# --- geodetic <-> local NED (small area) ------------------------------------------------
#: ArduPilot's Location: LATLON_TO_M = 0.011131884502145034 m per 1e-7 deg of latitude
EARTH_RADIUS_ARDUPILOT_M = 0.011131884502145034e7 * 180.0 / np.pi  # 6378100 m
#: PX4's CONSTANTS_RADIUS_OF_EARTH (lib/geo map projection)
EARTH_RADIUS_PX4_M = 6_371_000.0


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float,
                      lon0_deg: float, alt0_m: float, radius_m: float) -> Vec3:
    """Local NED metres of a point relative to the origin ``(lat0, lon0, alt0)``, on the
    sphere of ``radius_m`` that the autopilot itself uses (ArduPilot's ``Location``
    offsets, PX4's map projection; both flat-earth at these distances: within 1 mm of
    each other over 100 m): north = R dlat, east = R cos(mean lat) dlon, down = -dalt.
    Longitude differences are wrapped to [-180, 180) deg."""
    dlat = np.radians(float(lat_deg) - float(lat0_deg))
    dlon = np.radians((float(lon_deg) - float(lon0_deg) + 180.0) % 360.0 - 180.0)
    c = np.cos(np.radians(0.5 * (float(lat_deg) + float(lat0_deg))))
    return np.array([radius_m * dlat, radius_m * c * dlon, float(alt0_m) - float(alt_m)])


def geodetic_from_ned(p_ned_m: Vec3, lat0_deg: float, lon0_deg: float, alt0_m: float,
                      radius_m: float) -> tuple[float, float, float]:
    """Inverse of :func:`ned_from_geodetic`: ``(lat_deg, lon_deg, alt_m)``."""
    n, e, d = (float(x) for x in np.asarray(p_ned_m, dtype=np.float64).reshape(3))
    lat = float(lat0_deg) + float(np.degrees(n / radius_m))
    c = np.cos(np.radians(0.5 * (lat + float(lat0_deg))))
    lon = float(lon0_deg) + float(np.degrees(e / (radius_m * c)))
    return lat, (lon + 180.0) % 360.0 - 180.0, float(alt0_m) - d
