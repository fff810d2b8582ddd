"""Camera intrinsics and lens distortion: a validated, frozen :class:`CameraCalibration`.

Pixel convention (OpenCV's): pixel ``(row i, col j)`` has its centre at ``u = j, v = i``;
the image covers ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``. ``K`` is the usual
``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` and ``dist`` is in OpenCV order
``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]])``.

Two file formats are read:

- OpenCV ``cv2.FileStorage`` YAML/XML, as OpenCV's ``calibration`` sample writes it:
  ``image_width``, ``image_height``, ``camera_matrix`` (3x3), ``distortion_coefficients``.
- ROS ``camera_info`` YAML (``camera_calibration`` / ``camera_info_manager``):
  ``image_width``, ``image_height``, ``camera_matrix: {rows, cols, data}``,
  ``distortion_model: plumb_bob | rational_polynomial``, ``distortion_coefficients: {data}``.

Every load error is a :class:`CalibrationError` naming the file, the key and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)
_ROS_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}


class CalibrationError(ValueError):
    """A calibration file or value that cannot be used (message names file, key, reason)."""


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Pinhole intrinsics plus OpenCV distortion for one image size.

    Arrays are copied to read-only float64. Equality and hashing are by value.
    """

    width_px: int
    height_px: int
    K: NDArray[np.float64]
    dist: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v <= 0:
                raise CalibrationError(f"{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        try:
            K = np.array(self.K, dtype=np.float64)
            dist = np.array(self.dist, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"K / dist are not numeric arrays: {e}") from e
        if K.shape != (3, 3):
            raise CalibrationError(f"K must be 3x3, got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise CalibrationError(f"K has non-finite entries: {K.tolist()}")
        if K[0, 0] <= 0.0 or K[1, 1] <= 0.0:
            raise CalibrationError(f"fx and fy must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
        if K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
            raise CalibrationError(
                f"K must be upper triangular with K[2,2] = 1, got {K.tolist()}")
        cx, cy = K[0, 2], K[1, 2]
        if not (0.0 <= cx <= self.width_px and 0.0 <= cy <= self.height_px):
            raise CalibrationError(
                f"principal point ({cx}, {cy}) lies outside the {self.width_px}x"
                f"{self.height_px} image (wrong resolution or swapped width/height?)")
        if dist.size not in _DIST_LENGTHS:
            raise CalibrationError(
                f"dist must have one of {_DIST_LENGTHS} coefficients, got {dist.size}")
        if not np.all(np.isfinite(dist)):
            raise CalibrationError(f"dist has non-finite entries: {dist.tolist()}")
        K.setflags(write=False)
        dist.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)

    # --- accessors ---------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @cached_property
    def max_valid_radius(self) -> float:
        """Largest undistorted normalised radius ``r = |(X/Z, Y/Z)|`` up to which the
        radial model ``r_d(r)`` is increasing (``inf`` if it always is, on ``r <= 10``).

        Beyond it the polynomial folds back and ``cv2.projectPoints`` maps points far
        outside the field of view into the image; callers must treat such points as
        not visible.
        """
        d = np.zeros(8)
        d[: min(8, self.dist.size)] = self.dist[:8]
        k1, k2, _, _, k3, k4, k5, k6 = d
        r = np.linspace(0.0, 10.0, 20001)
        r2 = r * r
        num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        rd = r * num / den
        bad = (np.diff(rd) <= 0.0) | (den[1:] <= 0.0)
        if not np.any(bad):
            return float("inf")
        return float(r[int(np.argmax(bad))])

    def key(self) -> tuple[float, ...]:
        """A hashable value identifying this calibration (for caches)."""
        return (float(self.width_px), float(self.height_px),
                *self.K.reshape(-1).tolist(), *self.dist.tolist())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraCalibration):
            return NotImplemented
        return self.key() == other.key()

    def __hash__(self) -> int:
        return hash(self.key())

    def scaled_to(self, width_px: int, height_px: int) -> CameraCalibration:
        """The same lens at another resolution of the same aspect ratio (binning or
        resizing): ``fx, cx`` scale with width, ``fy, cy`` with height; the principal
        point uses the pixel-centre convention ``c' = (c + 0.5) * s - 0.5``."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        if abs(sx - sy) > 1e-3 * max(sx, sy):
            raise CalibrationError(
                f"cannot rescale {self.width_px}x{self.height_px} to {width_px}x{height_px}:"
                " aspect ratio changes (a crop needs a new calibration)")
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraCalibration(width_px, height_px, K, self.dist.copy())


# --- loading -----------------------------------------------------------------------

def _err(path: Path | str, key: str, reason: str) -> CalibrationError:
    return CalibrationError(f"{path}: key '{key}': {reason}")


def _build(path: Path | str, w: Any, h: Any, K: Any, dist: Any) -> CameraCalibration:
    for key, v in (("image_width", w), ("image_height", h)):
        if isinstance(v, bool) or not isinstance(v, int | float) or v != int(v) or v <= 0:
            raise _err(path, key, f"must be a positive integer, got {v!r}")
    try:
        return CameraCalibration(int(w), int(h), K, dist)
    except CalibrationError as e:
        msg = str(e)
        key = "distortion_coefficients" if msg.startswith("dist") else "camera_matrix"
        raise _err(path, key, msg) from None


def load_opencv(path: str | Path) -> CameraCalibration:
    """Read an OpenCV ``FileStorage`` YAML or XML calibration."""
    path = Path(path)
    if not path.is_file():
        raise _err(path, "-", "file does not exist")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise _err(path, "-", f"cv2.FileStorage cannot parse it: {e.err}") from None
    try:
        if not fs.isOpened():
            raise _err(path, "-", "cv2.FileStorage cannot open it")

        def scalar(key: str) -> float:
            node = fs.getNode(key)
            if node.empty() or not (node.isReal() or node.isInt()):
                raise _err(path, key, "missing or not a number")
            return node.real()

        def matrix(key: str) -> NDArray[np.float64]:
            node = fs.getNode(key)
            if node.empty():
                raise _err(path, key, "missing")
            m = node.mat()
            if m is None:
                raise _err(path, key, "not an opencv-matrix")
            return np.asarray(m, dtype=np.float64)

        w, h = scalar("image_width"), scalar("image_height")
        K = matrix("camera_matrix")
        dist = matrix("distortion_coefficients")
    finally:
        fs.release()
    if K.shape != (3, 3):
        raise _err(path, "camera_matrix", f"must be 3x3, got shape {K.shape}")
    if dist.ndim != 2 or 1 not in dist.shape:
        raise _err(path, "distortion_coefficients", f"must be 1xN or Nx1, got {dist.shape}")
    return _build(path, w, h, K, dist.reshape(-1))


def _ros_matrix(path: Path, doc: dict[str, Any], key: str,
                shape: tuple[int, int] | None) -> NDArray[np.float64]:
    node = doc.get(key)
    if not isinstance(node, dict) or "data" not in node:
        raise _err(path, key, "missing or has no 'data' list")
    try:
        data = np.asarray(node["data"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise _err(path, f"{key}.data", f"not a list of numbers: {node['data']!r}") from None
    rows, cols = node.get("rows"), node.get("cols")
    if rows is not None and cols is not None and rows * cols != data.size:
        raise _err(path, key, f"rows*cols = {rows}*{cols} but data has {data.size} values")
    if shape is not None:
        if data.size != shape[0] * shape[1]:
            raise _err(path, f"{key}.data", f"needs {shape[0] * shape[1]} values, "
                       f"got {data.size}")
        data = data.reshape(shape)
    return data


def load_ros_camera_info(path: str | Path) -> CameraCalibration:
    """Read a ROS ``camera_info`` YAML (monocular; rectification/projection ignored)."""
    path = Path(path)
    if not path.is_file():
        raise _err(path, "-", "file does not exist")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise _err(path, "-", f"not valid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise _err(path, "-", "top level is not a mapping")
    for key in ("image_width", "image_height"):
        if key not in doc:
            raise _err(path, key, "missing")
    model = doc.get("distortion_model", "plumb_bob")
    if model not in _ROS_MODELS:
        raise _err(path, "distortion_model",
                   f"{model!r} is not supported (use one of {sorted(_ROS_MODELS)}; "
                   "fisheye/equidistant lenses need a different projection)")
    K = _ros_matrix(path, doc, "camera_matrix", (3, 3))
    dist = _ros_matrix(path, doc, "distortion_coefficients", None)
    if dist.size not in _ROS_MODELS[model]:
        raise _err(path, "distortion_coefficients",
                   f"{model} needs {_ROS_MODELS[model]} coefficients, got {dist.size}")
    return _build(path, doc["image_width"], doc["image_height"], K, dist)


def load_calibration(path: str | Path) -> CameraCalibration:
    """Read either format, chosen from the content: ``%YAML:``/XML headers or
    ``!!opencv-matrix`` tags mean OpenCV FileStorage, otherwise ROS ``camera_info``."""
    path = Path(path)
    if not path.is_file():
        raise _err(path, "-", "file does not exist")
    head = path.read_text(errors="replace")[:4096]
    if head.lstrip().startswith(("%YAML:", "<?xml", "<opencv_storage")) or \
            "!!opencv-matrix" in head or path.suffix.lower() == ".xml":
        return load_opencv(path)
    return load_ros_camera_info(path)


def save_opencv_yaml(calib: CameraCalibration, path: str | Path) -> None:
    """Write ``calib`` as OpenCV FileStorage YAML (the calibration sample's keys)."""
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    if not fs.isOpened():
        raise _err(path, "-", "cannot open for writing")
    try:
        fs.write("image_width", calib.width_px)
        fs.write("image_height", calib.height_px)
        fs.write("camera_matrix", np.array(calib.K))
        dist = calib.dist if calib.dist.size else np.zeros(5)
        fs.write("distortion_coefficients", np.array(dist).reshape(-1, 1))
    finally:
        fs.release()
