"""Emulator speed: physics rate, render + JPEG-encode time per frame, the real-time
factor of `sim-bridge serve --speed 0` with the camera on (640x480, 30 fps; target
>= 20x) and the wall time of a 60 s flight at `--speed 10` (target <= ~8 s, process
start included). Prints one line each.

    .venv/bin/python benchmarks/bench_emulator.py [--sim-s 20] [--paced-s 60]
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
    r = Renderer(CameraSpec.of(cfg.camera, w.target))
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


def serve_rtf(sim_s: float, speed: float = 0.0) -> tuple[dict[str, object], float]:
    """STATUS of one `serve` run with the camera on, and its process wall time [s]."""
    cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", "--speed", str(speed),
           "--duration", str(sim_s), "--url", "udpout:127.0.0.1:47999", "--mjpeg-port", "0"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600).stdout
    wall = time.perf_counter() - t0
    for line in out.splitlines():
        if line.startswith("sim-bridge serve STATUS "):
            return json.loads(line.split(" ", 3)[3]), wall
    raise RuntimeError(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-s", type=float, default=20.0)
    ap.add_argument("--paced-s", type=float, default=60.0)
    a = ap.parse_args()
    compiled = plant.compile_kernels()
    plant_hz, emu_hz = physics()
    print(f"physics ({'numba-compiled' if compiled else 'pure-Python'} kernels): "
          f"plant.step (pid rate loop) {plant_hz:,.0f} steps/s "
          f"({plant_hz / 1000:.1f}x real time at 1 kHz); emulator step incl. autopilot "
          f"{emu_hz:,.0f} steps/s ({emu_hz / 1000:.1f}x)")
    r_ms, e_ms = render()
    print(f"camera 640x480: render {r_ms:.2f} ms + JPEG encode {e_ms:.2f} ms per frame")
    st, _ = serve_rtf(a.sim_s)
    c = st["counters"]
    print(f"serve --speed 0 with camera 640x480@30fps: {st['t_s']} s simulated in "
          f"{st['wall_s']} s wall = real-time factor {st['real_time_factor']}x "
          f"(frames {c['camera_frames']}, skipped {c['camera_frames_skipped_overload']}, "
          f"camera process {st['camera_render_ms_mean']} ms/frame)")
    st, wall = serve_rtf(a.paced_s, speed=10.0)
    c = st["counters"]
    print(f"serve --speed 10 with camera: {st['t_s']} s simulated in {st['wall_s']} s loop "
          f"wall, {wall:.2f} s process wall (start-up included; ideal "
          f"{a.paced_s / 10.0:.1f} s), real-time factor {st['real_time_factor']}x "
          f"(frames {c['camera_frames']}, skipped {c['camera_frames_skipped_overload']})")


if __name__ == "__main__":
    main()
