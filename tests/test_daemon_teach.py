"""`companion teach` against the emulator (real processes): b* recorded from the live
image at the hover pose matches the b* that the known geometry gives for that pose."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from pathlib import Path

import numpy as np
import yaml

from companion.ibvs.law import b_star_from_pose
from tests.daemon_harness import BIN, ROOT, free_port, serve_config

MARKS = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])


def test_teach_records_b_star_at_the_current_pose(tmp_path: Path) -> None:
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
    port = free_port()
    cfg = serve_config(tmp_path, "px4")
    serve = subprocess.Popen(
        [str(BIN / "sim-bridge"), "serve", str(cfg), "--url", f"udpout:127.0.0.1:{port}",
         "--mjpeg-port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=env)
    lines: list[str] = []
    ready = threading.Event()

    def rd() -> None:
        assert serve.stdout is not None
        for x in serve.stdout:
            lines.append(x)
            if "READY" in x:
                ready.set()

    threading.Thread(target=rd, daemon=True).start()
    try:
        assert ready.wait(30.0), "".join(lines)
        cam = next(x for x in lines if "READY" in x).split('"camera": "')[1].split('"')[0]
        out = tmp_path / "desired.yaml"
        p = subprocess.run(
            [str(BIN / "companion"), "teach", str(ROOT / "configs/daemon/emulator_px4.yaml"),
             "--mavlink", f"udpin:127.0.0.1:{port}", "--camera", cam, "--out", str(out),
             "--frames", "15"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, timeout=60)
    finally:
        serve.send_signal(signal.SIGTERM)
        serve.wait(10.0)
    assert p.returncode == 0, p.stdout
    got = yaml.safe_load(out.read_text())
    b = np.array(got["b_star_W"])
    want = b_star_from_pose(MARKS, np.array([1.0, 0.0, 0.0]), np.array([-4.5, -2.0, -4.0]))
    # the emulator's reported attitude is biased (+0.1, -0.1, +1 deg): b* rotates by ~1 deg
    assert np.linalg.norm(b - want) < 0.03 * np.linalg.norm(want)
    assert got["frames"] == 15 and got["max_deviation"] < 0.01
