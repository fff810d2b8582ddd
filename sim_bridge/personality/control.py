"""The emulated autopilot's outer loops: :class:`ControlDemand` -> (rate setpoint, throttle).

Pure numpy with explicit ``dt_s`` (no clocks). The rate loop itself, the mixer and the
motors are the plant's (:mod:`sim_bridge.plant`); this module is what sits above them in
PX4 / ArduCopter:

- attitude P controller on the quaternion error (PX4 ``MC_ROLL_P``/``MC_YAW_P`` style),
  giving body-rate setpoints, limited like ``MC_ROLLRATE_MAX``;
- vertical velocity PI and altitude P (``MPC_Z_*`` / ``PSC_*`` style), feeding forward
  the autopilot's *belief* of the hover throttle (the reported ``MPC_THR_HOVER`` /
  ``MOT_THST_HOVER``), so the integrator has to absorb the mismatch with the true hover,
  as on a real vehicle;
- horizontal position hold (Hold / Loiter / Brake) through tilt, limited to
  ``max_tilt_rad``.

It works on what the autopilot's estimator reports (:class:`VehicleView`), not truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.frames import R_WB_to_euler, euler_to_R_WB, quat_wxyz_to_R, rot_z
from sim_bridge.personality.common import GRAVITY_M_S2, ControlDemand, Vec3, VehicleView


@dataclass(frozen=True)
class LoopGains:
    att_p_rp: float = 6.5
    att_p_yaw: float = 2.8
    max_rate_rp_rad_s: float = math.radians(220.0)
    max_rate_yaw_rad_s: float = math.radians(200.0)
    z_p: float = 1.0
    vz_p: float = 4.0
    vz_i: float = 2.0
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 1.5
    accel_z_max_m_s2: float = 2.5  # climb-rate demand slew (ArduCopter PILOT_ACCEL_Z)
    pos_p: float = 0.95
    vel_p: float = 1.8
    max_speed_m_s: float = 2.0
    max_tilt_rad: float = math.radians(25.0)
    throttle_min: float = 0.05
    throttle_max: float = 1.0


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def attitude_rates(R_WB: np.ndarray, R_sp_WB: np.ndarray, g: LoopGains) -> Vec3:
    """Body-rate setpoint: P on the rotation vector of ``R_WB^T R_sp`` (body frame)."""
    r = (R_WB.T @ R_sp_WB).ravel().tolist()  # body-frame rotation current -> desired
    c = _clip(0.5 * (r[0] + r[4] + r[8] - 1.0), -1.0, 1.0)
    th = math.acos(c)
    v0, v1, v2 = r[7] - r[5], r[2] - r[6], r[3] - r[1]
    k = 0.5 if th < 1e-6 else th / (2.0 * math.sin(th)) if th < math.pi - 1e-6 else 0.0
    lrp, ly = g.max_rate_rp_rad_s, g.max_rate_yaw_rad_s
    return np.array([_clip(g.att_p_rp * k * v0, -lrp, lrp), _clip(g.att_p_rp * k * v1, -lrp, lrp),
                     _clip(g.att_p_yaw * k * v2, -ly, ly)])


class OuterLoops:
    """Outer loops with their integrator/slew state; ``command`` is called every step."""

    def __init__(self, hover_throttle_belief: float, gains: LoopGains | None = None) -> None:
        if not 0.05 < hover_throttle_belief < 0.95:
            raise ValueError(f"hover throttle {hover_throttle_belief!r} not in (0.05, 0.95)")
        self.hover = hover_throttle_belief
        self.g = gains or LoopGains()
        self.integ = 0.0  # vertical-acceleration integrator [m/s^2]
        self.vz_sp_up = 0.0  # slewed climb-rate setpoint
        self.last_throttle = hover_throttle_belief
        self._vkind = ""
        #: the attitude setpoint of the last step: a wxyz quaternion or a rotation matrix
        #: (converted only when reported); None after a rate demand
        self.last_att_sp: tuple[float, ...] | np.ndarray | None = None

    def _vertical(self, d: ControlDemand, view: VehicleView, dt_s: float) -> float:
        kind = ("throttle" if d.throttle is not None else
                "climb" if d.climb_rate_m_s is not None else "alt")
        if kind != self._vkind:  # bumpless: start the PI where the throttle is now
            cos_tilt = max(float(view.R_WB_est[2, 2]), 0.5)
            self.integ = (self.last_throttle * cos_tilt / self.hover - 1.0) * GRAVITY_M_S2
            self.vz_sp_up = -float(view.v_W_m_s[2])
            self._vkind = kind
        if d.throttle is not None:
            return d.throttle
        g = self.g
        vz_up = -float(view.v_W_m_s[2])
        if d.climb_rate_m_s is not None:  # a demanded rate: the mode has limited it
            target = _clip(d.climb_rate_m_s, -g.max_climb_m_s, g.max_climb_m_s)
        else:
            z_hold = d.hold_z_W_m if d.hold_z_W_m is not None else float(view.p_W_m[2])
            target = _clip(g.z_p * (float(view.p_W_m[2]) - z_hold), -g.max_descent_m_s,
                           g.max_climb_m_s)
        step = g.accel_z_max_m_s2 * dt_s
        self.vz_sp_up += _clip(target - self.vz_sp_up, -step, step)
        err = self.vz_sp_up - vz_up
        self.integ = _clip(self.integ + g.vz_i * err * dt_s, -6.0, 6.0)
        cos_tilt = max(float(view.R_WB_est[2, 2]), 0.5)
        a_up = g.vz_p * err + self.integ
        return self.hover * (1.0 + a_up / GRAVITY_M_S2) / cos_tilt

    def _level_R(self, d: ControlDemand, view: VehicleView) -> np.ndarray:
        yaw = d.yaw_rad if d.yaw_rad is not None else R_WB_to_euler(view.R_WB_est)[2]
        if d.kind != "hold_position" or d.hold_p_W_m is None:
            return rot_z(yaw)
        g = self.g
        px, py = float(view.p_W_m[0]), float(view.p_W_m[1])
        vx_sp, vy_sp = g.pos_p * (d.hold_p_W_m[0] - px), g.pos_p * (d.hold_p_W_m[1] - py)
        n = math.hypot(vx_sp, vy_sp)
        if n > g.max_speed_m_s:
            vx_sp, vy_sp = vx_sp * g.max_speed_m_s / n, vy_sp * g.max_speed_m_s / n
        ax = g.vel_p * (vx_sp - float(view.v_W_m_s[0]))
        ay = g.vel_p * (vy_sp - float(view.v_W_m_s[1]))
        c, s = math.cos(yaw), math.sin(yaw)
        a_fwd, a_right = c * ax + s * ay, -s * ax + c * ay
        lim = g.max_tilt_rad
        pitch = _clip(-math.atan2(a_fwd, GRAVITY_M_S2), -lim, lim)
        roll = _clip(math.atan2(a_right, GRAVITY_M_S2), -lim, lim)
        return euler_to_R_WB(roll, pitch, yaw)

    def command(self, d: ControlDemand, view: VehicleView, dt_s: float) -> tuple[Vec3, float]:
        """(body-rate setpoint [rad/s], collective throttle 0..1) for this step."""
        if d.kind == "idle":
            self.last_throttle = 0.0
            self._vkind = ""
            self.last_att_sp = None
            return np.zeros(3), 0.0
        if d.kind == "rates":
            w = np.asarray(d.omega_B_rad_s, dtype=float)
            self.last_att_sp = None
        elif d.kind == "attitude" and d.q_sp_wxyz is not None:
            w = attitude_rates(view.R_WB_est, quat_wxyz_to_R(np.asarray(d.q_sp_wxyz)), self.g)
            w = w + np.asarray(d.omega_B_rad_s, dtype=float)
            self.last_att_sp = d.q_sp_wxyz
        else:  # level / hold_position
            R_sp = self._level_R(d, view)
            w = attitude_rates(view.R_WB_est, R_sp, self.g)
            self.last_att_sp = R_sp
        thr = _clip(float(self._vertical(d, view, dt_s)), 0.0, self.g.throttle_max)
        if d.throttle is None and not view.landed:
            thr = max(thr, self.g.throttle_min)
        self.last_throttle = thr
        return w, thr
