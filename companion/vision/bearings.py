"""Pixels <-> unit bearing vectors in the body frame (pure; OpenCV's lens model).

A bearing is the unit direction from the camera centre to a point, expressed in the FRD
body frame: ``b_B = R_BC @ b_C`` with ``b_C = (x, y, 1) / |(x, y, 1)|`` and ``(x, y)`` the
undistorted normalised image coordinates (OpenCV camera frame: x right, y down, z along
the optical axis; ``R_BC`` from :mod:`companion.frames`).

Pixel convention: OpenCV's, pixel centres at integer ``(u, v)``; an image covers
``[-0.5, width - 0.5] x [-0.5, height - 0.5]``.

Nothing is projected silently: pixels outside the image are refused with an error,
directions behind the camera or outside the lens model's valid field come back flagged
(and NaN) from :func:`bearings_B_to_pixels`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.frames import is_rotation
from companion.vision.calibration import CameraCalibration

#: ``cv2.undistortPoints`` iterates to convergence (its default is a fixed 5 iterations,
#: which leaves tenths of a pixel near the corners of a wide-angle lens).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
#: A pixel whose undistorted ray does not re-project onto it within this many pixels is
#: reported as an inversion failure (the lens model is not invertible there).
REPROJECTION_TOL_PX = 1e-3
#: Minimum ``z_C`` of a unit direction to count as in front of the camera (~89.9 deg).
MIN_COS_FRONT = 1e-3


@dataclass(frozen=True, eq=False)
class PixelProjection:
    """Result of :func:`bearings_B_to_pixels` for ``N`` directions.

    ``pixels_px`` (N, 2) is NaN wherever the direction is behind the camera or outside
    the valid field of the distortion model; ``in_front_mask`` marks ``z_C > 0``;
    ``in_image_mask`` marks directions that project inside the image bounds.
    """

    pixels_px: NDArray[np.float64]
    in_front_mask: NDArray[np.bool_]
    in_image_mask: NDArray[np.bool_]

    @property
    def all_in_image(self) -> bool:
        return bool(np.all(self.in_image_mask))


def _check_R_BC(R_BC: NDArray[np.float64]) -> NDArray[np.float64]:
    R = np.asarray(R_BC, dtype=np.float64)
    if not is_rotation(R):
        raise ValueError(f"R_BC is not a rotation matrix: {R.tolist()}")
    return R


def in_image(pixels_px: NDArray[np.float64], calib: CameraCalibration) -> NDArray[np.bool_]:
    """Mask of pixels inside ``[-0.5, w - 0.5] x [-0.5, h - 0.5]`` (1e-6 px slack for
    rounding; NaN -> False)."""
    p = np.asarray(pixels_px, dtype=np.float64).reshape(-1, 2)
    e = 0.5 + 1e-6
    with np.errstate(invalid="ignore"):
        return ((p[:, 0] >= -e) & (p[:, 0] <= calib.width_px - 1 + e)
                & (p[:, 1] >= -e) & (p[:, 1] <= calib.height_px - 1 + e))


def undistort_normalized(pixels_px: NDArray[np.float64],
                         calib: CameraCalibration) -> NDArray[np.float64]:
    """Distorted pixels (N, 2) -> undistorted normalised coordinates ``(x, y)`` (N, 2).

    No bounds check (callers check); raises if the model does not invert at a pixel.
    """
    p = np.ascontiguousarray(pixels_px, dtype=np.float64).reshape(-1, 1, 2)
    if p.shape[0] == 0:
        return np.zeros((0, 2))
    if not calib.has_distortion:
        K = calib.K
        y = (p[:, 0, 1] - K[1, 2]) / K[1, 1]
        x = (p[:, 0, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=1)
    xy = cv2.undistortPoints(p, calib.K, calib.dist, criteria=UNDISTORT_CRITERIA)
    xy = xy.reshape(-1, 2).astype(np.float64)
    obj = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    back, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), calib.K, calib.dist)
    err = np.linalg.norm(back.reshape(-1, 2) - p.reshape(-1, 2), axis=1)
    bad = ~(err <= REPROJECTION_TOL_PX)
    if np.any(bad):
        idx = np.flatnonzero(bad)
        raise ValueError(
            f"lens model does not invert at pixels {idx.tolist()} "
            f"(re-projection error up to {float(np.nanmax(err)):.3g} px): the distortion "
            "coefficients are not valid that far from the centre")
    return xy


def pixels_to_bearings_B(pixels_px: NDArray[np.float64], calib: CameraCalibration,
                         R_BC: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels (N, 2) of the distorted image -> unit bearings (N, 3) in the body frame.

    Raises ``ValueError`` for a wrong shape, non-finite pixels, pixels outside the image
    or a non-rotation ``R_BC``.
    """
    p = np.asarray(pixels_px, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"pixels_px must have shape (N, 2), got {p.shape}")
    R = _check_R_BC(R_BC)
    if not np.all(np.isfinite(p)):
        rows = np.flatnonzero(~np.isfinite(p).all(axis=1)).tolist()
        raise ValueError(f"pixels_px has non-finite rows {rows}")
    inside = in_image(p, calib)
    if not np.all(inside):
        idx = np.flatnonzero(~inside)
        raise ValueError(
            f"pixels {idx.tolist()} ({p[idx].tolist()}) lie outside the "
            f"{calib.width_px}x{calib.height_px} image")
    xy = undistort_normalized(p, calib)
    b_C = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    b_C /= np.linalg.norm(b_C, axis=1, keepdims=True)
    return b_C @ R.T


def project_camera_points(p_C: NDArray[np.float64],
                          calib: CameraCalibration) -> PixelProjection:
    """Directions or points in the camera frame (N, 3) -> pixels, with masks."""
    P = np.asarray(p_C, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"expected shape (N, 3), got {P.shape}")
    n = P.shape[0]
    norm = np.linalg.norm(P, axis=1)
    finite = np.all(np.isfinite(P), axis=1) & (norm > 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        front = finite & (P[:, 2] > MIN_COS_FRONT * norm)
        r_u = np.where(front, np.hypot(P[:, 0], P[:, 1]) / np.where(front, P[:, 2], 1.0),
                       np.inf)
    ok = front & (r_u < calib.max_valid_radius)
    px = np.full((n, 2), np.nan)
    if np.any(ok):
        q = P[ok] / P[ok, 2:3]
        out, _ = cv2.projectPoints(np.ascontiguousarray(q), np.zeros(3), np.zeros(3),
                                   calib.K, calib.dist)
        px[ok] = out.reshape(-1, 2)
    return PixelProjection(px, front, ok & in_image(px, calib))


def bearings_B_to_pixels(bearings_B: NDArray[np.float64], calib: CameraCalibration,
                         R_BC: NDArray[np.float64]) -> PixelProjection:
    """Body-frame directions (N, 3), unit or not, -> distorted pixels with masks.

    Directions behind the camera, or so far off-axis that the distortion polynomial is
    no longer monotonic, get NaN pixels and ``in_image_mask = False``.
    """
    b = np.asarray(bearings_B, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 3:
        raise ValueError(f"bearings_B must have shape (N, 3), got {b.shape}")
    R = _check_R_BC(R_BC)
    return project_camera_points(b @ R, calib)
