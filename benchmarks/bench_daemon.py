"""Daemon performance in a real-time loopback (`sim-bridge serve --speed 1`, PX4, camera
30 fps 640x480 MJPEG, dots) and `companion run --engage`: prints the end-to-end latency
(frame received -> first SET_ATTITUDE_TARGET computed from it, on the wire), the vision
time per frame (JPEG decode excluded: detection + bearings), the daemon's CPU (% of one
core) per thread (/proc/PID/task) and peak RSS; then where the time goes: the message
rates of the flight's tlog (autopilot -> daemon, and the daemon's own log records) times
each item's cost measured here afterwards (pymavlink decode and pack per message type,
JPEG decode, detection with tracking, the daemon's whole law tick), against the measured
total. Bound (issue 14, before the runs): <= 10 % of one core at 30 fps.

    .venv/bin/python benchmarks/bench_daemon.py [--servo-s 20]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from collections import Counter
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


def _thread_cpu_s(pid: int) -> dict[int, float]:
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            f = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    return out


def _us(fn, n: int = 2000) -> float:
    """Median of 5 repeats of ``n`` calls, us per call."""
    return 1e6 * statistics.median(timeit.repeat(fn, number=n, repeat=5)) / n


def _rates(tlog: Path, own_component: int
           ) -> tuple[dict[str, float], dict[str, float], dict[str, object]]:
    """Messages per second by type in the tlog, from the autopilot and the daemon's own,
    and one message of each type (for the cost of its decode / pack); one pass."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    inbound: Counter[str] = Counter()
    own: Counter[str] = Counter()
    first: dict[str, object] = {}
    t0 = t1 = None
    while (x := m.recv_match()) is not None:
        t = getattr(x, "_timestamp", None)
        t0, t1 = t0 if t0 is not None else t, t
        (own if x.get_srcComponent() == own_component else inbound)[x.get_type()] += 1
        first.setdefault(x.get_type(), x)
    dur = max((t1 or 0.0) - (t0 or 0.0), 1e-9)
    return ({k: v / dur for k, v in inbound.items()}, {k: v / dur for k, v in own.items()},
            first)


def _breakdown(tlog: Path, total_pct: float) -> None:
    """Rate x cost per item, against the measured total."""
    import cv2
    import numpy as np
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from benchmarks.bench_law_step import bench_tick
    from companion.frames import R_BC_FORWARD
    from companion.vision.calibration import load_calibration
    from companion.vision.detect import detect_dots
    from sim_bridge.mjpeg import encode_jpeg
    from sim_bridge.render import DotTarget, render_dots

    inbound, own, m = _rates(tlog, 191)
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mav.MAVLink(None)
    rows = []
    for kind, rates in (("decode", inbound), ("pack", own)):
        for name, rate in sorted(rates.items(), key=lambda kv: -kv[1]):
            msg = m.get(name)
            if msg is None or rate < 0.5:
                continue
            buf = bytes(msg.get_msgbuf())
            if kind == "decode":
                cost = _us(lambda b=buf: dec.decode(bytearray(b)))
            else:
                cost = _us(lambda x=msg: x.pack(enc))
            rows.append((f"MAVLink {kind} {name}", rate, cost))
    n_in = sum(inbound.values())
    rows.append((f"MAVLink receive path per message (MavlinkLink.recv over UDP, "
                 f"{n_in:.0f}/s of all types)", n_in, _recv_path_us()))
    calib = load_calibration(ROOT / "configs/cameras/sim_640x480.yaml")
    dots = DotTarget.square([3.0, 0.0, 0.0], 0.5, 0.04, [-1.0, 0, 0], [0, 0, -1.0])
    img = render_dots(dots, calib, R_BC_FORWARD, np.array([0.2, 0.1, -0.1]), np.eye(3),
                      noise_sigma=2.0, rng=1).image
    jpg = np.frombuffer(encode_jpeg(img, 85), np.uint8)
    gray = cv2.imdecode(jpg, cv2.IMREAD_GRAYSCALE)
    first = detect_dots(gray, 4)
    rows.append(("JPEG decode (grey)", 30.0, _us(lambda: cv2.imdecode(jpg, 0), 300)))
    rows.append(("detection, tracking window", 30.0,
                 _us(lambda: detect_dots(gray, 4, previous=first), 300)))
    tick_us, _ = bench_tick("target", n=600)
    rows.append(("law tick (lawrun: heading fix, features, step, command)", 50.0, tick_us))
    print(f"\nwhere the time goes (rate x cost measured here; total measured "
          f"{total_pct:.1f} % of one core):")
    acc = 0.0
    for name, rate, cost in sorted(rows, key=lambda r: -r[1] * r[2]):
        pct = rate * cost * 1e-4
        acc += pct
        if pct >= 0.05:
            print(f"  {name:58s} {rate:7.1f} /s x {cost:7.1f} us = {pct:5.2f} %")
    print(f"  {'accounted':58s} {'':25s}{acc:6.2f} %; the rest ({total_pct - acc:.1f} %): "
          "the loop's own Python (dispatch, monitors, clocks, queues), socket calls, "
          "threads")


def _recv_path_us(n: int = 2000) -> float:
    """The daemon's receive path per message (``MavlinkLink.recv``: the socket read,
    pymavlink's parse and decode, the source check; no tlog): ``n`` ATTITUDE messages
    queued on a loopback UDP socket, drained; us per message (the third of three drains:
    the dialect's first use imports it)."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from companion.link.mavlink_io import MavlinkLink

    link = MavlinkLink("udpin:127.0.0.1:0")
    link.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    addr = link.conn.port.getsockname()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    us = []
    for _ in range(3):
        for i in range(n):
            tx.sendto(mav.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(enc),
                      addr)
        time.sleep(0.2)
        t0, k = time.perf_counter(), 0
        while link.recv() is not None:
            k += 1
        us.append(1e6 * (time.perf_counter() - t0) / max(k, 1))
    tx.close()
    link.close()
    return us[-1]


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
        th0 = _thread_cpu_s(d.pid)
        th1 = th0
        while d.poll() is None:
            try:
                rss = max(rss, _rss_mb(d.pid))
                c1, t1 = process_cpu_s(d.pid), time.monotonic()
                th1 = {**th1, **_thread_cpu_s(d.pid)}  # a thread's last reading
            except (FileNotFoundError, ProcessLookupError):
                break
            time.sleep(0.5)
        out = d.communicate()[0]
    finally:
        serve.stop(10.0)
    print(next((x for x in out.splitlines() if "latency frame received" in x), out[-2000:]))
    total = 100.0 * (c1 - c0) / (t1 - t0)
    print(f"daemon CPU {total:.1f} % of one core over {t1 - t0:.1f} s (servoing, 30 fps "
          f"640x480, 50 Hz setpoints; bound <= 10 %: {'PASS' if total <= 10.0 else 'FAIL'});"
          f" peak RSS {rss:.0f} MB")
    per = sorted(((100.0 * (c - th0.get(tid, 0.0)) / (t1 - t0), tid) for tid, c in th1.items()),
                 reverse=True)
    print("  per thread: " + ", ".join(
        f"{'main loop' if tid == d.pid else f'thread {tid}'} {pct:.1f} %"
        for pct, tid in per if pct >= 0.1))
    _breakdown(tmp / "c.tlog", total)


if __name__ == "__main__":
    main()
