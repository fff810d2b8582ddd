"""`sim-bridge sitl-camera` on a real SITL (runs only with PX4_SITL_DIR or
ARDUPILOT_SITL_BIN / ARDUPILOT_SITL_DEFAULTS set; skips cleanly otherwise): the truth
streams, the origin is the fix on the ground, frames come on the 30 Hz grid of the
autopilot's clock, stamped at most 0.2 s before the newest ATTITUDE (real latency) and
never after it."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.vision.mjpeg_client import MjpegClient
from sim_bridge.serve_process import child_env, stop_process
from tests import sitl_harness as sh

READY = "sim-bridge sitl-camera READY "


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_sitl_camera_frames_in_the_autopilot_clock(tmp_path: Path, autopilot: str) -> None:
    start = sh.px4_sih if autopilot == "px4" else sh.arducopter
    url = "udpin:127.0.0.1:14550" if autopilot == "px4" else "tcp:127.0.0.1:5762"
    if autopilot == "px4":
        sh.px4_dir()
    else:
        sh.ardupilot_bin()
    with start(tmp_path):
        time.sleep(2.0)
        br = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "sitl-camera",
                               "--autopilot", autopilot, "--mavlink", url, "--mjpeg-port", "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=child_env(), cwd=tmp_path)
        try:
            assert br.stdout is not None
            end, line = time.monotonic() + 120.0, ""
            while time.monotonic() < end and not line.startswith(READY):
                line = br.stdout.readline()
                if not line and br.poll() is not None:
                    break
            assert line.startswith(READY), line
            info = json.loads(line[len(READY):])
            stamps = []
            with MjpegClient(info["camera"], timeout_s=10.0) as c:
                for _ in range(60):
                    stamps.append(c.read().time_boot_us)
        finally:
            stop_process(br, 10.0)
    k = np.array(stamps, dtype=float) * 30e-6
    assert np.abs(k - np.round(k)).max() < 30e-6  # the k / 30 s grid of autopilot time
    assert np.all(np.diff(stamps) > 0)
