"""Frame -> measurement (runs in the camera reader thread on the newest frame only).

Detects the whole target (``dots``: N bright marks ordered consistently with the previous
frame; ``aruco``: the four corners of one marker id), turns the pixels into unit bearings
in the body frame through the calibration and the mount, and stamps the capture time.
A frame without the whole target is "target not seen" (``bearings_B`` is None and
``reason`` says why), never a guess; so is a bad frame (an undecodable part, a frame
that is not an image array, of another size, dtype or channel count).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.vision.bearings import pixels_to_bearings_B
from companion.vision.calibration import CameraCalibration
from companion.vision.camera import CameraFrame
from companion.vision.detect import DotDetection, detect_aruco, detect_dots


@dataclass(frozen=True, eq=False)
class Measurement:
    seq: int
    capture_time_boot_us: int | None  # from the stream, else None (latency model)
    rx_monotonic_s: float
    bearings_B: NDArray[np.float64] | None  # (N, 3) in the body frame at capture
    reason: str  # why not seen ("" when seen)
    process_s: float  # detection + bearings time
    # the driver's capture time, local monotonic clock (V4L2), else None
    capture_monotonic_s: float | None = None


class FrameProcessor:
    def __init__(self, calib: CameraCalibration, R_BC: NDArray[np.float64], detector: str,
                 n_marks: int, aruco_dictionary: str = "DICT_4X4_50", aruco_id: int = 0
                 ) -> None:
        self.calib, self.R_BC = calib, R_BC
        self.detector, self.n_marks = detector, n_marks
        self.aruco_dictionary, self.aruco_id = aruco_dictionary, aruco_id
        self._prev: DotDetection | None = None

    def __call__(self, frame: CameraFrame) -> Measurement:
        t0 = time.perf_counter()
        if frame.problem:  # a bad part of the stream (undecodable, bad headers)
            return self._miss(frame, t0, frame.problem)
        img = frame.image
        if not isinstance(img, np.ndarray) or img.ndim not in (2, 3):
            return self._miss(frame, t0, f"frame is not an image: "
                              f"{getattr(img, 'shape', type(img).__name__)}")
        h, w = img.shape[:2]
        if (w, h) != (self.calib.width_px, self.calib.height_px):
            return self._miss(frame, t0, f"frame is {w}x{h}, the calibration "
                              f"{self.calib.width_px}x{self.calib.height_px}")
        if self.detector == "dots":
            det = detect_dots(img, self.n_marks, previous=self._prev)
            self._prev = det if det.ok else None
            pts, why = det.points_px, det.detail
        else:
            ad = detect_aruco(img, self.aruco_dictionary, self.aruco_id)
            pts, why = ad.corners_px, ad.detail
        if pts is None:
            return self._miss(frame, t0, why or "target not seen")
        try:
            b = pixels_to_bearings_B(pts, self.calib, self.R_BC)
        except ValueError as exc:
            return self._miss(frame, t0, str(exc))
        return Measurement(frame.seq, frame.capture_time_boot_us, frame.rx_monotonic_s, b, "",
                           time.perf_counter() - t0, frame.capture_monotonic_s)

    def _miss(self, frame: CameraFrame, t0: float, why: str) -> Measurement:
        return Measurement(frame.seq, frame.capture_time_boot_us, frame.rx_monotonic_s, None,
                           why, time.perf_counter() - t0, frame.capture_monotonic_s)
