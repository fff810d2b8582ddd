"""`companion run` with missing resources: no heartbeat, a wrong camera URL, a missing
camera device, a bad config. Each is a clear error and an exit code within a set
time-out, never a hang. Real processes, real sockets."""

from __future__ import annotations

import os
import socket
import subprocess
from pathlib import Path

import pytest

from sim_bridge.serve_process import free_port, link_urls, start_serve
from tests.daemon_harness import BIN, ROOT
from tests.load_probe import run_timed

CFG = str(ROOT / "configs" / "daemon" / "emulator_px4.yaml")
ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")


def companion(*args: str, timeout_s: float = 20.0) -> tuple[int, str, float]:
    """rc, output, and the seconds it took less the time it waited for a CPU (its
    run-queue time, counted by the kernel): what the bounds below (a time-out plus
    start-up) are about; on a loaded machine the wait is the load's, not the product's."""
    t = run_timed([str(BIN / "companion"), *args], timeout_s=max(timeout_s, 60.0), env=ENV)
    return t.rc, t.stdout, t.wall_s - t.runq_s


def test_no_heartbeat_is_an_error_within_the_connect_timeout() -> None:
    rc, out, dt = companion("run", CFG, "--mavlink", f"udpin:127.0.0.1:{free_port()}",
                            "--set", "link.connect_timeout_s=2", "--tlog", "")
    assert rc == 3 and "no autopilot heartbeat" in out and "2.0 s" in out
    assert dt < 2.0 + 4.0  # the time-out plus interpreter start-up (CPU waits excluded)


def test_unopenable_mavlink_url_is_an_error() -> None:
    rc, out, dt = companion("run", CFG, "--mavlink", "/dev/ttyNOPE0", "--tlog", "")
    assert rc == 3 and "cannot open MAVLink URL" in out and dt < 6.0


def test_bad_config_names_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(CFG).read_text().replace("calibration: ../cameras/sim_640x480.yaml",
                                                 "calibratoin: x"))
    rc, out, _ = companion("run", str(bad))
    assert rc == 2 and "camera.calibratoin: unknown key" in out
    rc, out, _ = companion("run", CFG, "--set", "link.attitude_rate_hz=50")
    assert rc == 2 and "attitude_rate_hz must be >= 100" in out


def test_lockstep_without_a_lockstep_emulator_is_refused(tmp_path: Path) -> None:
    """`--lockstep` against an emulator on the wall clock (as against a real autopilot):
    exit 3 within the connect time-out, naming what is missing; no setpoint sent."""
    s_url, d_url = link_urls("px4")
    serve = start_serve(["--autopilot", "px4", "--url", s_url, "--mjpeg-port", "0"],
                        cwd=tmp_path, ready_timeout_s=30.0)
    try:
        rc, out, dt = companion("run", CFG, "--mavlink", d_url, "--camera", serve.camera_url,
                                "--engage", "--lockstep", "--set", "link.connect_timeout_s=2",
                                "--tlog", "", timeout_s=30.0)
    finally:
        st = serve.stop(10.0)
    assert rc == 3 and "no lockstep marker" in out and "never a real autopilot" in out, out
    assert st is not None and st["counters"]["setpoints_accepted"] == 0
    assert dt < 2.0 + 10.0  # the time-out plus start-up (link, camera)


@pytest.fixture(scope="module")
def emulator_without_camera(tmp_path_factory: pytest.TempPathFactory):
    s_url, d_url = link_urls("px4")
    serve = start_serve(["--autopilot", "px4", "--url", s_url, "--no-camera"],
                        cwd=tmp_path_factory.mktemp("e"), ready_timeout_s=30.0)
    yield d_url
    serve.stop(10.0)


@pytest.mark.parametrize("camera", ["http://127.0.0.1:{port}/stream.mjpg", "/dev/video57"])
def test_missing_camera_is_an_error_within_the_open_timeout(emulator_without_camera: str,
                                                            camera: str,
                                                            tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc, out, dt = companion("run", CFG, "--mavlink", emulator_without_camera, "--camera",
                            camera.format(port=port), "--set", "camera.open_timeout_s=2",
                            "--tlog", str(tmp_path / "c.tlog"))
    assert rc == 4 and "cannot open camera" in out, out
    assert "autopilot px4" in out  # the link came up first
    assert dt < 2.0 + 6.0


def test_tlog_and_session_paths_follow_the_config_or_out(tmp_path: Path) -> None:
    """They landed in the working directory: a daemon started from / or a service's
    cwd wrote its log there. Relative paths are the config file's directory's, or
    --out's (created); an absolute or empty ("" = off) path stays."""
    from companion.daemon.config import load_run_config

    cfg_dir = tmp_path / "cfg"
    cfg_dir.mkdir()
    cfg = cfg_dir / "d.yaml"
    text = Path(CFG).read_text().replace("../cameras/", str(ROOT / "configs/cameras") + "/")
    cfg.write_text(text)
    rc = load_run_config(cfg)
    assert rc.daemon.tlog == str(cfg_dir / "companion.tlog")
    assert rc.daemon.session_file == str(cfg_dir / "companion.session")
    rc = load_run_config(cfg, out_dir=str(tmp_path / "o"),
                         overrides={"daemon.session_file": "", "daemon.tlog": "/x/a.tlog"})
    assert (rc.daemon.tlog, rc.daemon.session_file) == ("/x/a.tlog", "")
    # the command line: --out DIR is created and holds the tlog; nothing in the cwd
    out = tmp_path / "run" / "out"
    p = subprocess.run([str(BIN / "companion"), "run", str(cfg), "--out", str(out),
                        "--mavlink", f"udpin:127.0.0.1:{free_port()}", "--set",
                        "link.connect_timeout_s=0.5"], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, env=ENV, timeout=20,
                       cwd=tmp_path)
    assert p.returncode == 3, p.stdout
    assert (out / "companion.tlog").is_file() and not (tmp_path / "companion.tlog").exists()
    assert not (cfg_dir / "companion.tlog").exists()
