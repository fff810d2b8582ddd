"""`companion latency` against the emulator held by hand (the ``hand_held`` fault, 6 deg)
with its camera 20, 80 and 150 ms late (`sim-bridge serve`, real time, PX4 flavour,
MJPEG over HTTP, whose headers the measurement does not use): the measured latency
against the configured one. Bound (issue 14's "measured, not assumed", written before
the runs): within 10 ms, the configured latency plus the loopback's encode and transport.

    .venv/bin/python benchmarks/bench_latency.py [--duration 12]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_bridge.serve_process import child_env, link_urls, start_serve  # noqa: E402
from tests.daemon_harness import BIN, serve_config  # noqa: E402


def measure(latency_s: float, duration_s: float) -> str:
    with tempfile.TemporaryDirectory(prefix="bench_latency_") as d:
        tmp = Path(d)
        s_url, d_url = link_urls("px4")
        cfg = serve_config(tmp, "px4", [{"kind": "hand_held", "start_s": 0.0,
                                         "amplitude_deg": 6.0}],
                           extra={"sensing": {"camera_latency_s": latency_s}})
        serve = start_serve([str(cfg), "--url", s_url, "--mjpeg-port", "0"],
                            ready_timeout_s=30.0)
        try:
            r = subprocess.run([str(BIN / "companion"), "latency",
                                str(ROOT / "configs/daemon/emulator_px4.yaml"), "--mavlink",
                                d_url, "--camera", serve.camera_url, "--duration",
                                str(duration_s)], capture_output=True, text=True,
                               env=child_env(), timeout=duration_s + 120.0)
        finally:
            serve.stop(10.0)
    line = next((x for x in r.stdout.splitlines() if "camera latency" in x), "")
    got = re.search(r": ([\d.]+) ms over", line)
    if got is None:
        return f"configured {1e3 * latency_s:5.0f} ms: no measurement (exit {r.returncode}): " \
            f"{r.stdout.strip().splitlines()[-1:] }"
    ms = float(got.group(1))
    ok = abs(ms - 1e3 * latency_s) <= 10.0
    return (f"configured {1e3 * latency_s:5.0f} ms: measured {ms:6.1f} ms "
            f"({ms - 1e3 * latency_s:+.1f}; bound +-10 ms: {'PASS' if ok else 'FAIL'}); "
            f"{line.split('frame pairs; ')[-1]}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=12.0)
    a = ap.parse_args()
    for lat in (0.02, 0.08, 0.15):
        print(measure(lat, a.duration), flush=True)


if __name__ == "__main__":
    main()
