"""Emulator speed: physics rate, render + JPEG-encode time per frame, and the real-time
factor of `sim-bridge serve` with the camera on (640x480, 30 fps). Prints one line each.

    .venv/bin/python benchmarks/bench_emulator.py [--sim-s 20]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim_bridge import plant  # noqa: E402
from sim_bridge.emulator import Emulator  # noqa: E402
from sim_bridge.emulator_config import load_emulator  # noqa: E402
from sim_bridge.mjpeg import encode_jpeg  # noqa: E402
from sim_bridge.serve_camera import CameraSpec, Renderer  # noqa: E402
from sim_bridge.world_config import load_world  # noqa: E402


def physics(n: int = 5000) -> tuple[float, float]:
    cfg, doc = load_emulator(None)
    w = load_world(doc)
    s = plant.initial_state(w.initial.p_W_m, params=w.vehicle)
    cmd = plant.PlantCommand([0.0, 0.0, 0.0], plant.hover_thrust_N(w.vehicle))
    t0 = time.perf_counter()
    for _ in range(n):
        s = plant.step(s, cmd, 0.001, w.vehicle)
    plant_hz = n / (time.perf_counter() - t0)
    e = Emulator(w, cfg)
    t0 = time.perf_counter()
    for _ in range(n):
        e.step()
        e.frame_due()
    return plant_hz, n / (time.perf_counter() - t0)


def render(n: int = 60) -> tuple[float, float]:
    cfg, doc = load_emulator(None)
    w = load_world(doc)
    r = Renderer(CameraSpec(cfg.camera, tuple(map(tuple, w.target.marks_W_m.tolist())),
                            tuple(w.target.normal_W.tolist())))
    e = Emulator(w, cfg)
    e.step()
    job = e.frame_due()
    assert job is not None
    t_r = t_e = 0.0
    for _ in range(n):
        t0 = time.perf_counter()
        img = r.image(job)
        t1 = time.perf_counter()
        encode_jpeg(img, cfg.camera.jpeg_quality)
        t_e += time.perf_counter() - t1
        t_r += t1 - t0
    return t_r / n * 1e3, t_e / n * 1e3


def serve_rtf(sim_s: float) -> dict[str, object]:
    cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", "--speed", "0", "--duration",
           str(sim_s), "--url", "udpout:127.0.0.1:47999", "--mjpeg-port", "0"]
    out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600).stdout
    for line in out.splitlines():
        if line.startswith("sim-bridge serve STATUS "):
            return json.loads(line.split(" ", 3)[3])
    raise RuntimeError(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-s", type=float, default=20.0)
    a = ap.parse_args()
    plant_hz, emu_hz = physics()
    print(f"physics: plant.step (pid rate loop) {plant_hz:,.0f} steps/s "
          f"({plant_hz / 1000:.1f}x real time at 1 kHz); emulator step incl. autopilot "
          f"{emu_hz:,.0f} steps/s ({emu_hz / 1000:.1f}x)")
    r_ms, e_ms = render()
    print(f"camera 640x480: render {r_ms:.2f} ms + JPEG encode {e_ms:.2f} ms per frame")
    st = serve_rtf(a.sim_s)
    c = st["counters"]
    print(f"serve --speed 0 with camera 640x480@30fps: {st['t_s']} s simulated in "
          f"{st['wall_s']} s wall = real-time factor {st['real_time_factor']}x "
          f"(frames {c['camera_frames']}, skipped {c['camera_frames_skipped_overload']}, "
          f"camera process {st['camera_render_ms_mean']} ms/frame)")


if __name__ == "__main__":
    main()
