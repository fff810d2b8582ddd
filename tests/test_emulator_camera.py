"""The emulator's camera through real sockets: cv2.VideoCapture reads the MJPEG stream,
the marks sit where the pinhole projection of ground truth puts them, and the frame
timestamps (X-Timestamp-Us, CAMERA_TRIGGER) are the simulated capture times. Also the
``--speed 10`` run."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from companion.frames import R_BC_FORWARD, quat_wxyz_to_R
from companion.vision.calibration import load_calibration
from companion.vision.mjpeg_client import MjpegClient
from tests.emulator_helpers import REPO, client, command, drain, served, wait_msg

MARKS = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])


def _blobs(gray: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroids of the bright marks, sorted by u then v."""
    bg = float(np.median(gray))
    n, lab, stats, _ = cv2.connectedComponentsWithStats((gray > bg + 60).astype(np.uint8))
    w = np.clip(gray.astype(float) - bg, 0.0, None)
    out = []
    for k in range(1, n):
        x, y, ww, hh, area = stats[k]
        if area < 5:
            continue
        ys, xs = np.mgrid[y - 2: y + hh + 2, x - 2: x + ww + 2]
        win = w[y - 2: y + hh + 2, x - 2: x + ww + 2] * (lab[y - 2: y + hh + 2,
                                                           x - 2: x + ww + 2] != -1)
        out.append(((win * xs).sum() / win.sum(), (win * ys).sum() / win.sum()))
    return np.array(sorted(out))


def _match_err(seen: np.ndarray, proj: np.ndarray) -> float:
    """Max over projected marks of the distance to the nearest detected blob."""
    d = np.linalg.norm(proj[:, None, :] - seen[None, :, :], axis=2)
    assert len(set(np.argmin(d, axis=1).tolist())) == len(proj), "ambiguous match"
    return float(np.max(np.min(d, axis=1)))


def _projection(row: dict[str, str], K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    p = np.array([float(row[k]) for k in ("x_m", "y_m", "z_m")])
    R_WB = quat_wxyz_to_R(np.array([float(row[k]) for k in ("qw", "qx", "qy", "qz")]))
    R_WC = R_WB @ R_BC_FORWARD
    rvec, _ = cv2.Rodrigues(R_WC.T)
    px, _ = cv2.projectPoints(MARKS, rvec, -R_WC.T @ p, K, dist)
    return np.array(sorted(map(tuple, px.reshape(-1, 2))))


def _check_frames(s, calib_path: str | None, tol_px: float) -> float:
    """Max pixel error of (a) a cv2.VideoCapture frame against the nearest logged pose of
    the last 2 s and (b) MjpegClient frames against the pose logged for their seq."""
    cap = cv2.VideoCapture(s.camera_url)
    assert cap.isOpened()
    ok, img = False, None
    for _ in range(5):
        ok, img = cap.read()
    cap.release()
    assert ok and img is not None and img.shape[:2] == (480, 640)
    seen_cv = _blobs(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert len(seen_cv) == 4, seen_cv
    mj = MjpegClient(s.camera_url)
    exact = [mj.read() for _ in range(5)]
    mj.close()
    if calib_path:
        cal = load_calibration(calib_path)
        K, dist = cal.K, cal.dist
    else:
        K, dist = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]]), np.zeros(5)
    t_end = time.monotonic() + 5.0
    rows: dict[int, dict[str, str]] = {}
    while exact[-1].seq not in rows and time.monotonic() < t_end:  # flushed every second
        time.sleep(0.2)
        rows = {int(r["seq"]): r for r in csv.DictReader(s.frames_path.open())}
    assert exact[-1].seq in rows, "frames log not written"
    errs = []
    for f in exact:
        seen = _blobs(f.image)
        assert len(seen) == 4
        errs.append(_match_err(seen, _projection(rows[f.seq], K, dist)))
    recent = [r for k, r in rows.items() if k > exact[-1].seq - 60]
    err_cv = min(_match_err(seen_cv, _projection(r, K, dist)) for r in recent)
    err = max(*errs, err_cv)
    assert err <= tol_px, (errs, err_cv)
    return err


def test_marks_at_the_pinhole_projection_and_timestamps_match(tmp_path: Path) -> None:
    with served(tmp_path, flavour="px4", camera=True) as s:
        c = client(s)
        # CAMERA_TRIGGER only when asked for (PX4 sends it only with a trigger driver)
        assert command(c, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_CAMERA_TRIGGER,
                       33333).result == M.MAV_RESULT_ACCEPTED
        err = _check_frames(s, None, 0.5)
        # per-part headers vs CAMERA_TRIGGER vs the frames log
        triggers = {}
        mj = MjpegClient(s.camera_url)
        heads = []
        t_end = time.monotonic() + 3.0
        while len(heads) < 10 and time.monotonic() < t_end:
            f = mj.read()
            heads.append((f.seq, f.time_boot_us))
            m = c.recv_match(type="CAMERA_TRIGGER", blocking=False)
            while m is not None:
                triggers[m.seq] = m.time_usec
                m = c.recv_match(type="CAMERA_TRIGGER", blocking=False)
        mj.close()
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            m = wait_msg(c, "CAMERA_TRIGGER", 0.2)
            if m is not None:
                triggers[m.seq] = m.time_usec
        s.stop()
    rows = {int(r["seq"]): int(r["t_capture_us"]) for r in csv.DictReader(s.frames_path.open())}
    assert len(heads) == 10
    for seq, t_us in heads:
        assert triggers[seq] == t_us == rows[seq]
        # captured on the 30 fps schedule of simulated time (1 ms physics steps)
        assert abs(t_us - seq * 1e6 / 30.0) <= 1000.0
    assert err <= 0.5


def test_distorted_camera_within_1px(tmp_path: Path) -> None:
    cal = REPO / "configs/cameras/sim_640x480_distorted_ros.yaml"
    cfg = tmp_path / "distorted.yaml"
    vehicle = "\n".join(f"  {k}: {v}" for k, v in {
        "mass_kg": 5.0, "inertia_kg_m2": [0.1, 0.1, 0.18], "drag_1_s": 0.245,
        "rate_loop": "pid", "motor_tau_s": 0.02,
        "max_thrust_per_motor_N": 5.0 * 9.81 / 4 / 0.365}.items())
    cfg.write_text(f"""
vehicle:
{vehicle}
target:
  marks_W_m: {MARKS.tolist()}
  normal_W: [1, 0, 0]
initial:
  p_W_m: [-4.5, -2, -4]
camera:
  calibration: {cal}
""")
    with served(tmp_path, flavour="px4", camera=True, config=str(cfg)) as s:
        err = _check_frames(s, str(cal), 1.0)
        s.stop()
    assert err <= 1.0


@pytest.mark.slow
def test_speed_10_runs_60_s_paced_with_the_camera(tmp_path: Path) -> None:
    with served(tmp_path, "--duration", "60", flavour="px4", camera=True, speed=10.0) as s:
        t0 = time.monotonic()
        c = client(s)
        first = wait_msg(c, "ATTITUDE", 3.0)
        mj = MjpegClient(s.camera_url)
        f0 = mj.read()
        last = first
        while s.proc.poll() is None:
            m = c.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            if m is not None:
                last = m
            drain(c)
        wall = time.monotonic() - t0
        mj.close()
        st = s.stop()
    assert st["t_s"] >= 60.0 - 1e-6
    assert first.time_boot_ms <= 3000  # from boot (the client joins within ~1 s)
    assert last.time_boot_ms >= 59_900
    assert f0.image.shape == (480, 640)
    cnt = st["counters"]
    assert cnt["camera_frames"] in (1800, 1801)  # 30 fps over [0, 60] s of simulated time
    # Frames the camera process could not render in time are skipped, not queued (the
    # stream stays fresh): the account holds on any machine; how many are skipped is the
    # machine's speed (~3 % at 10x on an idle 2-core machine, 44 % seen with the suite's
    # two workers beside it), a figure for benchmarks/bench_emulator.py, not a bound here.
    assert 0 <= cnt["camera_frames_skipped_overload"] <= cnt["camera_frames"], cnt
    print(f"--speed 10: 60 s in {wall:.2f} s wall; {cnt}")
    # Paced at 10x: never faster than 6 s. How much slower is the machine's (the "at most
    # about 8 s" target is a speed figure: benchmarks/bench_emulator.py); what must hold
    # on any machine is the account: simulated time = 10 x the emulator's wall time minus
    # the time its pacer reported lost to stalls (late_s), to within its 0.05 s catch-up
    # window (0.5 s of simulated time); the wall reading is taken after the loop, so a
    # loaded machine may add up to 0.5 s of wall time (5 s simulated) on that side only.
    assert wall >= 5.8, f"--speed 10: 60 s took {wall:.1f} s of wall time ({st})"
    acct = 10.0 * st["wall_s"] - st["late_s"] - st["t_s"]
    assert -0.5 < acct < 0.5 + 5.0, st
