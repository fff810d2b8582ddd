"""Camera-side speed: synthetic render, JPEG encode, detection (median ms per 640x480 frame).

Target: render + JPEG encode of a 4-dot frame < 5 ms, so the emulator can render at
30 fps while running 20x faster than real time (the loop then spends 600 frames/s x
that time on the camera; see the printed share of one core).

    .venv/bin/python benchmarks/bench_camera.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from companion.frames import R_BC_FORWARD, euler_to_R_WB
from companion.vision.calibration import load_calibration
from companion.vision.detect import detect_aruco, detect_dots
from sim_bridge.mjpeg import encode_jpeg
from sim_bridge.render import ArucoTarget, DotTarget, Motion, render_aruco, render_dots

ROOT = Path(__file__).resolve().parents[1]
IDEAL = load_calibration(ROOT / "configs/cameras/sim_640x480.yaml")
LENS = load_calibration(ROOT / "configs/cameras/sim_640x480_distorted_ros.yaml")
DOTS = DotTarget.square([3.0, 0.0, 0.0], 0.5, 0.04, [-1.0, 0, 0], [0, 0, -1.0])
MARKER = ArucoTarget.square([3.0, 0.0, 0.0], 0.4, [-1.0, 0, 0], [0, 0, -1.0])
P = np.array([0.2, 0.1, -0.1])
R = euler_to_R_WB(0.1, -0.05, 0.08)
BLUR = Motion(v_W_m_s=np.array([1.0, 0.5, 0.0]), omega_B_rad_s=np.array([0.5, 0.3, 1.0]),
              exposure_s=0.01)


def timings_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, 10th percentile) wall time; the percentile shows the uncontended cost
    when other processes share the cores."""
    fn()  # warm caches (LUTs, ray grid, ArUco detector)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts), 1e3 * statistics.quantiles(ts, n=10)[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=200)
    n = ap.parse_args().repeats
    rng = np.random.default_rng(0)
    noisy = render_dots(DOTS, IDEAL, R_BC_FORWARD, P, R, noise_sigma=2.0, rng=rng).image
    jpeg = encode_jpeg(noisy, 85)
    decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    marker_img = render_aruco(MARKER, IDEAL, R_BC_FORWARD, P, R, noise_sigma=2.0, rng=rng).image

    def render_encode() -> bytes:
        f = render_dots(DOTS, IDEAL, R_BC_FORWARD, P, R, noise_sigma=2.0, rng=rng)
        return encode_jpeg(f.image, 85)

    first = detect_dots(decoded, 4)
    rows = [
        ("render 4 dots, no noise", lambda: render_dots(DOTS, IDEAL, R_BC_FORWARD, P, R)),
        ("render 4 dots, noise 2", lambda: render_dots(DOTS, IDEAL, R_BC_FORWARD, P, R,
                                                        noise_sigma=2.0, rng=rng)),
        ("render 4 dots, noise, distorted lens",
         lambda: render_dots(DOTS, LENS, R_BC_FORWARD, P, R, noise_sigma=2.0, rng=rng)),
        ("render 4 dots, noise, motion blur 10 ms",
         lambda: render_dots(DOTS, IDEAL, R_BC_FORWARD, P, R, motion=BLUR, noise_sigma=2.0,
                             rng=rng)),
        ("JPEG encode q85", lambda: encode_jpeg(noisy, 85)),
        ("render + JPEG encode (4 dots, noise)", render_encode),
        ("JPEG decode", lambda: cv2.imdecode(np.frombuffer(jpeg, np.uint8),
                                             cv2.IMREAD_GRAYSCALE)),
        ("detect_dots", lambda: detect_dots(decoded, 4)),
        ("detect_dots, tracking (window)", lambda: detect_dots(decoded, 4, previous=first)),
        ("render ArUco, noise", lambda: render_aruco(MARKER, IDEAL, R_BC_FORWARD, P, R,
                                                     noise_sigma=2.0, rng=rng)),
        ("render ArUco, noise, distorted lens",
         lambda: render_aruco(MARKER, LENS, R_BC_FORWARD, P, R, noise_sigma=2.0, rng=rng)),
        ("detect_aruco", lambda: detect_aruco(marker_img, "DICT_4X4_50", 0)),
    ]
    print(f"camera benchmark, 640x480, median of {n} runs (opencv {cv2.__version__}, "
          f"{cv2.getNumThreads()} cv2 threads)")
    results = {}
    print(f"  {'':42s} {'median':>9s} {'p10':>9s}")
    for name, fn in rows:
        med, p10 = timings_ms(fn, n)
        results[name] = med
        print(f"  {name:42s} {med:6.3f} ms {p10:6.3f} ms")
    key = results["render + JPEG encode (4 dots, noise)"]
    verdict = "OK" if key < 5.0 else "OVER TARGET"
    print(f"render + encode: {key:.2f} ms per frame (target < 5 ms): {verdict}; at 30 fps x 20 "
          f"real time that is {600 * key / 10:.0f} % of one core")


if __name__ == "__main__":
    main()
