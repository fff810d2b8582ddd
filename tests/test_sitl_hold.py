"""sitl-fly's GUIDED_NOGPS hold law (pure) and the daemon-log tail (sim_bridge.sitl_hold)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.frames import euler_to_R_WB
from sim_bridge.sitl_hold import G_M_S2, DaemonLog, attitude_hold, line_time_s

Z3 = np.zeros(3)


def test_hold_directions() -> None:
    # at the target, still: level, the hover throttle
    c = attitude_hold(Z3, Z3, Z3, 0.0, 0.4, 0.0, 0.02)
    assert abs(c.roll_rad) < 1e-12 and abs(c.pitch_rad) < 1e-12 and abs(c.throttle - 0.4) < 1e-12
    # target 1 m ahead (north, heading north): nose down by atan(kp / g) (kp = 1)
    c = attitude_hold(Z3, Z3, np.array([1.0, 0, 0]), 0.0, 0.4, 0.0, 0.02)
    assert abs(c.pitch_rad + math.atan(1.0 / G_M_S2)) < 1e-9 and abs(c.roll_rad) < 1e-12
    # the same target with heading east: it is to the left -> roll left
    c = attitude_hold(Z3, Z3, np.array([1.0, 0, 0]), math.pi / 2, 0.4, 0.0, 0.02)
    assert c.roll_rad < -0.09 and abs(c.pitch_rad) < 1e-9
    # 1 m above: more throttle, by (g + kp) / g
    c = attitude_hold(Z3, Z3, np.array([0, 0, -1.0]), 0.0, 0.4, 0.0, 0.0)
    assert abs(c.throttle - 0.4 * (G_M_S2 + 1.0) / G_M_S2) < 1e-9
    # a huge error: tilt and throttle clipped
    c = attitude_hold(Z3, Z3, np.array([100.0, 100, -100]), 0.0, 0.4, 0.0, 0.02)
    assert abs(c.roll_rad) <= 0.3 and abs(c.pitch_rad) <= 0.3 and c.throttle <= 0.8


def test_hold_converges_on_a_lagging_point_mass() -> None:
    """A point mass whose attitude follows the command with a 0.15 s lag and whose true
    hover throttle is 10 % above the hold's estimate: within 5 cm of the target after
    15 s from 0.8 m off (the integral takes the throttle error)."""
    p, v = np.array([0.5, -0.5, 0.4]), Z3.copy()
    roll = pitch = 0.0
    integ, dt = 0.0, 0.02
    hover_true, hover_est = 0.40, 0.40 / 1.1
    for _ in range(int(15.0 / dt)):
        c = attitude_hold(p, v, Z3, 0.0, hover_est, integ, dt)
        integ = c.integral_m_s
        roll += (c.roll_rad - roll) * dt / 0.15
        pitch += (c.pitch_rad - pitch) * dt / 0.15
        thrust = c.throttle / hover_true * G_M_S2
        a = euler_to_R_WB(roll, pitch, 0.0) @ np.array([0, 0, -thrust]) + [0, 0, G_M_S2]
        v = v + a * dt
        p = p + v * dt
    assert float(np.linalg.norm(p)) < 0.05, p


def test_daemon_log_tail(tmp_path: Path) -> None:
    f = tmp_path / "d.txt"
    log = DaemonLog(f)
    assert not log.said("-> SERVO")  # no file yet
    f.write_text("companion: t=61.36 WAIT_TARGET -> SERVO: engage\n")
    assert log.said("-> SERVO")
    with open(f, "a") as fh:
        fh.write("companion: t=181.38 requested HOLD\n")
    assert line_time_s(log.line_with("requested HOLD")) == 181.38
    assert line_time_s(None) is None and line_time_s("companion: no time") is None
