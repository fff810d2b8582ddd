"""The daemon's edge objects built from a run configuration, one way for every command
(`companion run`, `teach`, `doctor`, `latency`): the MAVLink link and the camera's frame
processor."""

from __future__ import annotations

from companion.daemon.config import RunConfig
from companion.daemon.measure import FrameProcessor
from companion.frames import camera_mount_R_BC
from companion.link.mavlink_io import MavlinkLink
from companion.logs.tlog_queue import AsyncTlog
from companion.vision.calibration import CameraCalibration, load_calibration


def make_link(rc: RunConfig, tlog: AsyncTlog | None = None) -> MavlinkLink:
    """The link of ``rc.link`` (opened, not yet waiting for the autopilot)."""
    lk = rc.link
    return MavlinkLink(lk.url, baud=lk.baud, system_id=lk.system_id,
                       component_id=lk.component_id, tlog=tlog,
                       signing_key_file=lk.signing_key_file,
                       signing_link_id=lk.signing_link_id,
                       autopilot_system_id=lk.autopilot_system_id,
                       autopilot_component_id=lk.autopilot_component_id)


def make_frame_processor(rc: RunConfig, calib: CameraCalibration | None = None
                         ) -> FrameProcessor:
    """The frame processor of ``rc.camera`` and ``rc.vision`` (``calib``: already loaded)."""
    cam, v = rc.camera, rc.vision
    return FrameProcessor(calib if calib is not None else load_calibration(cam.calibration),
                          camera_mount_R_BC(cam.mount, *cam.mount_rpy_deg), v.detector,
                          rc.n_marks(), v.aruco_dictionary, v.aruco_id)
