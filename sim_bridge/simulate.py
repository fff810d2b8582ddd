"""In-process closed loop (no MAVLink): the plant of ``sim_bridge.plant`` and the
daemon's own controller tick (``companion.daemon.lawrun``: the IBVS law, the attitude
tracking, saturation, the newtons-to-throttle map and the failsafe monitors), fed the
features that the true geometry implies through the configured sensing model. This
reproduces the paper's section 4 with the product's controller.

Timing: physics at ``sensing.physics_rate_hz``; the camera samples the true bearings at
``sensing.camera_rate_hz`` and delivers them ``camera_latency_s`` later, plus a uniform
``0..camera_latency_jitter_s``, losing ``frame_drop_prob`` of them (with bearing noise;
``sim_bridge.frame_timing``, shared with the emulator); the law runs at
``controller.rate_hz`` from the newest delivered frame, with the frame's bearings
re-expressed in the current body frame from the attitude estimate and the frame's age
(as the daemon does), and the autopilot holds each setpoint until the next one, turning
the throttle into thrust through the vehicle's thrust curve.

A failsafe ends the run as it ends a flight (the daemon hands the vehicle to the
autopilot's safe mode): the metrics say when, which monitor and its value. The
``daemon:`` section (``failsafe``, ``attitude_tracking``, ...) and ``link.attitude_stale_s``
are the daemon's own configuration keys and defaults.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import ControllerConfig, load_controller
from companion.configtools import ConfigError, build, load_yaml
from companion.daemon import hover_adapt, lawrun, sink
from companion.daemon.config import DaemonConfig, LinkConfig
from companion.daemon.failsafe import FailsafeState
from companion.frames import E3, R_WB_to_euler, euler_to_R_WB
from companion.ibvs.features import (
    FeatureError,
    bearings_from_points,
    derotate_bearings,
    image_length_scale,
)
from companion.ibvs.law import LawParams
from companion.link.autopilot import SINK_SAMPLE_HZ
from sim_bridge import plant
from sim_bridge.frame_timing import FrameTiming
from sim_bridge.gauss_markov import GaussMarkov
from sim_bridge.sim_metrics import SimMetrics, compute_metrics, lyapunov_41
from sim_bridge.wind import wind_at
from sim_bridge.world_config import WORLD_SECTIONS, SensingParams, WorldConfig, load_world

Array = NDArray[np.float64]

# the top-level sections a scenario reads (others, such as ``basin:``, belong to tools)
SCENARIO_SECTIONS = (*WORLD_SECTIONS, "controller", "simulation", "daemon", "link")


@dataclass(frozen=True)
class SimulationConfig:
    """The ``simulation:`` section of a scenario."""

    duration_s: float = 150.0
    # the controller's hover thrust (its T0 and thrust scale) is off by this ratio: the
    # vehicle's real thrust is (1 + e) x the commanded one
    hover_thrust_error: float = 0.0
    a_hat0_scale: float = 1.0  # initial a^ = scale x the configured estimate
    rho_hat0_scale: float = 1.0
    seed: int = 0
    settle_threshold_m: float = 0.1
    # false (diagnostics only, not what the product does): the run goes on after a trip
    stop_on_failsafe: bool = True

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0:
            raise ValueError("duration_s must be > 0")
        if not -0.5 < self.hover_thrust_error < 0.5:
            raise ValueError("hover_thrust_error must be within +-0.5")


@dataclass(frozen=True)
class Scenario:
    world: WorldConfig
    controller: ControllerConfig
    simulation: SimulationConfig
    source: str = "<dict>"
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    link: LinkConfig = field(default_factory=LinkConfig)

    def session_params(self) -> lawrun.SessionParams:
        """The daemon's session parameters for this scenario (as ``companion run``)."""
        return lawrun.SessionParams.from_daemon(self.controller, self.daemon,
                                                self.link.attitude_stale_s)


def load_scenario(path_or_dict: str | os.PathLike[str] | dict[str, Any],
                  overrides: dict[str, Any] | None = None) -> Scenario:
    """Load the world, controller, simulation, daemon and link sections of a scenario."""
    if isinstance(path_or_dict, dict):
        data, src = path_or_dict, "<dict>"
    else:
        src = os.fspath(path_or_dict)
        data = load_yaml(src)
    simsec = data.get("simulation")
    if isinstance(simsec, dict) and "failsafe" in simsec:
        raise ConfigError(src, "simulation.failsafe", "moved to daemon.failsafe (the "
                          "daemon's monitors, same keys)")
    return Scenario(
        world=load_world(path_or_dict),
        controller=load_controller(data if src == "<dict>" else src, overrides),
        simulation=build(SimulationConfig, simsec, src, "simulation"),
        source=src,
        daemon=build(DaemonConfig, data.get("daemon"), src, "daemon"),
        link=build(LinkConfig, data.get("link"), src, "link"),
    )


@dataclass(frozen=True)
class SimResult:
    """Time series of one closed-loop run, at the law's rate (rows = ticks)."""

    t_s: Array
    p_W_m: Array  # (K, 3) true position
    v_W_m_s: Array
    euler_rad: Array  # (K, 3) true roll, pitch, yaw
    omega_B_rad_s: Array  # true body rates
    omega_sp_B_rad_s: Array  # sent: the law's + the attitude-tracking correction
    tracking_corr_B_rad_s: Array  # the attitude-tracking part of it
    thrust_sp_N: Array  # the thrust the sent throttle asks of the vehicle
    thrust_N: Array  # true collective thrust
    bearings_B: Array  # (K, N, 3) true bearings (for the image plot)
    delta1: Array
    W: Array  # true W = V_B / l
    W_hat: Array  # W1 + a W2 with the true a (paper Fig. 4)
    F: Array  # true F = a f
    F_hat: Array
    a_hat: Array
    rho_hat: Array
    lambda_min_Q: Array
    saturated: Array
    lyapunov: Array  # eq. (41), NaN where not defined
    xi_star_W_m: Array
    a_true: float
    failsafe_cause: str | None
    failsafe_t_s: float | None
    fault: str | None  # a law fault (feature error, non-finite), which ends the run
    failsafe_monitor: str | None = None  # companion.daemon.failsafe.MONITORS
    failsafe_value: float | None = None  # the monitored value when it tripped
    # the sink monitor's latest window deficit at each tick (companion.daemon.sink; NaN
    # until a window is full; None where the monitor did not run: batches)
    sink_deficit_m_s2: Array | None = None
    # the hover throttle the thrust map used at each tick (the in-flight estimate,
    # companion.daemon.hover_adapt; None where it did not run: batches)
    hover_throttle: Array | None = None


def sim_hover_throttle(vehicle: plant.VehicleParams) -> float:
    """The hover throttle the daemon would measure on the vehicle as configured (before
    the scenario's hover-thrust error), float32 as the daemon keeps it."""
    h = plant.thrust_to_throttle(plant.hover_thrust_N(vehicle), vehicle)
    return float(lawrun.f32(h))


class AttitudeError:
    """``sensing.attitude_error_std_deg``: the attitude estimate's wandering error, a
    Gauss-Markov process per Euler angle (its own random stream), as a rotation."""

    def __init__(self, sens: SensingParams, dt_s: float, seed: int) -> None:
        self._gm = GaussMarkov(np.radians(np.asarray(sens.attitude_error_std_deg,
                                                     dtype=float)),
                               sens.attitude_error_tau_s, dt_s, seed, 2)
        self.off = self._gm.off

    def step(self) -> Array:
        return euler_to_R_WB(*self._gm.step())


def _noisy(p: Array, std: float, rng: np.random.Generator) -> Array:
    if std <= 0.0:
        return p
    q = p + std * rng.standard_normal(p.shape)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def run(sc: Scenario, duration_s: float | None = None,
        xi0_W_m: Array | None = None) -> SimResult:
    """Simulate one closed loop; ``xi0_W_m`` overrides the initial position."""
    w, c, sim = sc.world, sc.controller, sc.simulation
    T_end = sim.duration_s if duration_s is None else duration_s
    rng = np.random.default_rng(sim.seed)
    vp = replace(w.vehicle, thrust_scale=w.vehicle.thrust_scale * (1.0 + sim.hover_thrust_error))
    marks = w.target.marks_W_m
    l_true = image_length_scale(marks)
    a_true = 1.0 / (vp.mass_kg * l_true)
    sens = w.sensing
    R_bias = euler_to_R_WB(*np.radians(sens.attitude_bias_deg))
    att_err = AttitudeError(sens, dt_s=sens.physics_dt_s, seed=sim.seed)
    # the autopilot's rate estimate's error: reported = true + e, flown = commanded - e
    rate_err = GaussMarkov(np.asarray(sens.rate_error_std_rad_s), sens.rate_error_tau_s,
                           sens.physics_dt_s, sim.seed, 3)
    e_rate = np.zeros(3)
    p0 = np.asarray(w.initial.p_W_m if xi0_W_m is None else xi0_W_m, dtype=float)
    ps = plant.initial_state(p0, w.initial.R_WB, np.asarray(w.initial.v_W_m_s), params=vp)

    # the daemon's tick: it believes its hover thrust is m g (in its own newtons) and
    # sends throttle through the measured hover throttle; the autopilot turns throttle
    # into thrust by the vehicle's curve, and the plant's thrust scale carries the error
    sp = sc.session_params()
    lp: LawParams = sp.law
    hover_thr = sim_hover_throttle(w.vehicle)

    dt_p = sens.physics_dt_s
    n_steps = round(T_end / dt_p)
    cam_every = max(1, round(1.0 / (sens.camera_rate_hz * dt_p)))
    ctl_every = max(1, round(1.0 / (c.rate_hz * dt_p)))
    timing = FrameTiming(sens, sim.seed)  # latency, its jitter, drops (in capture order)
    # (deliver step, bearings, R_est at capture, capture time)
    frames: list[tuple[int, Array, Array, float]] = []
    latest: tuple[Array, Array, float] | None = None

    rec: dict[str, list[Any]] = {k: [] for k in SimResult.__dataclass_fields__}
    sess: lawrun.Session | None = None
    cmd = plant.PlantCommand(np.zeros(3), c.hover_thrust_N)
    # the daemon's sink monitor (companion.daemon.sink) on the autopilot's vertical speed
    # (here the true one) at VFR_HUD's rate, against the throttle last sent
    sk, sk_p = sink.SinkState(), sc.daemon.sink
    # and its in-flight hover estimate (companion.daemon.hover_adapt), from the engage
    ha, ha_p = hover_adapt.start(hover_thr), sc.daemon.hover_adapt
    # the vertical speed's noise from its own stream: the other sensors' noise is the
    # same with and without it
    rng_climb = np.random.default_rng([sim.seed, 1])
    sk_every = max(1, round(1.0 / (SINK_SAMPLE_HZ * dt_p)))
    throttle_sent: float | None = None
    fault = None
    for k in range(n_steps + 1):
        t = k * dt_p
        R_est = ps.R_WB @ R_bias if att_err.off else ps.R_WB @ R_bias @ att_err.step()
        if not rate_err.off:
            e_rate = rate_err.step()
        if k % cam_every == 0:
            p_cap = _noisy(bearings_from_points(marks, ps.p_W_m, ps.R_WB), sens.feature_noise_rad,
                           rng)
            t_del = timing.deliver_at(t)
            if t_del is not None:
                frames.append((round(t_del / dt_p), p_cap, R_est, t))
        while frames and frames[0][0] <= k:
            _, pc, Rc, tc = frames.pop(0)
            latest = (pc, Rc, tc)
        if k % sk_every == 0 and throttle_sent is not None:
            r_, p_, _ = R_WB_to_euler(R_est)
            v_down = float(ps.v_W_m_s[2]) + sens.climb_noise_m_s * rng_climb.standard_normal()
            sk, ha = sink.sample(sk, sk_p, ha, ha_p, t, v_down, throttle_sent, r_, p_,
                                 c.gravity_m_s2)
            if sk.tripped is not None and sim.stop_on_failsafe:
                break
        if k % ctl_every == 0 and latest is not None:
            gyro = (ps.omega_B_rad_s + np.asarray(sens.gyro_bias_rad_s) + e_rate
                    + sens.gyro_noise_rad_s * rng.standard_normal(3))
            rpy = tuple(lawrun.f32(R_WB_to_euler(R_est)).tolist())
            R_now = euler_to_R_WB(*rpy)
            t_tick = lawrun.tick_time_s(t)
            inp = lawrun.TickInput(t_tick, rpy, tuple(lawrun.f32(gyro).tolist()),
                                   lawrun.f32(derotate_bearings(latest[0], latest[1], R_now)),
                                   float(lawrun.f32(ha.h)), sess is None,
                                   float(lawrun.f32(t_tick - lawrun.tick_time_s(latest[2]))))
            try:
                f = lawrun.features(inp, sp, sess)
            except FeatureError as exc:
                fault = f"t={t:.2f} s: {exc}"
                break
            if sess is None:
                sess = lawrun.start(sp, inp, f)
                sess = replace(sess, law=sess.law.updated(
                    rho_hat=sess.law.rho_hat * sim.rho_hat0_scale,
                    a_hat=sess.law.a_hat * sim.a_hat0_scale))
            out, err, sess = lawrun.step(sp, sess, inp, f)
            if out is None:
                fault = f"t={t:.2f} s: {err}"
                break
            sess, sent = lawrun.command(sp, sess, inp, out)
            throttle_sent = sent.throttle
            T_before = cmd.thrust_sp_N
            cmd = plant.PlantCommand(sent.omega_sent_B_rad_s,
                                     plant.throttle_to_thrust_N(sent.throttle, w.vehicle))
            _record(rec, ps, vp, w, t, cmd, out, f, a_true, l_true, lp, c, T_before)
            rec["tracking_corr_B_rad_s"].append(sent.tracking_corr_B_rad_s)
            rec["sink_deficit_m_s2"].append(sk.deficit_m_s2)
            rec["hover_throttle"].append(inp.hover_throttle)
            if sess.fs.tripped is not None and sim.stop_on_failsafe:
                break
        if k < n_steps:
            flown = cmd if rate_err.off else replace(cmd, omega_sp_B_rad_s=cmd.omega_sp_B_rad_s
                                                      - e_rate)
            ps = plant.step(ps, flown, dt_p, vp, wind_at(t, w.wind))
    arrays = {k: np.asarray(v, dtype=float) for k, v in rec.items() if v}
    fs = sess.fs if sess is not None else None
    assert fs is None or isinstance(fs, FailsafeState)
    if sk.tripped is not None and (fs is None or fs.tripped is None):
        fs = FailsafeState(tripped=sk.tripped, tripped_at_s=sk.samples[-1][0],
                           monitor="sink", value=sk.samples[-1][1])
    return SimResult(
        **arrays, xi_star_W_m=np.asarray(c.desired.xi_star_W_m if c.desired.xi_star_W_m
                                         is not None else np.full(3, np.nan)),
        a_true=a_true, failsafe_cause=fs.tripped if fs else None,
        failsafe_t_s=fs.tripped_at_s if fs else None, fault=fault,
        failsafe_monitor=fs.monitor if fs else None, failsafe_value=fs.value if fs else None,
    )


def _record(rec: dict[str, list[Any]], ps: plant.PlantState, vp: plant.VehicleParams,
            w: WorldConfig, t: float, cmd: plant.PlantCommand, out: Any, f: Any, a: float,
            l: float, lp: LawParams, c: ControllerConfig, T_before: float) -> None:
    R = ps.R_WB
    # Without motor lag the thrust is a staircase that steps at the tick: take the mean
    # of its two one-sided values (the ramp the filter models passes through it).
    T_true = (0.5 * (T_before + cmd.thrust_sp_N) * vp.thrust_scale if vp.motor_tau_s == 0.0
              else float(np.sum(ps.motor_thrust_N)))
    v_rel = ps.v_W_m_s - wind_at(t, w.wind)
    f_B = -T_true * E3 + vp.mass_kg * vp.gravity_m_s2 * (R.T @ E3) \
        - vp.mass_kg * vp.drag_1_s * (R.T @ v_rel)
    W = R.T @ ps.v_W_m_s / l
    F = a * f_B
    st = out.state.filt
    rec["t_s"].append(t)
    rec["p_W_m"].append(ps.p_W_m)
    rec["v_W_m_s"].append(ps.v_W_m_s)
    rec["euler_rad"].append(R_WB_to_euler(R))
    rec["omega_B_rad_s"].append(ps.omega_B_rad_s)
    rec["omega_sp_B_rad_s"].append(cmd.omega_sp_B_rad_s)
    rec["thrust_sp_N"].append(cmd.thrust_sp_N)
    rec["thrust_N"].append(T_true)
    rec["bearings_B"].append(bearings_from_points(w.target.marks_W_m, ps.p_W_m, R))
    rec["delta1"].append(out.terms.delta1)
    rec["W"].append(W)
    rec["W_hat"].append(st.W1 + a * st.W2)
    rec["F"].append(F)
    rec["F_hat"].append(st.F1 + a * st.F2)
    rec["a_hat"].append(out.state.a_hat)
    rec["rho_hat"].append(out.state.rho_hat)
    rec["lambda_min_Q"].append(f.lambda_min_Q)
    rec["saturated"].append(float(out.saturated))
    rec["lyapunov"].append(lyapunov_41(out, f, W, F, a, lp, c.sigma))


def simulate_to_dir(config: str, out_dir: str, duration_s: float | None = None,
                    plots: bool = True) -> SimMetrics:
    """`sim-bridge simulate`: run, write ``metrics.json`` and the plots."""
    sc = load_scenario(config)
    if sc.controller.unproven:
        print("sim-bridge: warning: gains outside the paper's proof (12): "
              + "; ".join(sc.controller.unproven))
    res = run(sc, duration_s)
    m = compute_metrics(res, sc.simulation.settle_threshold_m)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "metrics.json"), "w", encoding="utf-8") as fh:
        json.dump(m.to_json(), fh, indent=2)
    if plots:
        from sim_bridge.plots import plot_all

        plot_all(res, out_dir, title=os.path.basename(config))
    print(json.dumps(m.to_json(), indent=2))
    return m


def with_simulation(sc: Scenario, **changes: Any) -> Scenario:
    """A copy of the scenario with fields of its ``simulation`` section changed."""
    return replace(sc, simulation=replace(sc.simulation, **changes))
