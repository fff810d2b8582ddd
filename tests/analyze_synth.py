"""A synthetic daemon tlog for the analyze tests, encoded with pymavlink exactly as the
daemon's contract says (docs/daemon_log_format.md, companion.daemon.logmsgs): the
``ibvs`` DEBUG_FLOAT_ARRAY vector per law tick, the NAMED_VALUE_FLOAT values, STATUSTEXT
transitions (MAVLink 2 chunked when long), plus the autopilot's HEARTBEAT / ATTITUDE and
the daemon's SET_ATTITUDE_TARGET stream.

Scenario (times since the first record): phases WAIT_LINK 0, WAIT_TARGET 0.5, READY 1.0,
PRESTREAM 1.5, ENGAGING 2.7, SERVO 3.0 .. 13.0 (law at 50 Hz), then FAILSAFE. The image
error is ``delta1(t) = D0 exp(-(t - 3) / TAU)``, a^ goes 1 -> 0.8, rho^ 0.5 -> 0.6
linearly, latency 40 + 10 sin(2 pi t) ms.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.daemon import logmsgs
from companion.daemon.logmsgs import IBVS_LAYOUT

T0_US = 1_750_000_000_000_000
BOOT_S = 100.0  # autopilot clock = log time + BOOT_S
D0 = np.array([0.3, -0.2, 0.1])
TAU_S = 1.5
T_SERVO_S, T_FAILSAFE_S = 3.0, 13.0
LAW_HZ = 50.0
FAILSAFE_REASON = "target lost for 0.52 s > target_lost_max_s 0.5 s (mark 0 not detected)"
PHASES = ((0.0, 0), (0.5, 1), (1.0, 2), (1.5, 3), (2.7, 4), (T_SERVO_S, 5), (T_FAILSAFE_S, 6))
REASONS = {1: "link up", 2: "target in view, hover throttle 0.365", 3: "engage (--engage)",
           4: "pre-stream 1.2 s done", 5: "OFFBOARD granted", 6: FAILSAFE_REASON}
T_END_S = 14.0
_IDX = {name: (i, n) for name, i, n in IBVS_LAYOUT}


def _vector(t: float) -> list[float]:
    v = np.zeros(58)
    x = (t - T_SERVO_S) / (T_FAILSAFE_S - T_SERVO_S)

    def put(name: str, val: object) -> None:
        i, n = _IDX[name]
        v[i:i + n] = val

    put("delta1", D0 * math.exp(-(t - T_SERVO_S) / TAU_S))
    put("W_hat", [0.1 * t, -0.2, 0.05])
    put("F_hat", [0.0, 0.0, -9.81 + 0.01 * t])
    put("a_hat", 1.0 - 0.2 * x)
    put("rho_hat", 0.5 + 0.1 * x)
    put("T_N", 49.0)
    put("throttle", 0.37)
    put("latency_s", (40.0 + 10.0 * math.sin(2 * math.pi * t)) * 1e-3)
    put("phase", 5)
    return v.tolist()


def write_daemon_tlog(path: Path, with_vector: bool = True, speed: float = 1.0) -> None:
    """``speed``: the autopilot clock ran ``speed`` x the logger's (a SITL speed-up): the
    record times are the scenario's times / speed, the stamps in the messages unchanged."""
    ap = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    dm = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    recs: list[tuple[float, bytes]] = []

    def phase_at(t: float) -> int:
        return [p for s, p in PHASES if s <= t + 1e-9][-1]

    for k in range(int(T_END_S)):  # autopilot heartbeat 1 Hz: OFFBOARD while servoing
        t = float(k) + 0.001
        main, sub = (6, 0) if T_SERVO_S <= t < T_FAILSAFE_S + 0.3 else (4, 3)
        recs.append((t, mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 1 | 128, main << 16 | sub << 24,
            4, 3).pack(ap)))
    for k in range(int(T_END_S * LAW_HZ)):
        t = k / LAW_HZ
        recs.append((t + 0.004, mav.MAVLink_attitude_message(
            int((t + BOOT_S) * 1e3), 0.01, -0.02, 0.5, 0.0, 0.0, 0.0).pack(ap)))
        ph = phase_at(t)
        recs.append((t + 0.008, logmsgs.nvf(t + BOOT_S, "state", float(ph)).pack(dm)))
        if ph in (3, 4, 5):
            recs.append((t + 0.009, mav.MAVLink_set_attitude_target_message(
                int((t + BOOT_S) * 1e3), 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.37).pack(dm)))
        if ph == 5:
            if with_vector:
                recs.append((t + 0.010, mav.MAVLink_debug_float_array_message(
                    int((t + BOOT_S) * 1e6), b"ibvs", 1, _vector(t)).pack(dm)))
            v = _vector(t)
            for name, val in (("img_err", float(np.linalg.norm(v[6:9]))), ("a_hat", v[39]),
                              ("rho_hat", v[40]), ("T_N", v[41]), ("thr", v[50]),
                              ("lat_ms", 1e3 * v[51])):
                recs.append((t + 0.011, logmsgs.nvf(t + BOOT_S, name, val).pack(dm)))
    for k, (t, ph) in enumerate(PHASES[1:], start=1):
        src = mav_phase_name(PHASES[k - 1][1])
        text = f"companion: t={t + BOOT_S:.2f} {src} -> {mav_phase_name(ph)}: {REASONS[ph]}"
        for m in logmsgs.statustexts(text, 4 if ph == 6 else 6, 100 + k):
            recs.append((t + 0.012, m.pack(dm)))
    recs.append((1.6, logmsgs.nvf(1.6 + BOOT_S, "hover_thr", 0.365).pack(dm)))
    recs.sort(key=lambda r: r[0])
    with open(path, "wb") as f:
        for t, pkt in recs:
            f.write(struct.pack(">Q", T0_US + round(t / speed * 1e6)) + pkt)


def mav_phase_name(p: int) -> str:
    from companion.daemon.states import Phase

    return Phase(p).name


def expected_t_converge_s(frac: float = 0.05) -> float:
    k = math.ceil(TAU_S * math.log(1.0 / frac) * LAW_HZ)
    return k / LAW_HZ
