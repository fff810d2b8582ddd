"""`companion teach` against the emulator (real processes): b* recorded from the live
image at the hover pose matches the b* that the known geometry gives for that pose."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import yaml

from companion.ibvs.law import b_star_from_pose
from sim_bridge.serve_process import child_env, link_urls, start_serve
from tests.daemon_harness import BIN, ROOT, serve_config

MARKS = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])


def test_teach_records_b_star_at_the_current_pose(tmp_path: Path) -> None:
    s_url, d_url = link_urls("px4")
    cfg = serve_config(tmp_path, "px4")
    serve = start_serve([str(cfg), "--url", s_url, "--mjpeg-port", "0"],
                        ready_timeout_s=30.0)
    try:
        out = tmp_path / "desired.yaml"
        p = subprocess.run(
            [str(BIN / "companion"), "teach", str(ROOT / "configs/daemon/emulator_px4.yaml"),
             "--mavlink", d_url, "--camera", serve.camera_url, "--out", str(out),
             "--frames", "15"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=child_env(), timeout=60)
    finally:
        serve.stop(10.0)
    assert p.returncode == 0, p.stdout
    got = yaml.safe_load(out.read_text())
    b = np.array(got["b_star_W"])
    want = b_star_from_pose(MARKS, np.array([1.0, 0.0, 0.0]), np.array([-4.5, -2.0, -4.0]))
    # the emulator's reported attitude is biased (+0.1, -0.1, +1 deg): b* rotates by ~1 deg
    assert np.linalg.norm(b - want) < 0.03 * np.linalg.norm(want)
    assert got["frames"] == 15 and got["max_deviation"] < 0.01
    # the desired image of the compass-free heading: the marks' world bearings (each
    # within 0.03 rad: the emulator's 1 deg attitude bias and the detection), usable by
    # `companion run --desired`
    d = MARKS - np.array([-4.5, -2.0, -4.0])
    want_b = d / np.linalg.norm(d, axis=1, keepdims=True)
    bw = np.array(got["bearings_W"])
    assert bw.shape == (4, 3)
    assert np.max(np.min(np.linalg.norm(bw[:, None] - want_b[None], axis=-1), axis=1)) < 0.03
    from companion.config import load_controller
    from companion.daemon.teach import load_desired

    ctl = load_controller(ROOT / "configs/daemon/emulator_px4.yaml", load_desired(str(out)))
    assert ctl.desired_view() is not None and ctl.desired.b_star_W is not None
