"""Daemon performance in a real-time loopback (`sim-bridge serve --speed 1`, PX4, camera
30 fps 640x480 MJPEG, dots) and `companion run --engage`: prints the end-to-end latency
(frame received -> first SET_ATTITUDE_TARGET computed from it, on the wire), the vision
time per frame (JPEG decode excluded: detection + bearings), the daemon's CPU (% of one
core) and peak RSS.

    .venv/bin/python benchmarks/bench_daemon.py [--servo-s 20]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_bridge.serve_process import (  # noqa: E402
    child_env,
    link_urls,
    process_cpu_s,
    start_serve,
)
from tests.daemon_harness import BIN, serve_config  # noqa: E402


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--servo-s", type=float, default=20.0)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_daemon_"))
    env = child_env()
    s_url, d_url = link_urls("px4")
    serve = start_serve([str(serve_config(tmp, "px4")), "--url", s_url, "--mjpeg-port", "0"],
                        ready_timeout_s=30.0)
    try:
        cam = serve.camera_url
        d = subprocess.Popen(
            [str(BIN / "companion"), "run", str(ROOT / "configs/daemon/emulator_px4.yaml"),
             "--mavlink", d_url, "--camera", cam, "--engage", "--tlog",
             str(tmp / "c.tlog"), "--out", str(tmp), "--duration", str(a.servo_s)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        time.sleep(8.0)  # start-up, hover measurement, engage
        c0, t0, rss = process_cpu_s(d.pid), time.monotonic(), 0.0
        while d.poll() is None:
            try:
                rss = max(rss, _rss_mb(d.pid))
                c1, t1 = process_cpu_s(d.pid), time.monotonic()
            except (FileNotFoundError, ProcessLookupError):
                break
            time.sleep(0.5)
        out = d.communicate()[0]
    finally:
        serve.stop(10.0)
    print(next((x for x in out.splitlines() if "latency" in x), out[-2000:]))
    print(f"daemon CPU {100.0 * (c1 - c0) / (t1 - t0):.1f} % of one core over "
          f"{t1 - t0:.1f} s (servoing, 30 fps 640x480, 50 Hz setpoints); peak RSS "
          f"{rss:.0f} MB")


if __name__ == "__main__":
    main()
