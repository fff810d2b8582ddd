"""The emulator's camera as a separate process (edge): render, JPEG-encode, serve MJPEG.

Rendering and encoding run in their own process so that they do not share the GIL with
the physics loop (2 cores: physics in one, camera in the other). The main process sends
a :class:`sim_bridge.emulator.FrameJob` per capture over a pipe; this process renders the
target at that pose (:mod:`sim_bridge.render`), encodes it (:func:`sim_bridge.mjpeg.
encode_jpeg`) and publishes it on :class:`sim_bridge.mjpeg.MjpegServer` with
``X-Frame-Seq = job.seq`` and ``X-Timestamp-Us = job.time_usec`` (capture time,
mid-exposure, in ``time_boot``). It answers each job with ``("done", seq, ms)``.

Faults: ``drop`` renders nothing and publishes nothing (the sequence number jumps);
``freeze`` re-publishes the previous JPEG under the new seq/time (with ``freeze_repeat``
under the previous frame's seq/time: a stuck stream); occluded marks are not
drawn (ArUco: a dark disk covers that corner); ``out_of_view`` draws no target.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import cv2
import numpy as np

from companion.frames import camera_mount_R_BC
from companion.vision.calibration import CameraCalibration, load_calibration
from sim_bridge.emulator import FrameJob
from sim_bridge.emulator_config import CameraConfig
from sim_bridge.world_config import TargetGeometry

#: the built-in camera, the same as configs/cameras/sim_640x480.yaml
DEFAULT_K = ((500.0, 0.0, 320.0), (0.0, 500.0, 240.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class CameraSpec:
    """Everything the camera process needs (picklable)."""

    cam: CameraConfig
    marks_W_m: tuple[tuple[float, float, float], ...]
    normal_W: tuple[float, float, float]  # from the camera towards the target

    @staticmethod
    def of(cam: CameraConfig, target: TargetGeometry) -> CameraSpec:
        """The spec for a world's target."""
        return CameraSpec(cam, tuple(tuple(m) for m in target.marks_W_m.tolist()),
                          tuple(target.normal_W.tolist()))  # type: ignore[arg-type]


def calibration_of(cam: CameraConfig) -> CameraCalibration:
    """The configured calibration (or the built-in 640x480, f = 500 px, no distortion),
    rescaled to ``width_px`` x ``height_px`` when those are given."""
    if cam.calibration:
        c = load_calibration(cam.calibration)
    else:
        c = CameraCalibration(640, 480, np.array(DEFAULT_K), np.zeros(5))
    if cam.width_px and (cam.width_px, cam.height_px) != (c.width_px, c.height_px):
        c = c.scaled_to(cam.width_px, cam.height_px)
    return c


def R_BC_of(cam: CameraConfig) -> np.ndarray:
    return camera_mount_R_BC(cam.mount, *cam.mount_rpy_deg)


class Renderer:
    """Pure-ish frame maker used by the process (also usable in-process, e.g. benchmarks)."""

    def __init__(self, spec: CameraSpec) -> None:
        from sim_bridge import render

        self.r = render
        self.spec = spec
        self.cam = spec.cam
        self.calib = calibration_of(spec.cam)
        self.R_BC = R_BC_of(spec.cam)
        self.marks = np.array(spec.marks_W_m, dtype=float)
        self.front_W = -np.array(spec.normal_W, dtype=float)  # seen from the camera side
        self.rng = np.random.default_rng(spec.cam.seed)
        self.p_B_cam = np.array(spec.cam.p_B_cam_m, dtype=float)

    def _target(self, hidden: frozenset[int]) -> Any:
        r = self.r
        if self.cam.target == "aruco":
            c = self.marks[list(self.cam.aruco_corners)]
            return r.ArucoTarget(c, self.cam.aruco_dictionary, self.cam.aruco_id)
        keep = [i for i in range(len(self.marks)) if i not in hidden]
        if not keep:
            return None
        return r.DotTarget(self.marks[keep], self.cam.mark_radius_m, self.front_W)

    def image(self, job: FrameJob) -> np.ndarray:
        r = self.r
        target = None if job.out_of_view else self._target(job.hidden_marks)
        R_WB = np.array(job.R_WB, dtype=float).reshape(3, 3)
        if target is None:
            img = np.full((self.calib.height_px, self.calib.width_px),
                          r.Appearance().background, np.float64)
            if self.cam.noise_sigma > 0.0:
                img += self.rng.normal(0.0, self.cam.noise_sigma, img.shape)
            return np.clip(np.round(img), 0, 255).astype(np.uint8)
        motion = None
        if self.cam.exposure_s > 0.0:
            motion = r.Motion(np.array(job.v_W_m_s), np.array(job.omega_B_rad_s),
                              self.cam.exposure_s)
        fr = r.render(target, self.calib, self.R_BC, np.array(job.p_W_m), R_WB, motion=motion,
                      noise_sigma=self.cam.noise_sigma, rng=self.rng, p_B_cam_m=self.p_B_cam)
        img = fr.image
        if self.cam.target == "aruco" and job.hidden_marks:
            img = img.copy()
            side = float(np.nanmax(np.linalg.norm(np.diff(fr.pixels_px, axis=0), axis=1),
                                   initial=20.0))
            for k, i in enumerate(self.cam.aruco_corners):
                if i in job.hidden_marks and fr.visible_mask[k]:
                    u, v = fr.pixels_px[k]
                    cv2.circle(img, (round(u), round(v)), max(4, round(0.2 * side)),
                               int(r.Appearance().background), -1)
        return img


def _worker(conn: Connection, spec: CameraSpec) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us through the pipe
    from sim_bridge.mjpeg import MjpegServer, encode_jpeg

    try:
        rend = Renderer(spec)
        server = MjpegServer(spec.cam.mjpeg_host, spec.cam.mjpeg_port,
                             timestamp_header=spec.cam.timestamp_header).start()
    except Exception as exc:  # reported to the parent, which exits with the message
        conn.send(("error", f"camera: {exc}"))
        return
    conn.send(("ready", server.url))
    last: bytes | None = None
    last_seq, last_us = 0, 0
    try:
        while True:
            try:
                job = conn.recv()
            except EOFError:
                break
            if job is None:
                break
            t0 = time.perf_counter()
            if job.drop:
                conn.send(("done", job.seq, 0.0))
                continue
            seq, t_us = job.seq, job.time_usec
            if job.freeze and last is not None:
                jpeg = last
                if job.freeze_repeat:
                    seq, t_us = last_seq, last_us
            else:
                jpeg = encode_jpeg(rend.image(job), spec.cam.jpeg_quality)
                last = jpeg
            last_seq, last_us = seq, t_us
            server.publish(jpeg, seq, t_us)
            conn.send(("done", job.seq, (time.perf_counter() - t0) * 1e3))
    finally:
        server.stop()


class CameraProcess:
    """Parent side: start, submit jobs (dropping when the worker is 2 frames behind), stop."""

    MAX_IN_FLIGHT = 2

    def __init__(self, spec: CameraSpec, ready_timeout_s: float = 60.0) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, spec), name="sim-bridge-camera",
                                 daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(ready_timeout_s):
            self.stop()
            raise RuntimeError("camera process did not start")
        kind, arg = self._conn.recv()
        if kind != "ready":
            self.stop()
            raise ValueError(arg)
        self.url: str = arg
        self.in_flight = 0
        self.render_ms_total = 0.0
        self.done = 0

    def _drain(self) -> None:
        while self._conn.poll():
            msg = self._conn.recv()
            if msg[0] == "done":
                self.in_flight -= 1
                self.done += 1
                self.render_ms_total += msg[2]

    def wait_done(self, timeout_s: float) -> bool:
        """Until every submitted job is answered (published or dropped); False on a
        time-out (lockstep: the frame is on the stream before its marker goes out)."""
        deadline = time.monotonic() + timeout_s
        while self.in_flight > 0:
            left = deadline - time.monotonic()
            if left <= 0.0 or not self._conn.poll(left):
                return False
            self._drain()
        return True

    def submit(self, job: FrameJob) -> bool:
        """Send a job; ``False`` (skipped) when the worker is behind."""
        self._drain()
        if self.in_flight >= self.MAX_IN_FLIGHT:
            return False
        self._conn.send(job)
        self.in_flight += 1
        return True

    def stop(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self._conn.send(None)
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(2.0)
        self._conn.close()
