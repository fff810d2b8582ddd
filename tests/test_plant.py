"""Plant model: exact solutions, convergence order, rate loops, mixer, input checks."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from companion.frames import E3, euler_to_R_WB, exp_so3, is_rotation, log_so3, sk
from sim_bridge.plant import (
    PlantCommand,
    PlantState,
    VehicleParams,
    derivatives,
    hover_thrust_N,
    initial_state,
    mix_quad_x,
    specific_force_B_m_s2,
    step,
    throttle_to_thrust_N,
    thrust_to_throttle,
)

G = 9.81
PAPER = VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.18))
# Iris-like 1.5 kg quad (Gazebo iris inertia, 8 N motors)
SMALL = dict(mass_kg=1.5, inertia_kg_m2=(0.029, 0.029, 0.055), arm_length_m=0.25,
             max_thrust_per_motor_N=8.0)


def run(s: PlantState, cmd: PlantCommand, p: VehicleParams, dt: float, t_end: float,
        wind: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> PlantState:
    for _ in range(round(t_end / dt)):
        s = step(s, cmd, dt, p, wind)
    return s


def cmd_(w: tuple[float, float, float] = (0.0, 0.0, 0.0), T: float = 0.0) -> PlantCommand:
    return PlantCommand(np.array(w, dtype=float), T)


# --- exact solutions ---------------------------------------------------------------


@pytest.mark.parametrize("loop", ["ideal", "first_order"])
@pytest.mark.parametrize("dt", [1e-3, 5e-3])
def test_free_fall_matches_g_t2_over_2(loop: str, dt: float) -> None:
    p = dataclasses.replace(PAPER, rate_loop=loop)
    p0 = np.array([1.0, -2.0, -100.0])
    s = run(initial_state(p0, params=p), cmd_(T=0.0), p, dt, 3.0)
    drop = s.p_W_m[2] - p0[2]
    assert abs(drop - 0.5 * G * s.t_s**2) <= 1e-9 * 0.5 * G * s.t_s**2
    assert np.allclose(s.p_W_m[:2], p0[:2], atol=1e-12)
    assert abs(s.v_W_m_s[2] - G * s.t_s) <= 1e-9 * G * s.t_s


def test_hover_holds_position_10s_ideal() -> None:
    p0 = np.array([-4.5, -2.0, -4.0])
    s = run(initial_state(p0, params=PAPER), cmd_(T=hover_thrust_N(PAPER)), PAPER, 1e-3, 10.0)
    assert abs(s.t_s - 10.0) < 1e-9
    assert np.max(np.abs(s.p_W_m - p0)) < 1e-9
    assert np.max(np.abs(s.v_W_m_s)) < 1e-10


def test_constant_body_rate_integrates_attitude_exactly() -> None:
    w = np.array([0.7, -0.4, 1.1])
    R0 = euler_to_R_WB(0.3, -0.2, 1.0)
    s = initial_state(np.zeros(3), R0, params=PAPER)
    s = run(s, cmd_(tuple(w), hover_thrust_N(PAPER)), PAPER, 1e-3, 5.0)
    R_exact = R0 @ exp_so3(w * s.t_s)
    assert np.max(np.abs(s.R_WB - R_exact)) < 1e-9
    assert is_rotation(s.R_WB, 1e-12)
    assert np.allclose(s.omega_B_rad_s, w)


def test_single_large_rotation_step_is_exact() -> None:
    w = np.array([2.0, -3.0, 1.5])  # 0.4 s step: a 1.6 rad rotation in one go
    R0 = euler_to_R_WB(-0.5, 0.4, 2.0)
    s = step(initial_state(np.zeros(3), R0, params=PAPER), cmd_(tuple(w), 0.0), 0.4, PAPER)
    assert np.max(np.abs(s.R_WB - R0 @ exp_so3(0.4 * w))) < 1e-14


def test_params_pickle_and_replace() -> None:
    import pickle

    p = VehicleParams(mass_kg=2.0, inertia_kg_m2=(0.02, 0.02, 0.04), rate_loop="pid",
                      motor_tau_s=0.02)
    q = pickle.loads(pickle.dumps(p))
    assert q == p
    s = initial_state(np.zeros(3), params=q)
    a = step(s, cmd_((0.2, 0.0, 0.0), 20.0), 1e-3, p)
    b = step(s, cmd_((0.2, 0.0, 0.0), 20.0), 1e-3, q)
    assert np.array_equal(a.omega_B_rad_s, b.omega_B_rad_s)
    r = dataclasses.replace(p, mass_kg=4.0)
    assert hover_thrust_N(r) == pytest.approx(4.0 * G)
    assert initial_state(np.zeros(3), params=r).motor_thrust_N[0] == pytest.approx(G)


def test_attitude_stays_on_so3_over_long_runs() -> None:
    p = dataclasses.replace(PAPER, rate_loop="first_order")
    s = initial_state(np.zeros(3), params=p)
    for k in range(20):  # setpoint changes direction: non-commuting rotations
        w = (math.sin(k), math.cos(2 * k), 0.5 * math.sin(3 * k + 1))
        s = run(s, cmd_(w, hover_thrust_N(p)), p, 5e-3, 5.0)
    R = s.R_WB
    assert np.max(np.abs(R.T @ R - np.eye(3))) < 1e-12
    assert abs(np.linalg.det(R) - 1.0) < 1e-12


# --- accuracy against an independent integrator, and convergence order --------------


def _reference_first_order(p: VehicleParams, x0: PlantState, w_sp: np.ndarray, T: float,
                           wind: np.ndarray, t_end: float, dt: float = 2e-4) -> np.ndarray:
    """Naive RK4 on the 9 entries of R (plus p, v, omega), re-orthonormalised (SVD) at
    the end: an integrator sharing no code with the plant."""
    def f(y: np.ndarray) -> np.ndarray:
        R = y[6:15].reshape(3, 3)
        w = y[15:18]
        a = -T / p.mass_kg * R @ E3 + G * E3 - p.drag_1_s * (y[3:6] - wind)
        return np.concatenate([y[3:6], a, (R @ sk(w)).ravel(), (w_sp - w) / p.rate_tau_s])

    y = np.concatenate([x0.p_W_m, x0.v_W_m_s, x0.R_WB.ravel(), x0.omega_B_rad_s])
    for _ in range(round(t_end / dt)):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def _tumbling_start(p: VehicleParams) -> PlantState:
    s = initial_state(np.array([0.0, 0.0, -4.0]), euler_to_R_WB(0.2, -0.1, 0.3),
                      np.array([1.0, 0.5, -0.2]), params=p)
    # initial rate not parallel to the setpoint: the rotation axis sweeps during the run
    return dataclasses.replace(s, omega_B_rad_s=np.array([-0.9, 0.7, 0.4]))


def test_first_order_loop_matches_independent_integrator() -> None:
    p = VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.18), drag_1_s=0.3,
                      rate_loop="first_order", rate_tau_s=0.2)
    w_sp = np.array([0.8, -0.6, 0.4])
    wind = np.array([1.0, -0.5, 0.2])
    x0 = _tumbling_start(p)
    s = run(x0, cmd_(tuple(w_sp), 55.0), p, 1e-3, 2.0, tuple(wind))
    y = _reference_first_order(p, x0, w_sp, 55.0, wind, 2.0)
    assert np.max(np.abs(s.p_W_m - y[0:3])) < 1e-9
    assert np.max(np.abs(s.v_W_m_s - y[3:6])) < 1e-9
    assert np.max(np.abs(s.R_WB - y[6:15].reshape(3, 3))) < 1e-9
    assert np.max(np.abs(s.omega_B_rad_s - y[15:18])) < 1e-9


def _err(a: PlantState, b: PlantState) -> float:
    return float(max(np.max(np.abs(a.p_W_m - b.p_W_m)), np.max(np.abs(a.v_W_m_s - b.v_W_m_s)),
                     np.max(np.abs(log_so3(a.R_WB.T @ b.R_WB))),
                     np.max(np.abs(a.omega_B_rad_s - b.omega_B_rad_s))))


def test_pid_sampled_rate_controller_converges_first_order() -> None:
    """The PX4-like rate PID is a discrete controller sampled at every physics step
    (held over the step, as PX4 runs it on each gyro sample); the closed loop then
    converges to the continuous-time limit at first order in dt (ratio ~2 per halving)
    and is within 1e-2 of it at the emulator's 1 kHz (measured 5.7e-3)."""
    p = VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.18), drag_1_s=0.3,
                      rate_loop="pid", motor_tau_s=0.03)
    x0 = _tumbling_start(p)
    c = cmd_((0.3, -0.2, 0.1), 1.1 * hover_thrust_N(p))
    ref = run(x0, c, p, 1e-4, 1.0, (1.0, -0.5, 0.2))
    errs = [_err(run(x0, c, p, h, 1.0, (1.0, -0.5, 0.2)), ref) for h in (0.004, 0.002, 0.001)]
    for e_big, e_small in itertools.pairwise(errs):
        assert 1.5 < e_big / e_small < 2.6, errs
    assert errs[-1] < 1e-2


@pytest.mark.parametrize("loop", ["first_order"])
def test_rk4_convergence_order(loop: str) -> None:
    p = VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.18), drag_1_s=0.3,
                      rate_loop=loop, rate_tau_s=0.1, motor_tau_s=0.03)
    w_sp = (0.3, -0.2, 0.1)
    x0 = _tumbling_start(p)
    c = cmd_(w_sp, 1.1 * hover_thrust_N(p))
    ref = run(x0, c, p, 1e-4, 1.0, (1.0, -0.5, 0.2))
    errs = [_err(run(x0, c, p, h, 1.0, (1.0, -0.5, 0.2)), ref) for h in (0.02, 0.01, 0.005)]
    for e_big, e_small in itertools.pairwise(errs):
        assert 16.0 / 2.0 < e_big / e_small < 16.0 * 2.0, errs
    assert errs[-1] < 1e-7  # at dt = 5 ms; dt = 1 ms is ~600x smaller still


def test_derivatives_match_a_small_step() -> None:
    p = VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.18), drag_1_s=0.3,
                      rate_loop="pid", motor_tau_s=0.03)
    s = _tumbling_start(p)
    c = cmd_((0.3, -0.2, 0.1), 52.0)
    wind = (1.0, -0.5, 0.2)
    d = derivatives(0.0, s, c, p, wind)
    h = 1e-6
    s2 = step(s, c, h, p, wind)
    assert np.allclose((s2.p_W_m - s.p_W_m) / h, d.p_dot_W_m_s, atol=1e-5)
    assert np.allclose((s2.v_W_m_s - s.v_W_m_s) / h, d.v_dot_W_m_s2, atol=1e-4)
    assert np.allclose((s2.R_WB - s.R_WB) / h, d.R_dot_WB_1_s, atol=1e-5)
    assert np.allclose((s2.omega_B_rad_s - s.omega_B_rad_s) / h, d.omega_dot_B_rad_s2,
                       atol=1e-3)
    assert np.allclose((s2.motor_thrust_N - s.motor_thrust_N) / h, d.motor_thrust_dot_N_s,
                       atol=1e-2)
    assert np.allclose((s2.rate_int - s.rate_int) / h, d.rate_int_dot_1_s, atol=1e-6)
    # eq. (1b)/(2) at this state, by hand
    T = float(np.sum(s.motor_thrust_N))
    a = -T / 5.0 * s.R_WB @ E3 + G * E3 - 0.3 * (s.v_W_m_s - np.array(wind))
    assert np.allclose(d.v_dot_W_m_s2, a, atol=1e-12)


# --- drag, energy ------------------------------------------------------------------


def test_drag_terminal_velocity_and_wind() -> None:
    c_d = 0.5
    p = dataclasses.replace(PAPER, drag_1_s=c_d)
    wind = (2.0, -1.0, 0.0)
    s = run(initial_state(np.zeros(3), params=p), cmd_(T=0.0), p, 5e-3, 40.0, wind)
    # terminal: g = c (v - w) vertically; horizontally the vehicle moves with the air
    assert abs(s.v_W_m_s[2] - G / c_d) < 1e-6
    assert np.allclose(s.v_W_m_s[:2], wind[:2], atol=1e-6)


def test_ballistic_energy_conserved_and_drag_dissipates() -> None:
    def energy(s: PlantState) -> float:
        return 0.5 * float(s.v_W_m_s @ s.v_W_m_s) - G * float(s.p_W_m[2])

    s0 = initial_state(np.zeros(3), v_W_m_s=np.array([3.0, -1.0, -8.0]), params=PAPER)
    s = s0
    for _ in range(2000):
        s = step(s, cmd_((0.5, 0.2, -0.3), 0.0), 1e-3, PAPER)
    assert abs(energy(s) - energy(s0)) < 1e-9 * abs(energy(s0))
    p = dataclasses.replace(PAPER, drag_1_s=0.4)
    s, e_prev = s0, energy(s0)
    for _ in range(200):
        s = step(s, cmd_(T=0.0), 1e-2, p)
        assert energy(s) < e_prev
        e_prev = energy(s)
    assert all(np.all(np.isfinite(a)) for a in (s.p_W_m, s.v_W_m_s, s.R_WB))


# --- rate loops --------------------------------------------------------------------


def test_first_order_rate_loop_63_percent_at_tau() -> None:
    p = dataclasses.replace(PAPER, rate_loop="first_order", rate_tau_s=0.05)
    s = initial_state(np.zeros(3), params=p)
    s = run(s, cmd_((0.5, -1.0, 2.0), hover_thrust_N(p)), p, 1e-3, 0.05)
    assert np.allclose(s.omega_B_rad_s / np.array([0.5, -1.0, 2.0]), 1.0 - math.exp(-1.0),
                       atol=1e-9)


def _settle_time(p: VehicleParams, axis: int, dt: float = 1e-3, t_end: float = 1.5,
                 thrust: float | None = None) -> tuple[float, float]:
    """Last time the step response is outside +-10 % of 0.5 rad/s; worst off-axis rate."""
    w = [0.0, 0.0, 0.0]
    w[axis] = 0.5
    c = cmd_(tuple(w), hover_thrust_N(p) if thrust is None else thrust)
    s = initial_state(np.zeros(3), params=p)
    last_bad, off = 0.0, 0.0
    for _ in range(round(t_end / dt)):
        s = step(s, c, dt, p)
        if abs(s.omega_B_rad_s[axis] - 0.5) > 0.05:
            last_bad = s.t_s
        off = max(off, float(np.max(np.abs(np.delete(s.omega_B_rad_s, axis)))))
    return last_bad, off


@pytest.mark.parametrize("vehicle", ["paper_5kg", "iris_1.5kg"])
@pytest.mark.parametrize("motor_tau_s", [0.02, 0.035])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pid_rate_step_tracked_within_10pct_in_0_3s(vehicle: str, motor_tau_s: float,
                                                    axis: int) -> None:
    kw = SMALL if vehicle == "iris_1.5kg" else {"mass_kg": 5.0,
                                                 "inertia_kg_m2": (0.1, 0.1, 0.18)}
    p = VehicleParams(rate_loop="pid", motor_tau_s=motor_tau_s, **kw)  # default gains
    t_settle, off = _settle_time(p, axis)
    assert t_settle <= 0.3
    assert off < 0.05


def test_pid_stable_at_5ms_steps() -> None:
    p = VehicleParams(rate_loop="pid", motor_tau_s=0.02, mass_kg=5.0,
                      inertia_kg_m2=(0.1, 0.1, 0.18))
    t_fine, _ = _settle_time(p, 0, dt=1e-3)
    t_coarse, _ = _settle_time(p, 0, dt=5e-3)
    assert t_coarse <= 0.3
    assert abs(t_coarse - t_fine) <= 0.01


def test_pid_hover_holds_altitude() -> None:
    p = dataclasses.replace(PAPER, rate_loop="pid", motor_tau_s=0.03)
    p0 = np.array([0.0, 0.0, -4.0])
    s = run(initial_state(p0, params=p), cmd_(T=hover_thrust_N(p)), p, 1e-3, 10.0)
    assert abs(s.p_W_m[2] - p0[2]) < 0.05
    assert np.max(np.abs(s.p_W_m - p0)) < 0.05
    assert np.allclose(s.motor_thrust_N, 5.0 * G / 4.0, atol=1e-9)


def test_mixer_saturation_keeps_attitude_control() -> None:
    p = dataclasses.replace(PAPER, rate_loop="pid", motor_tau_s=0.03)
    full = 4.0 * p.max_thrust_per_motor_N
    for axis in (0, 1):  # at 100 % collective the mixer gives up thrust for roll/pitch
        t_settle, off = _settle_time(p, axis, thrust=full)
        assert t_settle <= 0.3
        assert off < 0.05
    # roll and yaw demanded together at full throttle: roll wins
    s = initial_state(np.zeros(3), params=p)
    s = run(s, cmd_((2.0, 0.0, 2.0), full), p, 1e-3, 0.4)
    assert s.omega_B_rad_s[0] > 1.8
    assert s.omega_B_rad_s[2] < s.omega_B_rad_s[0]
    assert np.all(s.motor_thrust_N <= p.max_thrust_per_motor_N + 1e-12)
    assert np.all(s.motor_thrust_N >= 0.0)


def test_mix_quad_x_px4_airmode_off() -> None:
    # unsaturated: exact linear mix (PX4 quad X: roll -/+0.707, pitch +/-0.707, yaw +-1)
    out = mix_quad_x(0.1, 0.2, 0.05, 0.5)
    s2 = math.sqrt(0.5)
    expect = [0.5 - 0.1 * s2 + 0.2 * s2 + 0.05, 0.5 + 0.1 * s2 - 0.2 * s2 + 0.05,
              0.5 + 0.1 * s2 + 0.2 * s2 - 0.05, 0.5 - 0.1 * s2 - 0.2 * s2 - 0.05]
    assert np.allclose(out, expect, atol=1e-15)
    # high thrust: thrust is reduced, the roll differential is kept exactly
    out = mix_quad_x(0.4, 0.0, 0.0, 0.95)
    assert max(out) == pytest.approx(1.0)
    assert out[2] - out[0] == pytest.approx(2 * 0.4 * s2)
    # low thrust: airmode off never raises thrust; roll is scaled down instead
    out = mix_quad_x(0.4, 0.0, 0.0, 0.05)
    assert min(out) == pytest.approx(0.0)
    assert np.mean(out) <= 0.05 + 1e-12
    # yaw is the first to go: full roll differential kept, yaw differential cut
    out = mix_quad_x(0.5, 0.0, 1.0, 0.5)
    assert (out[1] + out[2]) - (out[0] + out[3]) == pytest.approx(4 * 0.5 * s2)
    assert 0.0 < (out[0] + out[1]) - (out[2] + out[3]) < 0.6
    assert all(0.0 <= o <= 1.0 for o in out)


# --- thrust mapping, hover, accelerometer -------------------------------------------


@pytest.mark.parametrize("expo", [0.0, 0.3, 0.65, 1.0])
def test_throttle_thrust_round_trip(expo: float) -> None:
    p = dataclasses.replace(PAPER, thrust_expo=expo)
    thr = np.linspace(0.0, 1.0, 101)
    T = np.array([throttle_to_thrust_N(x, p) for x in thr])
    assert T[0] == 0.0
    assert T[-1] == pytest.approx(4.0 * p.max_thrust_per_motor_N)
    assert np.all(np.diff(T) > 0.0)
    back = np.array([thrust_to_throttle(x, p) for x in T])
    assert np.max(np.abs(back - thr)) < 1e-12
    # the curve: frac = (1 - e) thr + e thr^2
    assert throttle_to_thrust_N(0.5, p) == pytest.approx(100.0 * ((1 - expo) * 0.5 + expo / 4))


def test_thrust_scale_models_thrust_error() -> None:
    p = dataclasses.replace(PAPER, thrust_scale=0.9)
    assert hover_thrust_N(p) == pytest.approx(5.0 * G / 0.9)
    s = run(initial_state(np.zeros(3), params=p), cmd_(T=hover_thrust_N(p)), p, 1e-3, 2.0)
    assert np.max(np.abs(s.p_W_m)) < 1e-9
    s = run(initial_state(np.zeros(3), params=p), cmd_(T=5.0 * G), p, 1e-3, 2.0)
    assert s.v_W_m_s[2] == pytest.approx(0.1 * G * 2.0, rel=1e-9)  # sinks at 0.1 g


def test_specific_force_is_accelerometer_reading() -> None:
    s = initial_state(np.zeros(3), params=PAPER)
    assert np.allclose(specific_force_B_m_s2(s, PAPER), [0.0, 0.0, -G], atol=1e-12)
    s = run(s, cmd_(T=0.0), PAPER, 1e-3, 0.01)  # free fall reads zero
    assert np.allclose(specific_force_B_m_s2(s, PAPER), 0.0, atol=1e-12)
    # tilted, drag-free: thrust only, along -z_B; with drag: R^T a_drag is added
    p = dataclasses.replace(PAPER, drag_1_s=0.5)
    R = euler_to_R_WB(0.3, 0.0, 0.0)
    s = initial_state(np.zeros(3), R, np.array([2.0, 0.0, 0.0]), params=p)
    f = specific_force_B_m_s2(s, p, (1.0, 0.0, 0.0))
    expect = -G * E3 + R.T @ (-0.5 * np.array([1.0, 0.0, 0.0]))
    assert np.allclose(f, expect, atol=1e-12)


def test_motor_lag_in_ideal_model() -> None:
    p = dataclasses.replace(PAPER, motor_tau_s=0.05)
    s = initial_state(np.zeros(3), params=p)
    T1 = 60.0
    s = run(s, cmd_(T=T1), p, 1e-3, 0.05)
    T0 = 5.0 * G
    assert float(np.sum(s.motor_thrust_N)) == pytest.approx(T1 + (T0 - T1) * math.exp(-1.0),
                                                            rel=1e-9)
    # thrust is limited to [0, 4 max]
    s = run(s, cmd_(T=1e4), p, 1e-3, 1.0)
    assert float(np.sum(s.motor_thrust_N)) <= 4.0 * p.max_thrust_per_motor_N + 1e-9


# --- bad input ---------------------------------------------------------------------


@pytest.mark.parametrize("w, T, field", [
    ((np.nan, 0.0, 0.0), 10.0, "omega_sp_B_rad_s"),
    ((0.0, np.inf, 0.0), 10.0, "omega_sp_B_rad_s"),
    ((0.0, 0.0, 0.0), np.nan, "thrust_sp_N"),
    ((0.0, 0.0, 0.0), -np.inf, "thrust_sp_N"),
])
def test_non_finite_command_raises_naming_field(w: tuple[float, ...], T: float,
                                                field: str) -> None:
    with pytest.raises(ValueError, match=field):
        PlantCommand(np.array(w), T)


def test_other_bad_inputs() -> None:
    s = initial_state(np.zeros(3), params=PAPER)
    c = cmd_(T=10.0)
    with pytest.raises(ValueError, match="omega_sp_B_rad_s"):
        PlantCommand(np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="wind_W_m_s"):
        step(s, c, 1e-3, PAPER, (0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="dt_s"):
        step(s, c, 0.0, PAPER)
    with pytest.raises(ValueError, match="dt_s"):
        step(s, c, float("nan"), PAPER)
    with pytest.raises(ValueError, match="params"):
        initial_state(np.zeros(3))
    with pytest.raises(ValueError, match="R_WB"):
        initial_state(np.zeros(3), 2.0 * np.eye(3), params=PAPER)
    with pytest.raises(ValueError, match="p_W_m"):
        initial_state(np.array([0.0, np.nan, 0.0]), params=PAPER)
    with pytest.raises(ValueError, match="mass_kg"):
        VehicleParams(mass_kg=0.0, inertia_kg_m2=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="inertia_kg_m2"):
        VehicleParams(mass_kg=1.0, inertia_kg_m2=(0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="rate_loop"):
        VehicleParams(mass_kg=1.0, inertia_kg_m2=(0.1, 0.1, 0.1), rate_loop="magic")
    with pytest.raises(ValueError, match="motor_tau_s"):
        VehicleParams(mass_kg=1.0, inertia_kg_m2=(0.1, 0.1, 0.1), rate_loop="pid")
    with pytest.raises(ValueError, match="throttle"):
        throttle_to_thrust_N(1.2, PAPER)
    with pytest.raises(ValueError, match="thrust_N"):
        thrust_to_throttle(-1.0, PAPER)
    fo = dataclasses.replace(PAPER, rate_loop="first_order", rate_tau_s=0.01)
    with pytest.raises(ValueError, match="too large"):
        step(initial_state(np.zeros(3), params=fo), c, 0.05, fo)
    # state arrays are read-only
    with pytest.raises(ValueError):
        s.p_W_m[0] = 1.0


def test_states_are_immutable_and_replace_recomputes() -> None:
    p = dataclasses.replace(PAPER, mass_kg=2.0)
    assert hover_thrust_N(p) == pytest.approx(2.0 * G)
    s = initial_state(np.zeros(3), params=p)
    s2 = step(s, cmd_(T=0.0), 1e-3, p)
    assert s.t_s == 0.0 and s2.t_s == pytest.approx(1e-3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t_s = 1.0  # type: ignore[misc]
