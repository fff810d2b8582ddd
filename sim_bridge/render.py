"""Synthetic camera: the target seen through a calibrated pinhole + lens model (pure).

Geometry: the body is at ``p_W_m`` with attitude ``R_WB`` (NED / FRD); the camera centre
is at ``p_W_m + R_WB @ p_B_cam_m`` and ``R_WC = R_WB @ R_BC`` (OpenCV camera frame, see
:mod:`companion.frames`). Projection is ``cv2.projectPoints`` with the calibration's
``K`` and distortion, so renders match what :mod:`companion.vision.bearings` inverts.

Targets are opaque and one-sided: a mark or marker seen from behind is not visible.

- :class:`DotTarget`: N bright disks of physical radius on a dark scene. Each disk's
  outline (a circle in 3-D) is projected point by point, so perspective and lens
  distortion shape it correctly, then filled at 4x4 supersampling and box-filtered
  (antialiased, centroid error < 0.02 px on a static frame).
- :class:`ArucoTarget`: OpenCV's own ``cv2.aruco.generateImageMarker`` on a white panel,
  sampled per pixel (2x2 supersampling) by intersecting each pixel's ray (undistorted
  through the lens model, cached per calibration) with the marker plane.

Exposure: the given pose is the mid-exposure pose; :class:`Motion` samples ``n`` poses
``p + v t``, ``R_WB exp(omega t)`` at the midpoints of ``n`` equal slices of
``[-T/2, T/2]`` (a box exposure). A disk is drawn once and smeared along its own image
path through those poses; the marker is the mean of ``n`` renders. Ground truth
``pixels_px`` is always the projection at mid-exposure.
Noise is additive Gaussian from a seeded ``numpy.random.Generator``; the image is
rounded and saturated to uint8.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache, lru_cache
from statistics import NormalDist

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.frames import exp_so3, is_rotation
from companion.vision.calibration import CameraCalibration

F64 = NDArray[np.float64]
_SS_DOTS = 4  # supersampling factor for disks
_SS_ARUCO = 2  # per axis, for the marker


def _unit(v: F64, name: str) -> F64:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{name} must be a non-zero finite 3-vector, got {a.tolist()}")
    return a / n


def square_corners_W(centre_W_m: F64, side_m: float, normal_W: F64, up_W: F64) -> F64:
    """(4, 3) corners of a square facing ``normal_W`` with ``up_W`` as its top: top-left,
    top-right, bottom-right, bottom-left as seen from the front."""
    n = _unit(normal_W, "normal_W")
    up = _unit(up_W, "up_W")
    up = up - (up @ n) * n
    if np.linalg.norm(up) < 1e-6:
        raise ValueError("up_W must not be parallel to normal_W")
    up /= np.linalg.norm(up)
    right = np.cross(up, n)
    c = np.asarray(centre_W_m, dtype=np.float64).reshape(3)
    h = 0.5 * float(side_m)
    return np.array([c + h * (s * right + t * up) for s, t in
                     ((-1, 1), (1, 1), (1, -1), (-1, -1))])


@dataclass(frozen=True, eq=False)
class DotTarget:
    """N bright disks of radius ``radius_m`` lying in the plane of front normal
    ``normal_W`` (unit, pointing towards where the disks can be seen from)."""

    centres_W_m: F64
    radius_m: float
    normal_W: F64

    def __post_init__(self) -> None:
        c = np.array(self.centres_W_m, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0 or not np.all(np.isfinite(c)):
            raise ValueError(f"centres_W_m must be a finite (N, 3) array, got {c.shape}")
        if not (np.isfinite(self.radius_m) and self.radius_m > 0.0):
            raise ValueError(f"radius_m must be > 0, got {self.radius_m}")
        c.setflags(write=False)
        object.__setattr__(self, "centres_W_m", c)
        object.__setattr__(self, "normal_W", _unit(self.normal_W, "normal_W"))

    @staticmethod
    def square(centre_W_m: F64, side_m: float, radius_m: float, normal_W: F64,
               up_W: F64) -> DotTarget:
        """Four disks on the corners of a square (order of :func:`square_corners_W`)."""
        return DotTarget(square_corners_W(centre_W_m, side_m, normal_W, up_W), radius_m,
                         normal_W)


@dataclass(frozen=True, eq=False)
class ArucoTarget:
    """An ArUco marker; ``corners_W_m`` are the outer corners of its black border in
    OpenCV's order (top-left, top-right, bottom-right, bottom-left as printed), and
    must form a parallelogram. A white quiet zone of ``quiet_zone`` x side surrounds it."""

    corners_W_m: F64
    dictionary_name: str = "DICT_4X4_50"
    marker_id: int = 0
    quiet_zone: float = 0.25

    def __post_init__(self) -> None:
        c = np.array(self.corners_W_m, dtype=np.float64)
        if c.shape != (4, 3) or not np.all(np.isfinite(c)):
            raise ValueError(f"corners_W_m must be a finite (4, 3) array, got {c.shape}")
        side = float(np.linalg.norm(c[1] - c[0]))
        if side <= 0.0 or np.linalg.norm(c[0] + c[2] - c[1] - c[3]) > 1e-6 * side:
            raise ValueError("corners_W_m must form a parallelogram (TL, TR, BR, BL)")
        n_ids = aruco_dictionary(self.dictionary_name).bytesList.shape[0]
        if not 0 <= self.marker_id < n_ids:
            raise ValueError(f"marker_id {self.marker_id} not in {self.dictionary_name}")
        if not 0.0 <= self.quiet_zone <= 2.0:
            raise ValueError(f"quiet_zone must be in [0, 2], got {self.quiet_zone}")
        c.setflags(write=False)
        object.__setattr__(self, "corners_W_m", c)

    @property
    def normal_W(self) -> F64:
        c = self.corners_W_m
        n = np.cross(c[3] - c[0], c[1] - c[0])
        return n / np.linalg.norm(n)

    @staticmethod
    def square(centre_W_m: F64, side_m: float, normal_W: F64, up_W: F64,
               dictionary_name: str = "DICT_4X4_50", marker_id: int = 0,
               quiet_zone: float = 0.25) -> ArucoTarget:
        return ArucoTarget(square_corners_W(centre_W_m, side_m, normal_W, up_W),
                           dictionary_name, marker_id, quiet_zone)


@dataclass(frozen=True, eq=False)
class Motion:
    """Camera motion during the exposure (velocity in NED, body rates in FRD)."""

    v_W_m_s: F64 = field(default_factory=lambda: np.zeros(3))
    omega_B_rad_s: F64 = field(default_factory=lambda: np.zeros(3))
    exposure_s: float = 0.0
    n_samples: int | None = None  # None: enough that the image moves <= 0.5 px per step

    def __post_init__(self) -> None:
        for name in ("v_W_m_s", "omega_B_rad_s"):
            a = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"Motion.{name} must be a finite 3-vector, got {a.tolist()}")
            object.__setattr__(self, name, a)
        if not (np.isfinite(self.exposure_s) and self.exposure_s >= 0.0):
            raise ValueError(f"Motion.exposure_s must be >= 0, got {self.exposure_s}")
        if self.n_samples is not None and self.n_samples < 1:
            raise ValueError(f"Motion.n_samples must be >= 1, got {self.n_samples}")


@dataclass(frozen=True)
class Appearance:
    background: float = 20.0  # grey level of the dark scene
    foreground: float = 235.0  # bright marks and the marker's white panel
    ink: float = 20.0  # the marker's black


@dataclass(frozen=True, eq=False)
class MarkProjection:
    """Exact projections (N, 2) of target points; NaN where not ``visible_mask``
    (behind the camera, seen from the back, beyond the lens model, outside the image)."""

    pixels_px: F64
    visible_mask: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """A uint8 grayscale image and the ground truth at mid-exposure: mark centres (dots)
    or the four corners (ArUco). ``visible_mask``: for dots, the whole disk is in view
    (a mark cut by the image border is not measurable); for ArUco, the corner is in view.
    ``pixels_px`` is NaN where the point itself is not in view."""

    image: NDArray[np.uint8]
    pixels_px: F64
    visible_mask: NDArray[np.bool_]

    def bgr(self) -> NDArray[np.uint8]:
        return cv2.cvtColor(self.image, cv2.COLOR_GRAY2BGR)


@cache
def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """``cv2.aruco`` predefined dictionary by name, e.g. ``DICT_4X4_50``."""
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown ArUco dictionary {name!r} (e.g. 'DICT_4X4_50')")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


# --- geometry ----------------------------------------------------------------------

def _check_pose(calib: CameraCalibration, R_BC: F64, p_W_m: F64, R_WB: F64,
                p_B_cam_m: F64 | None) -> tuple[F64, F64]:
    """Camera centre ``c_W`` and ``R_WC``."""
    if not isinstance(calib, CameraCalibration):
        raise TypeError(f"calib must be a CameraCalibration, got {type(calib).__name__}")
    for name, R in (("R_BC", R_BC), ("R_WB", R_WB)):
        if not is_rotation(np.asarray(R, dtype=np.float64)):
            raise ValueError(f"{name} is not a rotation matrix: {np.asarray(R).tolist()}")
    p = np.asarray(p_W_m, dtype=np.float64).reshape(3)
    off = np.zeros(3) if p_B_cam_m is None else np.asarray(p_B_cam_m, np.float64).reshape(3)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(off))):
        raise ValueError("p_W_m / p_B_cam_m must be finite")
    R_WB = np.asarray(R_WB, dtype=np.float64)
    return p + R_WB @ off, R_WB @ np.asarray(R_BC, dtype=np.float64)


def _project(P_C: F64, calib: CameraCalibration) -> tuple[F64, NDArray[np.bool_]]:
    """Camera-frame points (N, 3) -> pixels and a mask of points that project validly
    (in front, within the lens model's monotonic field). Invalid rows are NaN."""
    z = P_C[:, 2]
    ok = z > 1e-3 * np.linalg.norm(P_C, axis=1)
    px = np.full((P_C.shape[0], 2), np.nan)
    if np.any(ok):
        q = P_C[ok] / z[ok, None]
        ok[ok] = np.hypot(q[:, 0], q[:, 1]) < calib.max_valid_radius
        q = P_C[ok] / z[ok, None]
    if np.any(ok):
        out, _ = cv2.projectPoints(q, np.zeros(3), np.zeros(3), calib.K, calib.dist)
        px[ok] = out.reshape(-1, 2)
    return px, ok


def _in_image(px: F64, calib: CameraCalibration) -> NDArray[np.bool_]:
    with np.errstate(invalid="ignore"):
        return ((px[:, 0] >= -0.5) & (px[:, 0] <= calib.width_px - 0.5)
                & (px[:, 1] >= -0.5) & (px[:, 1] <= calib.height_px - 0.5))


def project_points(points_W_m: F64, normal_W: F64 | None, calib: CameraCalibration,
                   R_BC: F64, p_W_m: F64, R_WB: F64,
                   p_B_cam_m: F64 | None = None) -> MarkProjection:
    """Exact pixels of world points; with ``normal_W`` they are one-sided (hidden when the
    camera is behind their plane)."""
    c_W, R_WC = _check_pose(calib, R_BC, p_W_m, R_WB, p_B_cam_m)
    return _truth(points_W_m, normal_W, calib, c_W, R_WC)


def _truth(points_W_m: F64, normal_W: F64 | None, calib: CameraCalibration, c_W: F64,
           R_WC: F64) -> MarkProjection:
    P = np.asarray(points_W_m, dtype=np.float64).reshape(-1, 3)
    px, ok = _project((P - c_W) @ R_WC, calib)
    if normal_W is not None:
        ok &= (c_W - P) @ np.asarray(normal_W, dtype=np.float64) > 0.0
    ok &= _in_image(px, calib)
    px[~ok] = np.nan
    return MarkProjection(px, ok)


def project_marks(target: DotTarget | ArucoTarget, calib: CameraCalibration, R_BC: F64,
                  p_W_m: F64, R_WB: F64, p_B_cam_m: F64 | None = None) -> MarkProjection:
    """Ground truth: mark centres (:class:`DotTarget`) or marker corners (ArUco)."""
    pts = target.centres_W_m if isinstance(target, DotTarget) else target.corners_W_m
    return project_points(pts, target.normal_W, calib, R_BC, p_W_m, R_WB, p_B_cam_m)


def _exposure_poses(calib: CameraCalibration, c_W: F64, R_WC: F64, R_BC: F64,
                    probe_W: F64, motion: Motion | None) -> list[tuple[F64, F64]]:
    if motion is None or motion.exposure_s <= 0.0:
        return [(c_W, R_WC)]
    T, v, w = float(motion.exposure_s), motion.v_W_m_s, motion.omega_B_rad_s
    R_WB = R_WC @ R_BC.T

    def pose(t: float) -> tuple[F64, F64]:
        # camera centre moves with the body; p_B_cam lever arm rotation is neglected
        return c_W + v * t, R_WB @ exp_so3(w * t) @ R_BC

    n = motion.n_samples
    if n is None:
        ends = [_project((probe_W - cw) @ Rw, calib)[0] for cw, Rw in (pose(-T / 2),
                                                                    pose(T / 2))]
        d = np.nan_to_num(np.linalg.norm(ends[1] - ends[0], axis=1), nan=0.0)
        n = int(np.clip(np.ceil(float(d.max(initial=0.0)) / 0.5) + 1, 1, 64))
    ts = ((np.arange(n) + 0.5) / n - 0.5) * T  # midpoints: a box of width T
    return [pose(t) for t in ts]


# --- dots ------------------------------------------------------------------------

def _disk_outline(target: DotTarget, n_vertices: int) -> F64:
    """(N, M, 3) world outline points; radius scaled so the polygon keeps the disk's area."""
    ring = _ring(tuple(target.normal_W.tolist()), float(target.radius_m), n_vertices)
    return target.centres_W_m[:, None, :] + ring[None, :, :]


@lru_cache(maxsize=64)
def _ring(normal: tuple[float, float, float], radius_m: float, m: int) -> F64:
    n = np.array(normal)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    th = np.linspace(0.0, 2.0 * np.pi, m, endpoint=False)
    r = radius_m * np.sqrt(2.0 * np.pi / (m * np.sin(2.0 * np.pi / m)))
    ring = r * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)
    ring.setflags(write=False)
    return ring


def _raster_polygon(acc: NDArray[np.float32], poly_px: F64,
                    kernel: NDArray[np.float32] | None = None) -> None:
    """Add the antialiased coverage of a polygon to ``acc`` in place, optionally smeared
    by ``kernel`` (odd, centred, sum 1)."""
    h, w = acc.shape
    r = 0 if kernel is None else kernel.shape[0] // 2
    x0, y0 = np.floor(poly_px.min(axis=0)).astype(int) - 1 - r
    x1, y1 = np.ceil(poly_px.max(axis=0)).astype(int) + 2 + r
    x0, y0, x1, y1 = max(x0, -r), max(y0, -r), min(x1, w + r), min(y1, h + r)
    if x1 <= x0 or y1 <= y0:
        return
    bw, bh = x1 - x0, y1 - y0
    S = _SS_DOTS if max(bw, bh) <= 128 else (2 if max(bw, bh) <= 512 else 1)
    canvas = np.zeros((bh * S, bw * S), np.uint8)
    shift = 6
    sub = ((poly_px - [x0, y0] + 0.5) * S - 0.5) * (1 << shift)
    cv2.fillPoly(canvas, [np.round(sub).astype(np.int32)], 255,
                 cv2.LINE_8 if S > 1 else cv2.LINE_AA, shift)
    local = canvas if S == 1 else cv2.resize(canvas, (bw, bh), interpolation=cv2.INTER_AREA)
    local = local.astype(np.float32) * np.float32(1.0 / 255.0)
    if kernel is not None:
        local = cv2.filter2D(local, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if cx1 <= cx0 or cy1 <= cy0:
        return
    region = acc[cy0:cy1, cx0:cx1]
    region += local[cy0 - y0: cy1 - y0, cx0 - x0: cx1 - x0]
    np.minimum(region, 1.0, out=region)  # overlapping disks do not add up


def _smear_kernel(offsets_px: F64) -> NDArray[np.float32]:
    """Correlation kernel that averages the image shifted by each offset (n, 2):
    bilinear splats, so the mean shift is exact to sub-pixel."""
    r = int(np.ceil(np.abs(offsets_px).max(initial=0.0))) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float64)
    p = r - offsets_px  # filter2D correlates: a shift by +d needs weight at -d
    i0 = np.floor(p).astype(int)
    f = p - i0
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        wgt = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
        np.add.at(k, (i0[:, 1] + dy, i0[:, 0] + dx), wgt)
    return (k / k.sum()).astype(np.float32)


def _outlines_px(target: DotTarget, calib: CameraCalibration, c_W: F64, R_WC: F64
                 ) -> tuple[F64, NDArray[np.bool_]]:
    """Projected outlines (N, M, 2) and a mask of disks that are fully drawable (every
    vertex in front and within the lens model, seen from the front side)."""
    outline = _disk_outline(target, 48)
    N, M, _ = outline.shape
    front = (c_W - target.centres_W_m) @ target.normal_W > 0.0
    px, ok = _project((outline.reshape(-1, 3) - c_W) @ R_WC, calib)
    return px.reshape(N, M, 2), ok.reshape(N, M).all(axis=1) & front


def _off_border(px: F64, calib: CameraCalibration) -> NDArray[np.bool_]:
    """Outlines that stay off the outermost ring of pixels (a mark touching the border
    pixels cannot be measured, and the detector drops it)."""
    with np.errstate(invalid="ignore"):
        inside = ((px[..., 0] >= 0.5) & (px[..., 0] <= calib.width_px - 1.5)
                  & (px[..., 1] >= 0.5) & (px[..., 1] <= calib.height_px - 1.5))
    return inside.all(axis=-1)


def _render_dot_coverage(target: DotTarget, calib: CameraCalibration, mid: tuple[F64, F64],
                         poses: list[tuple[F64, F64]]) -> NDArray[np.float32]:
    """Disks at the mid-exposure pose; with motion, each disk is smeared along its own
    image path over the exposure (exact for a disk whose image translates, which holds
    to well under a pixel of shape change over a few tens of milliseconds)."""
    acc = np.zeros((calib.height_px, calib.width_px), np.float32)
    px, ok = _outlines_px(target, calib, *mid)
    if len(poses) == 1:
        for i in np.flatnonzero(ok):
            _raster_polygon(acc, px[i])
        return acc
    centre, c_ok = _project((target.centres_W_m - mid[0]) @ mid[1], calib)
    path = []
    for c_W, R_WC in poses:
        q, q_ok = _project((target.centres_W_m - c_W) @ R_WC, calib)
        path.append(q - centre)
        ok &= q_ok & c_ok
    offsets = np.stack(path, axis=1)  # (N, n, 2)
    for i in np.flatnonzero(ok):
        _raster_polygon(acc, px[i], _smear_kernel(offsets[i]))
    return acc


# --- ArUco -----------------------------------------------------------------------

@lru_cache(maxsize=4)
def _ray_grid(calib: CameraCalibration, S: int) -> NDArray[np.float32]:
    """Undistorted normalised (x, y) of every S x S sub-pixel sample, (S h, S w, 2)."""
    v, u = np.mgrid[: calib.height_px * S, : calib.width_px * S].astype(np.float64)
    pts = np.stack([(u + 0.5) / S - 0.5, (v + 0.5) / S - 0.5], axis=-1).reshape(-1, 1, 2)
    if calib.has_distortion:  # ~0.4 s once per calibration
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-6)
        xy = cv2.undistortPoints(pts, calib.K, calib.dist, criteria=crit)
    else:
        K = calib.K
        y = (pts[..., 1] - K[1, 2]) / K[1, 1]
        xy = np.stack([(pts[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0], y], axis=-1)
    grid = xy.reshape(calib.height_px * S, calib.width_px * S, 2).astype(np.float32)
    grid.setflags(write=False)
    return grid


def _rays(calib: CameraCalibration, x0: int, y0: int, x1: int, y1: int
          ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    S = _SS_ARUCO
    g = _ray_grid(calib, S)[y0 * S: y1 * S, x0 * S: x1 * S]
    return g[..., 0], g[..., 1]


def _marker_texture(target: ArucoTarget, side_px: int, look: Appearance
                    ) -> tuple[NDArray[np.uint8], int]:
    cells = aruco_dictionary(target.dictionary_name).markerSize + 2
    side_px = max(cells, int(np.ceil(side_px / cells)) * cells)  # whole texels per cell
    return _texture(target.dictionary_name, target.marker_id, side_px, target.quiet_zone,
                    look.ink, look.foreground)


@lru_cache(maxsize=32)
def _texture(name: str, marker_id: int, side_px: int, quiet_zone: float, ink: float,
             white: float) -> tuple[NDArray[np.uint8], int]:
    m = cv2.aruco.generateImageMarker(aruco_dictionary(name), marker_id, side_px, borderBits=1)
    pad = round(quiet_zone * side_px)
    tex = cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    lut = np.linspace(ink, white, 256).clip(0, 255).round().astype(np.uint8)
    tex = cv2.LUT(tex, lut)
    tex.setflags(write=False)
    return tex, pad


def _render_aruco(target: ArucoTarget, calib: CameraCalibration,
                  poses: list[tuple[F64, F64]], look: Appearance
                  ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Returns (sum of intensities, coverage weight) images, averaged over poses."""
    h, w = calib.height_px, calib.width_px
    val = np.zeros((h, w), np.float32)
    cov = np.zeros((h, w), np.float32)
    c = target.corners_W_m
    q = target.quiet_zone
    s = np.linspace(-q, 1.0 + q, 17)  # panel outline, 17 points a side (edges bend)
    lo, hi = np.full_like(s, -q), np.full_like(s, 1.0 + q)
    ab = np.concatenate([np.stack(e, 1) for e in ((s, lo), (hi, s), (s, hi), (lo, s))])
    panel_W = c[0] + ab[:, :1] * (c[1] - c[0]) + ab[:, 1:] * (c[3] - c[0])
    for c_W, R_WC in poses:
        if (c_W - c[0]) @ target.normal_W <= 0.0:
            continue
        px, ok = _project((panel_W - c_W) @ R_WC, calib)
        if np.all(ok):
            x0, y0 = np.floor(px.min(axis=0)).astype(int) - 1
            x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 2
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            cp, _ = _project((c - c_W) @ R_WC, calib)
            side_img = float(np.max(np.linalg.norm(np.roll(cp, -1, 0) - cp, axis=1)))
        else:
            x0, y0, x1, y1 = 0, 0, w, h
            side_img = float(max(w, h))
        tex, pad = _marker_texture(target, int(min(2048, _SS_ARUCO * side_img)), look)
        side_tex = tex.shape[0] - 2 * pad
        # texture coords (a, b) -> world: P0 + a e_a + b e_b  (pixel-centre convention)
        e_a = (c[1] - c[0]) / side_tex
        e_b = (c[3] - c[0]) / side_tex
        P0 = c[0] - (pad - 0.5) * (e_a + e_b)
        G = R_WC.T @ np.column_stack([e_a, e_b, P0 - c_W])  # (a, b, 1) -> depth (x, y, 1)
        Gi = np.linalg.inv(G).astype(np.float32)
        x, y = _rays(calib, x0, y0, x1, y1)
        hom = [Gi[i, 0] * x + Gi[i, 1] * y + Gi[i, 2] for i in range(3)]
        front = hom[2] > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(front, hom[0] / hom[2], -1e6).astype(np.float32)
            b = np.where(front, hom[1] / hom[2], -1e6).astype(np.float32)
        samp = cv2.remap(tex, a, b, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0).astype(np.float32)
        ones = cv2.remap(np.ones_like(tex, np.float32), a, b, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        size = (x1 - x0, y1 - y0)
        val[y0:y1, x0:x1] += cv2.resize(samp, size, interpolation=cv2.INTER_AREA) / len(poses)
        cov[y0:y1, x0:x1] += cv2.resize(ones, size, interpolation=cv2.INTER_AREA) / len(poses)
    return val, cov


# --- composition -----------------------------------------------------------------

@cache
def _gauss_lut() -> NDArray[np.float32]:
    """256 mid-quantiles of N(0, 1/2), scaled to variance exactly 1/2: the sum of two
    independent lookups is a near-Gaussian of unit variance (tails to 4.1 sigma)."""
    nd = NormalDist()
    q = np.array([nd.inv_cdf((i + 0.5) / 256.0) for i in range(256)])
    return (q / q.std() / np.sqrt(2.0)).astype(np.float32)


def _finish(img: NDArray[np.float32], gain: float, offset: float, noise_sigma: float,
            rng: np.random.Generator | int | None) -> NDArray[np.uint8]:
    """``gain * img + offset`` plus Gaussian noise, rounded and saturated to uint8."""
    if not (np.isfinite(noise_sigma) and noise_sigma >= 0.0):
        raise ValueError(f"noise_sigma must be >= 0, got {noise_sigma}")
    if noise_sigma == 0.0:
        return cv2.addWeighted(img, gain, img, 0.0, offset, dtype=cv2.CV_8U)
    if rng is None:
        raise ValueError("noise_sigma > 0 needs a seeded rng (Generator or int seed)")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    n_words = -(-2 * img.size // 8)  # raw 64-bit draws viewed as bytes: 2 per pixel
    idx = gen.bit_generator.random_raw(n_words).view(np.uint8)[: 2 * img.size]
    idx = idx.reshape(2, *img.shape)
    lut = _gauss_lut() * np.float32(noise_sigma)
    noise = cv2.LUT(idx[0], lut)
    cv2.add(noise, cv2.LUT(idx[1], lut), dst=noise)  # in place: fresh 1 MB temporaries cost
    return cv2.addWeighted(img, gain, noise, 1.0, offset, dtype=cv2.CV_8U)


def render_dots(target: DotTarget, calib: CameraCalibration, R_BC: F64, p_W_m: F64,
                R_WB: F64, *, motion: Motion | None = None, noise_sigma: float = 0.0,
                rng: np.random.Generator | int | None = None,
                appearance: Appearance = Appearance(),
                p_B_cam_m: F64 | None = None) -> RenderedFrame:
    """Render the bright disks of ``target``; ground truth = their centres."""
    c_W, R_WC = _check_pose(calib, R_BC, p_W_m, R_WB, p_B_cam_m)
    poses = _exposure_poses(calib, c_W, R_WC, np.asarray(R_BC, np.float64),
                            target.centres_W_m, motion)
    cov = _render_dot_coverage(target, calib, (c_W, R_WC), poses)
    image = _finish(cov, appearance.foreground - appearance.background,
                    appearance.background, noise_sigma, rng)
    truth = _truth(target.centres_W_m, target.normal_W, calib, c_W, R_WC)
    px, ok = _outlines_px(target, calib, c_W, R_WC)
    return RenderedFrame(image, truth.pixels_px, truth.visible_mask & ok & _off_border(px, calib))


def render_aruco(target: ArucoTarget, calib: CameraCalibration, R_BC: F64, p_W_m: F64,
                 R_WB: F64, *, motion: Motion | None = None, noise_sigma: float = 0.0,
                 rng: np.random.Generator | int | None = None,
                 appearance: Appearance = Appearance(),
                 p_B_cam_m: F64 | None = None) -> RenderedFrame:
    """Render the marker on its white panel; ground truth = its four corners."""
    c_W, R_WC = _check_pose(calib, R_BC, p_W_m, R_WB, p_B_cam_m)
    poses = _exposure_poses(calib, c_W, R_WC, np.asarray(R_BC, np.float64),
                            target.corners_W_m, motion)
    val, cov = _render_aruco(target, calib, poses, appearance)
    base = cv2.addWeighted(val, 1.0, cov, -appearance.background, appearance.background)
    image = _finish(base, 1.0, 0.0, noise_sigma, rng)
    truth = _truth(target.corners_W_m, target.normal_W, calib, c_W, R_WC)
    return RenderedFrame(image, truth.pixels_px, truth.visible_mask)


def render(target: DotTarget | ArucoTarget, calib: CameraCalibration, R_BC: F64,
           p_W_m: F64, R_WB: F64, **kwargs: object) -> RenderedFrame:
    """:func:`render_dots` or :func:`render_aruco`, by target type."""
    if isinstance(target, DotTarget):
        return render_dots(target, calib, R_BC, p_W_m, R_WB, **kwargs)  # type: ignore[arg-type]
    if isinstance(target, ArucoTarget):
        return render_aruco(target, calib, R_BC, p_W_m, R_WB, **kwargs)  # type: ignore[arg-type]
    raise TypeError(f"unknown target type {type(target).__name__}")
