"""Target detection on grayscale frames -> ordered pixel points (pure functions).

Two targets:

- :func:`detect_dots`: ``N`` bright marks on a dark background. Threshold (automatic:
  halfway between the background median and the 3x3-blurred peak), external contours,
  area / shape filters, blobs touching the image border dropped (their centroid would be
  biased), area-outlier rejection, then a sub-pixel centroid per mark
  (background-subtracted intensity-weighted first moments over the blob grown by two
  pixels, so antialiased edges count), a geometry check, and a stable order.
- :func:`detect_aruco`: one ArUco marker by id (``cv2.aruco.ArucoDetector``, sub-pixel
  corner refinement); corners in OpenCV's order (marker's top-left, top-right,
  bottom-right, bottom-left, clockwise in the image).

Order of dots: clockwise in the image (increasing ``atan2(v - v_c, u - u_c)``, image ``v``
down) around their centroid. The first point is the first one at or clockwise after
``reference_angle_rad`` (default ``-pi``: 9 o'clock, so an upright square comes out
top-left, top-right, bottom-right, bottom-left, with 45 degrees of roll margin either
way), unless a previous detection is given: then the cyclic shift that best matches the
previous (centroid-relative) points is used, so the order follows the target through
rotations of up to ~35 degrees per frame and never flips when a point crosses the
reference direction. A shift that is not clearly best is rejected as ambiguous.

Known limit of the automatic threshold: it follows the brightest thing in view, so a
lamp much brighter than dim marks can push the marks below it (pass ``threshold``).

Every result is a frozen object with either points or a :class:`Rejection` and a
message: "target not seen", never a guess.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


class Rejection(enum.Enum):
    BAD_FRAME = "bad_frame"  # None, empty, wrong dtype or shape
    NOT_FOUND = "not_found"  # nothing bright enough / marker id absent
    WRONG_COUNT = "wrong_count"  # candidates left != n_expected
    DEGENERATE_GEOMETRY = "degenerate_geometry"  # collinear, tiny, merged marks
    AMBIGUOUS = "ambiguous"  # order vs previous frame unclear, duplicate marker id


@dataclass(frozen=True)
class DotParams:
    threshold: float | None = None  # absolute grey level; None: automatic
    min_contrast: float = 30.0  # blurred peak above background needed at all
    min_area_px: int = 5
    max_area_px: int = 40000
    min_axis_ratio: float = 0.2  # minor / major axis of a blob's moment ellipse
    min_fill: float = 0.6  # blob area / area of its moment ellipse (1 for an ellipse)
    max_area_ratio: float = 4.0  # blobs this far (either way) from the median area: outliers
    max_candidates: int = 64  # more blobs than this: bad exposure, not a target
    min_spread_px: float = 3.0  # minor standard deviation of the point set
    min_aspect: float = 0.05  # minor / major standard deviation of the point set
    min_separation_px: float = 3.0
    reference_angle_rad: float = -np.pi  # 9 o'clock: an upright square starts top-left
    max_shift_cost_ratio: float = 0.6  # best / second-best cyclic match cost
    # with a previous detection, first search only its bounding box grown by this
    # fraction of its size and roi_pad_px on each side (the whole frame if that fails);
    # 0: always the whole frame
    roi_grow: float = 0.5
    roi_pad_px: int = 24


@dataclass(frozen=True, eq=False)
class DotDetection:
    """``points_px`` (n, 2) in order, or ``None`` with a ``rejection`` and ``detail``."""

    points_px: F64 | None
    rejection: Rejection | None
    detail: str
    n_candidates: int = 0
    areas_px: NDArray[np.int64] | None = None
    threshold: float = float("nan")
    ordered_by_previous: bool = False
    roi_px: tuple[int, int, int, int] | None = None  # (x0, y0, x1, y1) searched, or None

    @property
    def ok(self) -> bool:
        return self.rejection is None


@dataclass(frozen=True, eq=False)
class ArucoDetection:
    """``corners_px`` (4, 2) in OpenCV order, or ``None`` with a rejection."""

    corners_px: F64 | None
    rejection: Rejection | None
    detail: str
    n_markers_seen: int = 0

    @property
    def ok(self) -> bool:
        return self.rejection is None


def as_gray(frame: object) -> tuple[NDArray[np.uint8] | None, str]:
    """A uint8 2-D view of ``frame`` (BGR is converted), or ``(None, reason)``."""
    if frame is None:
        return None, "frame is None"
    if not isinstance(frame, np.ndarray):
        return None, f"frame is a {type(frame).__name__}, not a numpy array"
    if frame.dtype != np.uint8:
        return None, f"frame dtype is {frame.dtype}, expected uint8"
    if frame.size == 0:
        return None, f"frame is empty (shape {frame.shape})"
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    elif frame.ndim == 3 and frame.shape[2] == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.ndim != 2 or min(frame.shape) < 8:
        return None, f"frame shape {frame.shape} is not an image (h, w) or (h, w, 3)"
    return np.ascontiguousarray(frame), ""


def _median_u8(gray: NDArray[np.uint8]) -> float:
    hist = cv2.calcHist([gray], [0], None, [256], [0, 256]).ravel()
    return float(np.searchsorted(np.cumsum(hist), 0.5 * gray.size))


def _blob(gray: NDArray[np.uint8], binary: NDArray[np.uint8], contour: NDArray[np.int32],
          bg: float, params: DotParams) -> tuple[float, float, int] | None:
    """(u, v, area) of the blob outlined by ``contour`` if it passes the filters: not
    touching the image border, area, moment-ellipse axis ratio and fill."""
    h, w = gray.shape
    x, y, bw, bh = cv2.boundingRect(contour)
    if x == 0 or y == 0 or x + bw == w or y + bh == h:  # a cut mark: biased centroid
        return None
    if bw * bh < params.min_area_px:
        return None
    pad = 2
    x0, y0, x1, y1 = max(x - pad, 0), max(y - pad, 0), min(x + bw + pad, w), min(y + bh + pad, h)
    fg = binary[y0:y1, x0:x1] > 0
    own = np.zeros(fg.shape, np.uint8)
    cv2.drawContours(own, [contour], -1, 1, thickness=-1, offset=(-x0, -y0))
    own &= fg  # keeps holes as holes
    m = cv2.moments(own, binaryImage=True)
    area = int(m["m00"])
    if not params.min_area_px <= area <= params.max_area_px:
        return None
    mu20, mu02, mu11 = m["mu20"] / area, m["mu02"] / area, m["mu11"] / area
    # pixel quantisation adds 1/12 px^2 to each variance of a filled shape
    tr, det = mu20 + mu02 + 1.0 / 6.0, (mu20 + 1 / 12) * (mu02 + 1 / 12) - mu11 * mu11
    disc = math.sqrt(max(tr * tr / 4.0 - det, 0.0))
    lam1, lam2 = tr / 2.0 + disc, max(tr / 2.0 - disc, 1e-12)
    if math.sqrt(lam2 / lam1) < params.min_axis_ratio:
        return None
    if area / (4.0 * math.pi * math.sqrt(max(det, 1e-12))) < params.min_fill:
        return None
    grow = cv2.dilate(own, np.ones((3, 3), np.uint8), iterations=pad)
    grow[fg & (own == 0)] = 0  # a neighbouring blob's pixels are not ours
    wgt = np.clip(gray[y0:y1, x0:x1].astype(np.float64) - bg, 0.0, None) * grow
    s = wgt.sum()
    u = float(wgt.sum(axis=0) @ np.arange(x0, x1)) / s
    v = float(wgt.sum(axis=1) @ np.arange(y0, y1)) / s
    return u, v, area


def _order(points: F64, params: DotParams, previous: F64 | None
           ) -> tuple[F64 | None, str, bool]:
    """Clockwise order around the centroid, start by reference angle or by the previous
    frame. Returns (ordered points or None, detail, ordered_by_previous)."""
    n = points.shape[0]
    c = points.mean(axis=0)
    ang = np.arctan2(points[:, 1] - c[1], points[:, 0] - c[0])
    cyc = points[np.argsort(ang, kind="stable")]
    if n == 1:
        return cyc, "", False
    if previous is not None and previous.shape == points.shape:
        rel, prel = cyc - c, previous - previous.mean(axis=0)
        shifts = (np.arange(n)[:, None] + np.arange(n)[None, :]) % n  # row k: roll by -k
        costs = ((rel[shifts] - prel) ** 2).sum(axis=(1, 2))
        k_best = int(np.argmin(costs))
        second = np.partition(costs, 1)[1]
        if costs[k_best] > params.max_shift_cost_ratio * second:
            return None, (f"order vs previous frame is ambiguous (match costs "
                          f"{np.sort(costs)[:2].round(1).tolist()} px^2)"), True
        return np.roll(cyc, -k_best, axis=0), "", True
    a = np.arctan2(cyc[:, 1] - c[1], cyc[:, 0] - c[0])
    clockwise_from_ref = np.mod(a - params.reference_angle_rad, 2.0 * np.pi)
    return np.roll(cyc, -int(np.argmin(clockwise_from_ref)), axis=0), "", False


def _geometry_problem(points: F64, params: DotParams) -> str:
    n = points.shape[0]
    if n >= 2:
        d2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
        d2[np.diag_indices(n)] = np.inf
        dmin = math.sqrt(float(d2.min()))
        if dmin < params.min_separation_px:
            return f"two marks only {dmin:.2f} px apart"
    if n >= 3:
        r = points - points.mean(axis=0)
        sxx, syy, sxy = float(r[:, 0] @ r[:, 0]) / n, float(r[:, 1] @ r[:, 1]) / n, float(
            r[:, 0] @ r[:, 1]) / n
        half, disc = 0.5 * (sxx + syy), math.hypot(0.5 * (sxx - syy), sxy)
        # the point set's standard deviations along its principal axes (2x2 covariance)
        lam = (math.sqrt(max(half - disc, 0.0)), math.sqrt(max(half + disc, 0.0)))
        if lam[0] < params.min_spread_px or lam[0] < params.min_aspect * lam[1]:
            return (f"marks are collinear or too small (spread {lam[0]:.2f} x {lam[1]:.2f} px,"
                    f" need >= {params.min_spread_px} px and aspect >= {params.min_aspect})")
    return ""


def detect_dots(gray: object, n_expected: int, params: DotParams = DotParams(),
                previous: DotDetection | F64 | None = None) -> DotDetection:
    """Find exactly ``n_expected`` bright marks, sub-pixel, in a stable order. With a
    ``previous`` detection the search starts in a window around it (``roi_grow``,
    ``roi_pad_px``): the same pipeline on the window, a mark cut by its edge refused as
    at the image's edge; on any failure there, the whole frame is searched."""
    if not isinstance(n_expected, int | np.integer) or n_expected < 1:
        raise ValueError(f"n_expected must be a positive integer, got {n_expected!r}")
    prev = previous.points_px if isinstance(previous, DotDetection) else previous
    prev = None if prev is None else np.asarray(prev, dtype=np.float64)
    if prev is not None and (prev.shape != (n_expected, 2) or not np.all(np.isfinite(prev))):
        raise ValueError(f"previous points must be finite ({n_expected}, 2), got {prev.shape}")
    img, why = as_gray(gray)
    if img is None:
        return DotDetection(None, Rejection.BAD_FRAME, why)
    if prev is not None and params.roi_grow > 0.0:
        roi = _window(prev, img.shape, params)
        if roi is not None:
            x0, y0, x1, y1 = roi
            det = _detect_in(img[y0:y1, x0:x1], n_expected, params, prev - (x0, y0))
            if det.ok:
                return replace(det, points_px=det.points_px + (x0, y0), roi_px=roi)
    return _detect_in(img, n_expected, params, prev)


def _window(prev: F64, shape: tuple[int, ...], params: DotParams
            ) -> tuple[int, int, int, int] | None:
    """The search window around the previous points, or None when it is (nearly) the
    whole image."""
    h, w = shape
    lo, hi = prev.min(axis=0), prev.max(axis=0)
    g = params.roi_grow * (hi - lo) + params.roi_pad_px
    x0, y0 = max(int(lo[0] - g[0]), 0), max(int(lo[1] - g[1]), 0)
    x1, y1 = min(int(hi[0] + g[0]) + 1, w), min(int(hi[1] + g[1]) + 1, h)
    if (x1 - x0) * (y1 - y0) > 0.7 * w * h or min(x1 - x0, y1 - y0) < 8:
        return None
    return x0, y0, x1, y1


def _detect_in(img: NDArray[np.uint8], n_expected: int, params: DotParams,
               prev: F64 | None) -> DotDetection:
    """The detection pipeline on one image (the frame or a window of it)."""
    bg = _median_u8(img)
    if params.threshold is None:
        _, peak, _, _ = cv2.minMaxLoc(cv2.blur(img, (3, 3)))
        if peak - bg < params.min_contrast:
            return DotDetection(None, Rejection.NOT_FOUND,
                                f"no bright mark: peak {peak:.0f} is only {peak - bg:.0f} above"
                                f" background {bg:.0f} (min_contrast {params.min_contrast})")
        thr = bg + 0.5 * (peak - bg)
    else:
        thr = float(params.threshold)
    _, binary = cv2.threshold(img, thr, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if len(contours) > params.max_candidates:
        return DotDetection(None, Rejection.BAD_FRAME,
                            f"{len(contours)} bright blobs above threshold {thr:.0f} (more "
                            f"than max_candidates {params.max_candidates}): over-exposed or "
                            "noise", len(contours), threshold=thr)
    cands = [b for c in contours if (b := _blob(img, binary, c, bg, params)) is not None]
    if len(cands) > n_expected:  # drop area outliers (specular spots, lamps)
        med = float(np.median([a for _, _, a in cands]))
        cands = [c for c in cands if 1.0 / params.max_area_ratio <= c[2] / med
                 <= params.max_area_ratio]
    n_c = len(cands)
    if n_c == 0:
        return DotDetection(None, Rejection.NOT_FOUND,
                            f"no mark-shaped blob above threshold {thr:.0f}", 0, threshold=thr)
    area_arr = np.array([a for _, _, a in cands], dtype=np.int64)
    if n_c != n_expected:
        return DotDetection(None, Rejection.WRONG_COUNT,
                            f"found {n_c} marks, expected {n_expected}", n_c, area_arr, thr)
    pts = np.array([(u, v) for u, v, _ in cands], dtype=np.float64)
    problem = _geometry_problem(pts, params)
    if problem:
        return DotDetection(None, Rejection.DEGENERATE_GEOMETRY, problem, n_c, area_arr, thr)
    ordered, why, by_prev = _order(pts, params, prev)
    if ordered is None:
        return DotDetection(None, Rejection.AMBIGUOUS, why, n_c, area_arr, thr, by_prev)
    return DotDetection(ordered, None, "", n_c, area_arr, thr, by_prev)


# --- ArUco -------------------------------------------------------------------------

@cache
def _aruco_detector(dictionary_name: str) -> tuple[cv2.aruco.ArucoDetector, int]:
    if not dictionary_name.startswith("DICT_") or not hasattr(cv2.aruco, dictionary_name):
        raise ValueError(f"unknown ArUco dictionary {dictionary_name!r} (e.g. 'DICT_4X4_50')")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary_name))
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(d, p), int(d.bytesList.shape[0])


def detect_aruco(gray: object, dictionary_name: str, marker_id: int,
                 min_area_px2: float = 64.0) -> ArucoDetection:
    """The four corners of marker ``marker_id`` of ``dictionary_name``."""
    detector, size = _aruco_detector(dictionary_name)
    if not 0 <= int(marker_id) < size:
        raise ValueError(f"marker_id {marker_id} is not in {dictionary_name} (0..{size - 1})")
    img, why = as_gray(gray)
    if img is None:
        return ArucoDetection(None, Rejection.BAD_FRAME, why)
    corners, ids, _ = detector.detectMarkers(img)
    ids_l = [] if ids is None else ids.ravel().tolist()
    hits = [i for i, m in enumerate(ids_l) if m == int(marker_id)]
    if not hits:
        return ArucoDetection(None, Rejection.NOT_FOUND,
                              f"marker {marker_id} not seen (ids seen: {ids_l})", len(ids_l))
    if len(hits) > 1:
        return ArucoDetection(None, Rejection.AMBIGUOUS,
                              f"marker {marker_id} seen {len(hits)} times", len(ids_l))
    q = np.asarray(corners[hits[0]], dtype=np.float64).reshape(4, 2)
    area = 0.5 * abs(float(np.dot(q[:, 0], np.roll(q[:, 1], -1))
                           - np.dot(q[:, 1], np.roll(q[:, 0], -1))))
    if area < min_area_px2 or not cv2.isContourConvex(q.astype(np.float32)):
        return ArucoDetection(None, Rejection.DEGENERATE_GEOMETRY,
                              f"marker quad area {area:.1f} px^2 (min {min_area_px2}) "
                              "or not convex", len(ids_l))
    return ArucoDetection(q, None, "", len(ids_l))
