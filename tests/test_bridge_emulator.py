"""`sim-bridge sitl-camera` against `sim-bridge serve` as real processes (no SITL needed):
the emulator streams the ground truth a real SITL does (ArduPilot SIM_STATE with its
Location quantisation, PX4 HIL_STATE_QUATERNION), the bridge renders the same scenario
from it, and its frames match the emulator's own camera frame for frame: the same
capture instants in the autopilot clock and the same mark centroids.

Tolerances. Capture stamps within 1.5 ms (the emulator captures at the first 1 ms
physics step at or after k / 30 s, the bridge at k / 30 s exactly). Centroids: the
requirement is that the bridge adds less error than the realistic scenario's own feature
noise (configs/realistic.yaml: 1e-3 rad, 0.5 px at f = 500 px), so the RMS over the frames
must stay below 0.5 px and no frame beyond 3 x that. What is left is ArduPilot's Location
quantisation (1.1 cm, plus lat_int landing one short for 31 % of values: a still
vehicle keeps its error, 0.7 px at 4.5 m for 6 mm) and the attitude interpolated between
100 Hz samples.
Gusts and turbulence
keep the vehicle moving against the autopilot's hold, so the marks move several pixels
over the window and the pairing is by time, not by a still image.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.vision.detect import detect_dots
from companion.vision.mjpeg_client import MjpegClient
from sim_bridge.emulator import HOME
from sim_bridge.emulator_config import default_scenario
from sim_bridge.serve_process import child_env, free_port, link_urls, start_serve, stop_process

READY = "sim-bridge sitl-camera READY "
STAMP_TOL_US = 1500
CENTROID_RMS_PX = 0.5
CENTROID_MAX_PX = 1.5


def _collect(url: str, stop: threading.Event, out: dict[int, np.ndarray],
             errs: list[str]) -> None:
    try:
        with MjpegClient(url, timeout_s=10.0) as c:
            while not stop.is_set():
                f = c.read()
                d = detect_dots(f.image, 4)
                if d.ok and f.time_boot_us is not None:
                    out[f.time_boot_us] = d.points_px
    except Exception as exc:  # reported by the test
        errs.append(f"{url}: {exc}")


def _pairs(emu: dict[int, np.ndarray], br: dict[int, np.ndarray]) -> list[tuple[int, int]]:
    """(bridge stamp, emulator stamp) of the frames both readers got (same capture time)."""
    emu, br = dict(emu), dict(br)  # the readers go on adding
    if not emu:
        return []
    te = np.array(sorted(emu))
    pairs = []
    for t in sorted(br):
        k = int(np.argmin(np.abs(te - t)))
        if abs(int(te[k]) - t) <= STAMP_TOL_US:
            pairs.append((t, int(te[k])))
    return pairs


def _enough(pairs: list[tuple[int, int]]) -> bool:
    return len(pairs) >= 20 and pairs[-1][1] - pairs[0][1] >= 3_000_000


def _mark_error_px(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from each mark to the nearest mark of the other image (the marks
    are > 100 px apart, so nearest is the same mark)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


@pytest.mark.parametrize("flavour", ["ardupilot"])  # PX4: in-process, test_truth_stream
def test_bridged_frames_match_the_emulators_camera(tmp_path: Path, flavour: str) -> None:
    scen = tmp_path / "moving.yaml"
    doc = default_scenario(flavour)  # the built-in scenario, moving at the start
    doc["initial"]["v_W_m_s"] = [0.4, 0.2, 0.0]
    doc["wind"] = {"gust_amplitude_m_s": 3.0, "gust_period_s": 3.0, "turbulence_std_m_s": 1.0}
    scen.write_text(yaml.safe_dump(doc))
    s_url, c_url = link_urls(flavour)
    serve = start_serve([str(scen), "--autopilot", flavour, "--url", s_url, "--mjpeg-port",
                         "0"], cwd=tmp_path)
    lat, lon, alt = HOME[flavour]  # the emulator's world origin (its home)
    port = free_port(socket.SOCK_STREAM)
    bridge = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "sitl-camera", str(scen), "--autopilot",
         flavour, "--mavlink", c_url, f"--origin={lat},{lon},{alt}",
         "--scene-origin=0,0,0", "--mjpeg-port", str(port)], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=child_env(), cwd=tmp_path)
    try:
        assert bridge.stdout is not None
        line = ""
        end = time.monotonic() + 30.0
        while time.monotonic() < end and not line.startswith(READY):
            line = bridge.stdout.readline()
            if not line and bridge.poll() is not None:
                break
        if not line.startswith(READY):
            bridge.kill()
            pytest.fail(f"bridge did not start: {line}{bridge.stdout.read()}")
        info = json.loads(line[len(READY):])
        emu: dict[int, np.ndarray] = {}
        br: dict[int, np.ndarray] = {}
        errs: list[str] = []
        stop = threading.Event()
        th = [threading.Thread(target=_collect, args=(u, stop, d, errs))
              for u, d in ((serve.camera_url, emu), (info["camera"], br))]
        for t in th:
            t.start()
        # until the frames both readers got span 3 s of autopilot time (as 3 s of wall
        # time did on an idle machine), at least 20 of them: counted in the autopilot's
        # clock, so a loaded machine (whose readers skip more frames) reads for longer
        # instead of failing (wall: only against a hang)
        end = time.monotonic() + 30.0
        while time.monotonic() < end and not errs and not _enough(_pairs(emu, br)):
            time.sleep(0.1)
        stop.set()
        for t in th:
            t.join(20.0)
        assert not errs, errs
    finally:
        rc = stop_process(bridge, 10.0)
        serve.stop()
    out = bridge.stdout.read() if bridge.stdout else ""
    assert rc == 0, out
    pairs = _pairs(emu, br)
    # the bridge's frames are on the 30 Hz grid of autopilot time, as the emulator's
    # (pairs: frames both readers got; a reader that falls behind skips frames)
    k = np.array(sorted(br)) * 30e-6
    assert np.abs(k - np.round(k)).max() < 30e-6, "capture stamps off the k / 30 s grid"
    assert len(pairs) >= 20, (len(br), len(emu), len(pairs))
    err = np.array([_mark_error_px(br[a], emu[b]) for a, b in pairs])
    moved = np.abs(emu[pairs[-1][1]] - emu[pairs[0][1]]).max()
    assert moved > 3.0, moved  # the marks moved in the image: the pairing is by time
    rms = float(np.sqrt(np.mean(err**2)))
    status = [ln for ln in out.splitlines() if "STATUS" in ln]
    assert rms < CENTROID_RMS_PX and err.max() < CENTROID_MAX_PX, (rms, float(err.max()),
                                                                    status)
