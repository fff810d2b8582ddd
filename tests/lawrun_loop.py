"""An in-process closed loop of the daemon's own tick (``companion.daemon.lawrun``:
features in the compass-free or the autopilot's frame, observer, law, monitors, attitude
tracking) with the plant of ``sim_bridge.plant``, for tests that need the product's
controller against a heading error of the autopilot.

The autopilot's attitude estimate is biased as the emulator biases it
(``sim_bridge/emulator.py``: ``R_est = Rz(yaw_bias) R Ry(pitch_bias) Rx(roll_bias)``, a
heading error in the world frame plus a roll/pitch error); the frame's bearings are
re-expressed from their capture attitude with that estimate, and every input is rounded
to float32 as the daemon does. Time is driven by the loop (no clocks).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from companion.config import ControllerConfig
from companion.daemon import lawrun
from companion.daemon.failsafe import FailsafeParams
from companion.frames import R_WB_to_euler, rot_x, rot_y, rot_z
from companion.ibvs.features import bearings_from_points, derotate_bearings
from sim_bridge import plant
from sim_bridge.simulate import Scenario
from sim_bridge.wind import wind_at

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LoopResult:
    t_s: Array  # law ticks
    p_W_m: Array  # (K, 3) true position at the ticks
    heading_err_rad: Array  # (K,) the law's frame yaw - the true yaw
    failsafe: str | None
    fault: str | None

    def error_m(self, xi_star_W_m: Array) -> Array:
        return np.linalg.norm(self.p_W_m - np.asarray(xi_star_W_m), axis=1)


def session_params(controller: ControllerConfig, failsafe: FailsafeParams | None = None
                   ) -> lawrun.SessionParams:
    """The session parameters the tests fly: ``controller``, ``failsafe`` (default
    thresholds when None), attitude tracking on at 2 1/s with no integral, the link's
    0.2 s of ATTITUDE staleness."""
    return lawrun.SessionParams.from_config(controller, failsafe or FailsafeParams(), True,
                                            2.0, 0.0, 0.2)


def _noisy(p: Array, std: float, rng: np.random.Generator) -> Array:
    if std <= 0.0:
        return p
    q = p + std * rng.standard_normal(p.shape)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def fly(sc: Scenario, duration_s: float, yaw_bias_deg: float = 0.0,
        physics_rate_hz: float = 500.0, seed: int = 0) -> LoopResult:
    """Fly ``sc`` (its world, sensing and controller) for ``duration_s`` with the
    autopilot's heading ``yaw_bias_deg`` off (its roll/pitch bias from the sensing)."""
    w, c = sc.world, sc.controller
    sens = w.sensing
    rng = np.random.default_rng(seed)
    # the controller's hover thrust is off by the scenario's ratio (as in simulate.run)
    vp = replace(w.vehicle, thrust_scale=w.vehicle.thrust_scale
                 * (1.0 + sc.simulation.hover_thrust_error))
    b = np.radians(sens.attitude_bias_deg)
    R_yaw = rot_z(np.radians(yaw_bias_deg))
    R_rp = rot_y(float(b[1])) @ rot_x(float(b[0]))
    sp = session_params(c)
    marks = w.target.marks_W_m
    ps = plant.initial_state(np.asarray(w.initial.p_W_m, dtype=float), w.initial.R_WB,
                             np.asarray(w.initial.v_W_m_s), params=vp)
    dt = 1.0 / physics_rate_hz
    n = round(duration_s / dt)
    cam_every = max(1, round(physics_rate_hz / sens.camera_rate_hz))
    ctl_every = max(1, round(physics_rate_hz / c.rate_hz))
    lat = round(sens.camera_latency_s / dt)
    frames: list[tuple[int, int, Array, Array]] = []  # (release, capture) step, p, R_est
    latest: tuple[int, Array, Array] | None = None
    sess: lawrun.Session | None = None
    cmd = plant.PlantCommand(np.zeros(3), c.hover_thrust_N)
    ts, ps_, he = [], [], []
    fault = None
    for k in range(n + 1):
        t = k * dt
        R_est = R_yaw @ ps.R_WB @ R_rp
        if k % cam_every == 0:
            p_cap = _noisy(bearings_from_points(marks, ps.p_W_m, ps.R_WB),
                           sens.feature_noise_rad, rng)
            frames.append((k + lat, k, p_cap, R_est))
        while frames and frames[0][0] <= k:
            _, kc, pc, Rc = frames.pop(0)
            latest = (kc, pc, Rc)
        if k % ctl_every == 0 and latest is not None:
            gyro = (ps.omega_B_rad_s + np.asarray(sens.gyro_bias_rad_s)
                    + sens.gyro_noise_rad_s * rng.standard_normal(3))
            rpy = tuple(float(np.float32(v)) for v in R_WB_to_euler(R_est))
            om = tuple(float(np.float32(v)) for v in gyro)
            # the frame's age as the daemon gives it (a frame seen again keeps its
            # capture time: one noise sample per frame, companion.ibvs.fix_noise)
            t_s = lawrun.tick_time_s(t)
            age = float(lawrun.f32(t_s - latest[0] * dt))
            inp = lawrun.TickInput(t_s, rpy, om,  # type: ignore[arg-type]
                                   lawrun.f32(derotate_bearings(latest[1], latest[2], R_est)),
                                   0.5, sess is None, age)
            try:
                feats = lawrun.features(inp, sp, sess)
            except ValueError as exc:
                fault = f"t={t:.2f} s: {exc}"
                break
            if sess is None:
                sess = lawrun.start(sp, inp, feats)
            out, fault, sess = lawrun.step(sp, sess, inp, feats)
            if out is None:
                break
            sess, lc = lawrun.command(sp, sess, inp, out)
            cmd = plant.PlantCommand(lc.omega_sent_B_rad_s, float(out.setpoint.thrust_N))
            yaw_frame = R_WB_to_euler(out.state.R_WB)[2]
            yaw_true = R_WB_to_euler(ps.R_WB)[2]
            ts.append(t)
            ps_.append(ps.p_W_m.copy())
            he.append((yaw_frame - yaw_true + np.pi) % (2 * np.pi) - np.pi)
            if sess.fs.tripped is not None:
                break
        if k < n:
            ps = plant.step(ps, cmd, dt, vp, wind_at(t, w.wind))
    return LoopResult(np.asarray(ts), np.asarray(ps_), np.asarray(he),
                      sess.fs.tripped if sess is not None else None, fault)
