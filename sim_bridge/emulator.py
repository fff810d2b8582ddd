"""The emulated vehicle without its sockets: plant + autopilot personality + outer loops +
faults + camera schedule, advanced one physics step at a time (no I/O, no clocks).

:class:`Emulator` is what ``sim-bridge serve`` (:mod:`sim_bridge.serve`) drives: it feeds
decoded MAVLink messages to :meth:`Emulator.handle`, calls :meth:`Emulator.step` once per
physics step (``sensing.physics_rate_hz``, >= 1 kHz by default) and sends what they
return; :meth:`Emulator.frame_due` says when a camera frame is captured. Everything is in
simulated time ``t_s`` (seconds since boot, the MAVLink ``time_boot``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from companion.frames import (
    R_to_quat_wxyz,
    R_WB_to_euler,
    euler_to_R_WB,
    exp_so3,
    log_so3,
    rot_x,
    rot_y,
    rot_z,
)
from sim_bridge import plant
from sim_bridge.emulator_config import EmulatorConfig
from sim_bridge.faults import NO_FAULTS, ActiveFaults
from sim_bridge.frame_timing import FrameTiming
from sim_bridge.gauss_markov import GaussMarkov
from sim_bridge.personality.ardupilot import ArduCopterPersonality
from sim_bridge.personality.base import M, Personality, is_landed
from sim_bridge.personality.common import IDLE, ControlDemand, Msg, VehicleView
from sim_bridge.personality.control import OuterLoops
from sim_bridge.personality.px4 import Px4Personality
from sim_bridge.truth_stream import TruthStream
from sim_bridge.wind import wind_at
from sim_bridge.world_config import WorldConfig

CONTROL_RATE_HZ = 250.0  # attitude / position loops (PX4 mc_att_control rate)
HOME = {"px4": (47.397742, 8.545594, 488.0), "ardupilot": (-35.363261, 149.165230, 584.0)}
GROUND_Z_W_M = 0.0


@dataclass(frozen=True)
class FrameJob:
    """One camera capture: the true pose at mid-exposure and what faults do to it."""

    seq: int
    t_capture_s: float
    t_publish_s: float
    p_W_m: tuple[float, float, float]
    R_WB: tuple[float, ...]  # row-major 3x3
    v_W_m_s: tuple[float, float, float]
    omega_B_rad_s: tuple[float, float, float]
    drop: bool
    freeze: bool
    hidden_marks: frozenset[int]
    out_of_view: bool
    freeze_repeat: bool = False  # frozen: the previous frame's seq / time are re-sent too

    @property
    def time_usec(self) -> int:
        return round(self.t_capture_s * 1e6)


def make_personality(cfg: EmulatorConfig, view0: VehicleView) -> Personality:
    a = cfg.autopilot
    kw = dict(start_mode=cfg.start_mode, armed=a.start_armed,
              hover_reported=a.hover_throttle_reported, params=a.params,
              stream_rates_hz=a.stream_rates_hz, max_rate_rad_s=a.max_rate_rad_s, view0=view0,
              strict_params=a.strict_params)
    if a.flavour == "px4":
        return Px4Personality(a.system_id, a.component_id, boot_s=cfg.boot_s,  # type: ignore[arg-type]
                              strict_offboard_entry=a.strict_offboard_entry,
                              strict_setpoints=a.strict_setpoints, **kw)
    return ArduCopterPersonality(a.system_id, a.component_id, **kw)  # type: ignore[arg-type]


class Emulator:
    """See the module docstring."""

    def __init__(self, world: WorldConfig, cfg: EmulatorConfig) -> None:
        plant.compile_kernels()  # load the compiled plant now, not inside the first step
        self.world = world
        self.cfg = cfg
        self.flavour = cfg.autopilot.flavour
        self.base_params = world.vehicle
        self.dt_s = world.sensing.physics_dt_s
        ini = world.initial
        self.state = plant.initial_state(ini.p_W_m, R_WB=ini.R_WB, v_W_m_s=ini.v_W_m_s,
                                         params=world.vehicle)
        self.rng = np.random.default_rng(cfg.faults.seed)
        self.att_bias_rad = np.radians(world.sensing.attitude_bias_deg)
        self.home = cfg.autopilot.home_lat_lon_alt or HOME[self.flavour]
        self.faults: ActiveFaults = cfg.faults.at(0.0)
        self.vparams = self._scaled_vehicle()  # a thrust_scale fault active from t = 0
        self._fault_changes = list(cfg.faults.change_times())
        self._pilot_switches = sorted((e.start_s, e.mode) for e in cfg.faults.events
                                      if e.kind == "pilot_mode")
        self._fault_ramps = cfg.faults.has_ramps
        self.wind_W_m_s = self._wind(0.0)
        self.rc_throttle_us = cfg.rc_throttle_us  # None: no RC receiver
        # sensing.rate_error_*: the autopilot's rate estimate wanders (its own stream)
        self._rate_err = GaussMarkov(np.asarray(world.sensing.rate_error_std_rad_s),
                                     world.sensing.rate_error_tau_s, self.dt_s,
                                     cfg.faults.seed, 4)
        self._e_rate = self._rate_err.x.copy()
        self._sensor_errors()
        self.throttle = plant.thrust_to_throttle(plant.hover_thrust_N(self.vparams),
                                                 self.vparams)
        self._view: VehicleView | None = None
        self.personality = make_personality(cfg, self.view())
        self.truth = TruthStream(self.flavour, cfg.autopilot.system_id,  # SIM_STATE / HIL_..
                                 cfg.autopilot.component_id, self.home)
        if not self.personality.armed:
            self.throttle = 0.0
        self.loops = OuterLoops(self.personality.hover_throttle_belief)
        self.loops.last_throttle = self.throttle
        self.demand: ControlDemand = IDLE
        self.omega_sp = np.zeros(3)
        self.cmd = plant.PlantCommand(np.zeros(3), plant.throttle_to_thrust_N(
            self.throttle, world.vehicle))
        self.next_control_s = 0.0
        self.camera_period_s = 1.0 / world.sensing.camera_rate_hz
        # latency, its jitter and the sensing drops (sim_bridge.frame_timing, seeded by the
        # fault seed on a stream of its own: the faults' draws are unchanged)
        self.frame_timing = FrameTiming(world.sensing, cfg.faults.seed)
        self.frame_seq = 0
        self.next_frame_s = 0.0
        # the frame schedule's anchor (t_s, seq, period_s): frames at t + (n - seq) period;
        # moved when a ``camera_rate`` fault changes the period (no burst, no gap)
        self._frame_anchor = (0.0, 0, self.camera_period_s)
        self._last_publish_s = -math.inf
        self.steps = 0
        self._held: tuple[float, np.ndarray, np.ndarray] | None = None  # hand_held

    # --- views ---------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        return self.state.t_s

    def _wind(self, t_s: float) -> tuple[float, float, float]:
        w = wind_at(t_s, self.world.wind)
        g = self.faults.gust_W_m_s
        return (float(w[0] + g[0]), float(w[1] + g[1]), float(w[2] + g[2]))

    def view(self) -> VehicleView:
        """The vehicle as the autopilot reports it (cached until the next step)."""
        if self._view is not None:
            return self._view
        s = self.state
        R = s.R_WB
        R_est = self._R_yaw_off @ R @ self._R_rp_off if self._att_biased else R
        gyro = s.omega_B_rad_s + self._gyro_bias + self._e_rate
        if self._gyro_noise > 0.0:
            gyro = gyro + self.rng.normal(0.0, self._gyro_noise, 3)
        vp = self.vparams
        w0, w1, w2 = self.wind_W_m_s
        v = s.v_W_m_s
        v0, v1, v2 = v.tolist()  # Python floats: same arithmetic, less overhead
        dr = vp.drag_1_s
        acc = R.T @ np.array([-dr * (v0 - w0), -dr * (v1 - w1), -dr * (v2 - w2)])
        acc[2] -= float(s.motor_thrust_N.sum()) / vp.mass_kg
        self._view = VehicleView(s.t_s, s.p_W_m, v, R_est, gyro, acc, self._armed(),
                                 is_landed_state(s), self.throttle, *self.home, R_WB_true=R,
                                 rc_throttle_us=self.rc_throttle_us)
        return self._view

    def _armed(self) -> bool:
        p = getattr(self, "personality", None)
        return True if p is None else p.armed

    def _sensor_errors(self) -> None:
        """Cache the attitude-estimate offset and the gyro bias/noise (sensing + faults)."""
        b = self.att_bias_rad
        self._att_biased = bool(np.any(b != 0.0))
        self._R_yaw_off = rot_z(float(b[2]))
        self._R_rp_off = rot_y(float(b[1])) @ rot_x(float(b[0]))
        sens = self.world.sensing
        self._gyro_bias = np.asarray(sens.gyro_bias_rad_s) + np.asarray(
            self.faults.gyro_bias_B_rad_s)
        self._gyro_noise = math.hypot(sens.gyro_noise_rad_s, self.faults.gyro_noise_std_rad_s)

    # --- protocol ------------------------------------------------------------------

    def handle(self, msg: Msg) -> list[Msg]:
        out = self.truth.handle(msg, self.t_s) or self.personality.handle(msg, self.view())
        if self.personality.demand_changed:
            self.next_control_s = self.t_s  # apply at this step, not at the next tick
        return out

    def sends_camera_trigger(self) -> bool:
        """CAMERA_TRIGGER per frame only when asked for (SET_MESSAGE_INTERVAL): neither
        autopilot sends it without a camera-trigger driver / camera configured."""
        return M.MAVLINK_MSG_ID_CAMERA_TRIGGER in self.personality.streams.interval_s

    # --- time ------------------------------------------------------------------------

    def _control(self) -> None:
        p = self.personality
        view = self.view()
        self.demand = p.demand(view)
        p.demand_changed = False
        if abs(self.loops.hover - p.hover_throttle_belief) > 1e-9:
            self.loops.hover = p.hover_throttle_belief
        w, thr = self.loops.command(self.demand, view, 1.0 / CONTROL_RATE_HZ)
        p.controlled(self.t_s, self.demand, w, thr, self.loops.last_att_sp)
        self.throttle = thr
        self.omega_sp = w
        # the rate loop regulates the *measured* rate: a gyro bias (and the rate
        # estimate's wandering error) shifts the true rate
        self.cmd = plant.PlantCommand(w - self._gyro_bias - self._e_rate,
                                      plant.throttle_to_thrust_N(thr, self.vparams))
        self.wind_W_m_s = self._wind(self.t_s)

    def _update_faults(self) -> None:
        t = self.t_s
        changed = False
        while self._fault_changes and self._fault_changes[0] <= t + 1e-12:
            # t sums dt_s steps and may sit a rounding error below the change time:
            # evaluate at the change itself, or an event ending there would stay on
            t = max(t, self._fault_changes.pop(0))
            changed = True
        if changed or self._fault_ramps:
            old = self.faults.thrust_scale
            self.faults = self.cfg.faults.at(t) if self.cfg.faults.events else NO_FAULTS
            self._sensor_errors()
            if self.faults.thrust_scale != old:
                self.vparams = self._scaled_vehicle()

    def _scaled_vehicle(self) -> plant.VehicleParams:
        """The vehicle with the active ``thrust_scale`` fault applied."""
        if self.faults.thrust_scale == 1.0:
            return self.base_params
        return dataclasses.replace(self.base_params, thrust_scale=self.base_params.thrust_scale
                                   * self.faults.thrust_scale)

    def step(self) -> list[Msg]:
        """Telemetry due now, then one physics step (``dt_s``)."""
        out = self.telemetry()
        self.advance()
        return out

    def telemetry(self) -> list[Msg]:
        """The messages due at this step's time (before :meth:`advance`; lockstep sends
        them and waits for the answer in between)."""
        p = self.personality
        out: list[Msg] = []
        t = self.state.t_s
        if t + 1e-9 >= p.next_event_s():
            out = p.tick(self.view())
        out += self.truth.due(self.state)
        return out

    def advance(self) -> None:
        """The outer loops when due (or when the demand changed), then one physics step."""
        p = self.personality
        t = self.state.t_s  # the state only changes below
        if p.demand_changed or t + 1e-9 >= self.next_control_s:
            self._control()
            self.next_control_s = t + 1.0 / CONTROL_RATE_HZ
        if self.faults.hand_held_deg > 0.0:
            s = self._hand_held(t + self.dt_s)
        else:
            self._held = None
            s = plant.step(self.state, self.cmd, self.dt_s, self.vparams, self.wind_W_m_s)
            if s.p_W_m[2] > GROUND_Z_W_M:
                s = _ground_contact(s, self.personality.armed)
        self.state = s
        self._view = None
        self.steps += 1
        if not self._rate_err.off:
            self._e_rate = self._rate_err.step()
        if self._fault_changes or self._fault_ramps:
            self._update_faults()  # faults of the new instant (frames, next step)
        while self._pilot_switches and self._pilot_switches[0][0] <= s.t_s + 1e-12:
            self.personality.pilot_switch(self._pilot_switches.pop(0)[1], self.view())

    def _hand_held(self, t_s: float) -> plant.PlantState:
        """The state at ``t_s`` held by hand (the ``hand_held`` fault): where it was when
        the hold began, turned by ``R0 exp(theta(t))``, ``theta`` sums of sines of 0.7,
        0.9 and 0.45 Hz with the fault's amplitude (yaw half of it); the body rates are
        those of that motion over the step (no physics, no thrust)."""
        if self._held is None:
            self._held = (self.state.t_s, self.state.p_W_m.copy(), self.state.R_WB.copy())
        t0, p0, R0 = self._held
        a = math.radians(self.faults.hand_held_deg)

        def R_at(t: float) -> np.ndarray:
            u = t - t0
            th = a * np.array([math.sin(2.0 * math.pi * 0.7 * u),
                               math.sin(2.0 * math.pi * 0.9 * u + 1.0),
                               0.5 * math.sin(2.0 * math.pi * 0.45 * u + 2.0)])
            return R0 @ exp_so3(th)

        R, R_next = R_at(t_s), R_at(t_s + self.dt_s)
        w = log_so3(R.T @ R_next) / self.dt_s
        return dataclasses.replace(self.state, t_s=t_s, p_W_m=p0.copy(),
                                   v_W_m_s=np.zeros(3), R_WB=R, omega_B_rad_s=w)

    def frame_due(self) -> FrameJob | None:
        """A capture at this step's time, if one is due (call once per step)."""
        t = self.t_s
        if t + 1e-9 < self.next_frame_s:
            return None
        seq = self.frame_seq
        self.frame_seq += 1
        s, f = self.state, self.faults
        period = self.camera_period_s / f.camera_rate_scale
        if period != self._frame_anchor[2]:
            self._frame_anchor = (t, seq, period)
        t_a, seq_a, _ = self._frame_anchor
        self.next_frame_s = t_a + (seq + 1 - seq_a) * period
        drop = f.camera_drop_probability > 0.0 and self.rng.random() < f.camera_drop_probability
        t_pub = self.frame_timing.deliver_at(t)
        if t_pub is None:  # lost (sensing.frame_drop_prob): dropped at the nominal latency
            drop, t_pub = True, t + self.frame_timing.latency_s
        if f.camera_jitter_s > 0.0:  # the camera_jitter fault, on top of sensing's
            t_pub += float(self.rng.uniform(0.0, f.camera_jitter_s))
        # in order, one frame per physics step at most (a FIFO pipeline: a late frame
        # holds back the next, which follows it, not in the same instant)
        t_pub = max(t_pub, self._last_publish_s + self.dt_s)
        self._last_publish_s = t_pub
        return FrameJob(
            seq, t, t_pub, tuple(s.p_W_m.tolist()),  # type: ignore[arg-type]
            tuple(s.R_WB.ravel().tolist()), tuple(s.v_W_m_s.tolist()),  # type: ignore[arg-type]
            tuple(s.omega_B_rad_s.tolist()), bool(drop), f.camera_freeze,  # type: ignore[arg-type]
            f.occluded_marks, f.out_of_view, f.camera_freeze_repeat)

    def camera_trigger(self, job: FrameJob) -> Msg:
        return M.MAVLink_camera_trigger_message(job.time_usec, job.seq)

    # --- logging -------------------------------------------------------------------

    TRUTH_HEADER = ("t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy",
                    "qz", "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s",
                    "p_sp_rad_s", "q_sp_rad_s", "r_sp_rad_s", "throttle", "thrust_N",
                    "mode", "armed", "demand")

    def truth_row(self) -> list[object]:
        s = self.state
        q = R_to_quat_wxyz(s.R_WB)
        e = R_WB_to_euler(s.R_WB)
        return [f"{s.t_s:.4f}", *(f"{x:.6f}" for x in (*s.p_W_m, *s.v_W_m_s, *q, *e,
                                                     *s.omega_B_rad_s, *self.omega_sp)),
                f"{self.throttle:.5f}", f"{float(np.sum(s.motor_thrust_N)):.4f}",
                self.personality.mode_name, int(self.personality.armed), self.demand.kind]


def is_landed_state(s: plant.PlantState) -> bool:
    return bool(s.p_W_m[2] >= GROUND_Z_W_M - 0.02 and abs(s.v_W_m_s[2]) < 0.3)


def _ground_contact(s: plant.PlantState, armed: bool) -> plant.PlantState:
    """A flat ground at z = 0: no penetration; disarmed on the ground comes to rest."""
    p = s.p_W_m.copy()
    v = s.v_W_m_s.copy()
    p[2] = GROUND_Z_W_M
    v[2] = min(float(v[2]), 0.0)
    R = s.R_WB
    w = s.omega_B_rad_s
    if not armed or float(np.sum(s.motor_thrust_N)) < 1e-6:
        v[:] = 0.0
        R = euler_to_R_WB(0.0, 0.0, R_WB_to_euler(R)[2])
        w = np.zeros(3)
    else:
        v[:2] *= 0.9  # friction
    return dataclasses.replace(s, p_W_m=p, v_W_m_s=v, R_WB=R, omega_B_rad_s=w)


__all__ = ["Emulator", "FrameJob", "is_landed"]
