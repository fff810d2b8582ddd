"""Frames used at their capture time (issue 11, part 5; docs/derivation.md section 9):
the camera timing model (latency jitter, frame drops) of the simulator and the emulator,
the law's prediction of a delayed frame over its age, and the age in the input record."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.config import load_controller
from companion.configtools import load_yaml
from companion.daemon import logmsgs
from companion.daemon.hover_adapt import HoverAdaptParams
from companion.daemon.lawrun import TickInput
from companion.ibvs.features import (
    Features,
    bearings_from_points,
    compute_features,
    image_length_scale,
)
from companion.ibvs.law import LawInput, init_state, predicted_q, step
from companion.ibvs.observer import FilterState, GainCoefficients, gain_matrices
from sim_bridge.emulator import Emulator
from sim_bridge.emulator_config import load_emulator
from sim_bridge.frame_timing import FrameTiming
from sim_bridge.simulate import SimResult, load_scenario, run
from sim_bridge.world_config import SensingParams, WorldConfigError, load_world

MARKS = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])
ETA = np.array([1.0, 0.0, 0.0])


# ------------------------------------------------------------------ the timing model
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frame_timing_jitter_drops_and_order(seed: int) -> None:
    sens = SensingParams(camera_latency_s=0.03, camera_latency_jitter_s=0.2,
                         frame_drop_prob=0.1)
    caps = np.arange(3000) / 30.0
    ft = FrameTiming(sens, seed)
    got = [ft.deliver_at(float(t)) for t in caps]
    kept = [(t, d) for t, d in zip(caps, got, strict=True) if d is not None]
    # 10 % of 3000 lost: binomial sd 16.4 frames, 4 sd either side
    assert abs((len(caps) - len(kept)) - 300) < 66
    lat = np.array([d - t for t, d in kept])
    deliver = np.array([d for _, d in kept])
    assert np.all(np.diff(deliver) >= 0.0)  # in capture order
    # a frame's own latency is U(0.03, 0.23); waiting for an earlier frame (captured
    # before it, delivered by 0.23 s after that) never takes it past 0.23 s either
    assert lat.min() >= 0.03 - 1e-12 and lat.max() <= 0.23 + 1e-12
    # held back behind late frames, most are late: 200 ms of jitter at 30 fps puts the
    # median near 0.17 s, yet the frames that are not held back reach the low end
    assert np.mean(lat < 0.08) > 0.02 and np.quantile(lat, 0.98) > 0.21
    assert 0.14 < np.median(lat) < 0.2
    # reproducible from the seed
    ft2 = FrameTiming(sens, seed)
    assert [ft2.deliver_at(float(t)) for t in caps] == got


def test_frame_timing_without_jitter_is_the_fixed_latency() -> None:
    ft = FrameTiming(SensingParams(camera_latency_s=0.03), 0)
    assert [ft.deliver_at(t) for t in (0.0, 0.5, 1.0)] == [0.03, 0.53, 1.03]


@pytest.mark.parametrize("key,value", [("camera_latency_jitter_s", -0.01),
                                       ("camera_latency_jitter_s", float("nan")),
                                       ("frame_drop_prob", 0.95)])
def test_sensing_timing_keys_are_validated(key: str, value: float) -> None:
    doc = load_yaml("configs/realistic.yaml")
    doc["sensing"][key] = value
    with pytest.raises(WorldConfigError, match=f"sensing.*{key}"):
        load_world(doc)


def test_emulator_schedules_frames_with_the_sensing_jitter_and_drops() -> None:
    base = load_emulator(None)[1]
    doc = {**base, "sensing": {**base.get("sensing", {}), "camera_latency_s": 0.03,
                               "camera_latency_jitter_s": 0.2, "frame_drop_prob": 0.1},
           "faults": {"seed": 3, "events": []}}

    def jobs(n_steps: int) -> list[tuple[float, float, bool]]:
        cfg, d = load_emulator(doc)
        e = Emulator(load_world(d), cfg)
        out = []
        for _ in range(n_steps):  # 1 kHz
            e.step()
            j = e.frame_due()
            if j is not None:
                out.append((j.t_capture_s, j.t_publish_s, j.drop))
        return out

    a = jobs(6000)
    assert a[:61] == jobs(2000)  # deterministic for a seed
    assert len(a) == 181
    drops = sum(d for _, _, d in a)
    assert 4 <= drops <= 34  # 10 % of 181: mean 18, sd 4.0, 4 sd either side
    lat = np.array([p - c for c, p, d in a if not d])
    assert lat.min() >= 0.03 - 1e-9 and lat.max() <= 0.23 + 1e-9
    assert np.quantile(lat, 0.9) > 0.19
    pub = [p for _, p, d in a if not d]
    assert pub == sorted(pub)  # a stream does not overtake


# ------------------------------------------------------------------ the prediction
def _features(xi: np.ndarray) -> Features:
    return compute_features(bearings_from_points(MARKS, xi, np.eye(3)), ETA)


def test_predicted_q_is_second_order_in_the_age() -> None:
    """A vehicle at constant acceleration: the frame captured tau ago, predicted with
    the true W and F, matches the current q to O(tau^2) (only Q's own change over tau is
    left out): under 3 % of the frame's offset at 200 ms, and a quarter of it at half
    the age (order 2, within 10 %)."""
    l_m = image_length_scale(MARKS)
    xi, V, A = np.array([-4.0, -1.0, -3.5]), np.array([0.4, 0.3, -0.2]), np.array([0.3, -0.2,
                                                                                    0.1])
    x = np.zeros((6, 3))
    x[2], x[4] = V / l_m, A / l_m  # W1 = W, F1 = F (W2 = F2 = 0: a^ plays no part)
    q_now = _features(xi).q
    errs = []
    for tau in (0.2, 0.1):
        f_cap = _features(xi - V * tau + 0.5 * A * tau**2)
        err = float(np.linalg.norm(predicted_q(f_cap, FilterState(x), 0.2, tau) - q_now))
        assert err < 0.03 * float(np.linalg.norm(f_cap.q - q_now))
        errs.append(err)
    assert 0.225 < errs[1] / errs[0] < 0.275


def _session(cfg_overrides: dict[str, float], ages: list[float]) -> list[np.ndarray]:
    """Law steps on a drifting vehicle with the given frame ages: the setpoints."""
    cfg = load_controller("configs/realistic.yaml", cfg_overrides)
    lp = cfg.law_params()
    rho0, a0 = cfg.initial_estimates()
    xi0 = np.array([-4.5, -2.0, -4.0])
    s = init_state(LawInput(0.0, _features(xi0), np.eye(3), np.zeros(3)), lp,
                   cfg.hover_thrust_N, rho0, a0)
    out = []
    for k, age in enumerate(ages, start=1):
        f = _features(xi0 + 0.01 * k * np.array([1.0, 1.0, 0.5]))
        o = step(s, LawInput(0.02 * k, f, np.eye(3), np.zeros(3), age), lp)
        s = o.state
        out.append(np.r_[o.setpoint.omega_B_rad_s, o.setpoint.thrust_N, o.state.filt.x.ravel()])
    return out


def test_zero_age_is_the_papers_step_bit_for_bit() -> None:
    ages = [0.0] * 40
    on = _session({}, ages)
    off = _session({"frame_prediction_max_s": 0.0}, ages)
    assert all(np.array_equal(a, b) for a, b in zip(on, off, strict=True))
    # an age with the prediction off is the paper's step too; with it on it is not
    jit = list(0.03 + 0.2 * np.random.default_rng(0).random(40))
    assert all(np.array_equal(a, b) for a, b in zip(
        _session({"frame_prediction_max_s": 0.0}, jit), off, strict=True))
    pred = _session({}, jit)
    assert max(float(np.max(np.abs(a - b))) for a, b in zip(pred, off, strict=True)) > 1e-4


def test_age_beyond_the_limit_is_clipped_and_a_bad_age_refused() -> None:
    a = _session({"frame_prediction_max_s": 0.1}, [0.1] * 20)
    b = _session({"frame_prediction_max_s": 0.1}, [0.4] * 20)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    with pytest.raises(ValueError, match="frame age is not finite"):
        _session({}, [float("nan")])
    with pytest.raises(ValueError, match="frame_prediction_max_s"):
        load_controller("configs/realistic.yaml", {"frame_prediction_max_s": -0.1})


def test_the_age_is_in_the_input_record() -> None:
    p = np.float32(bearings_from_points(MARKS, np.array([-4.5, -2, -4]), np.eye(3)))
    inp = TickInput(12.34, (0.01, 0.02, 0.03), (0.1, 0.2, 0.3), p.astype(float), 0.36,
                    False, float(np.float32(0.137)))
    m = logmsgs.input_message(inp)
    back = logmsgs.parse_input(m.time_usec, np.asarray(m.data, dtype=np.float32))
    assert back.age_s == inp.age_s and np.array_equal(back.p_B, inp.p_B)
    # a record from before the age was logged (index 57 = 0) is a current frame
    old = replace(inp, age_s=0.0)
    assert logmsgs.parse_input(m.time_usec, np.asarray(
        logmsgs.input_message(old).data, dtype=np.float32)).age_s == 0.0


# ------------------------------------------------------------------ closed loop
def _flight(latency_s: float, predict: bool, jitter_s: float = 0.0, drop: float = 0.0,
            seed: int = 0) -> SimResult:
    """6 s of the realistic scenario through the daemon's tick, noise-free (the timing
    alone differs between runs), physics at 250 Hz (fast; the rate loop's 50 ms and the
    camera's 30 fps are resolved). The in-flight hover estimate is off: it answers the
    vertical path, which a delay shifts, and would move the thrust by 0.1 N between two
    flights for a reason that is not the frames' timing (measured: 0.10 N with it). The
    frame's roll and pitch from the target are off too: in these 6 s their filter
    converges on the scene's 0.15 deg attitude bias with gains that rise as it counts
    new frames, whose ticks a delay shifts (measured: a^ 0.0022 apart with it, 0.0018
    without; the fix of a delayed frame is itself exact, companion.ibvs.tilt). So is the
    attitude tracking's integral: it takes up the 50 ms rate loop's lag over the
    manoeuvre, which the delay shifts (measured: a^ 0.00204 apart with it)."""
    sc = load_scenario("configs/realistic.yaml",
                       {"frame_prediction_max_s": 0.5 if predict else 0.0,
                        "heading.tilt_gain_1_s": 0.0})
    sens = replace(sc.world.sensing, feature_noise_rad=0.0, gyro_noise_rad_s=0.0,
                   climb_noise_m_s=0.0, physics_rate_hz=250.0, camera_latency_s=latency_s,
                   camera_latency_jitter_s=jitter_s, frame_drop_prob=drop)
    sc = replace(sc, world=replace(sc.world, sensing=sens),
                 simulation=replace(sc.simulation, duration_s=6.0, seed=seed),
                 daemon=replace(sc.daemon, hover_adapt=HoverAdaptParams(enabled=False),
                                attitude_tracking_integral_1_s2=0.0))
    r = run(sc)
    assert r.failsafe_cause is None and r.fault is None
    return r


def _deviation(r: SimResult, ref: SimResult) -> dict[str, float]:
    """The largest difference of two flights tick by tick from their engage (a delayed
    camera engages later by its delay: the vehicle hovers until then)."""
    n = min(len(r.t_s), len(ref.t_s))
    return {"p": float(np.max(np.linalg.norm(r.p_W_m[:n] - ref.p_W_m[:n], axis=1))),
            "T": float(np.max(np.abs(r.thrust_sp_N[:n] - ref.thrust_sp_N[:n]))),
            "w": float(np.max(np.linalg.norm(r.omega_sp_B_rad_s[:n]
                                             - ref.omega_sp_B_rad_s[:n], axis=1))),
            "a": float(np.max(np.abs(r.a_hat[:n] - ref.a_hat[:n])))}


@pytest.fixture(scope="module")
def no_delay() -> SimResult:
    return _flight(0.0, True)


def test_a_known_delay_predicted_commands_as_without_delay(no_delay: SimResult) -> None:
    """A constant 100 ms camera delay with the prediction commands what the delay-free
    flight commands: thrust within 0.05 N (0.1 % of hover), rates within 0.08 rad/s (8 %
    of their limit), a^ within 1 % of a; without it the thrust is 0.14 N and the rates
    0.21 rad/s off. The path itself lags by about the delay (the information is 100 ms
    old; 0.43 m/s peak speed): within 0.1 m either way."""
    on = _deviation(_flight(0.1, True), no_delay)
    off = _deviation(_flight(0.1, False), no_delay)
    assert on["T"] < 0.05 and on["w"] < 0.08 and on["a"] < 0.002
    assert off["T"] > 2.0 * on["T"] and off["w"] > 2.0 * on["w"]
    assert on["p"] < 0.1 and off["p"] < 0.1


@pytest.mark.parametrize("seed", [0, 1])
def test_jitter_and_drops_inject_no_jumps(no_delay: SimResult, seed: int) -> None:
    """30 ms + U(0, 200 ms) latency and 10 % of the frames lost, against the delay-free
    flight: with the prediction the rates stay within half their limit of it (without,
    the timing swings them by the whole 1 rad/s limit), the thrust within 0.35 N and
    a^ within 2.5 % of a = 0.2 (without: 0.44-0.49 N and 5-7 %)."""
    on = _deviation(_flight(0.03, True, 0.2, 0.1, seed), no_delay)
    off = _deviation(_flight(0.03, False, 0.2, 0.1, seed), no_delay)
    assert on["w"] < 0.5 and on["T"] < 0.35 and on["a"] < 0.005
    assert off["w"] > 1.5 * on["w"] and off["a"] > 1.5 * on["a"]


def observer_error_matrix(coeffs: GainCoefficients, s: float, tau_s: float) -> np.ndarray:
    """The observer's error dynamics along an eigen-direction ``s`` of Q with a frame
    ``tau_s`` old predicted as the law does (docs/derivation.md section 9):
    ``d/dt (q~, W~, F~) = E (q~, W~, F~)``, ``E = A - g C_tau``, ``A`` the chain
    ``q' = -s W, W' = F``, ``g`` the gains of (10) on Q = s I, ``C_tau = (1, tau s,
    -tau^2 s / 2)`` (the predicted innovation)."""
    A1, A2, A3 = (float(M[0, 0]) for M in gain_matrices(coeffs, s * np.eye(3)))
    chain = np.array([[0.0, -s, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    return chain - np.outer([-A1, -A2, -A3], [1.0, tau_s * s, -0.5 * tau_s**2 * s])


def test_predicted_innovation_keeps_the_observer_exponentially_stable() -> None:
    """The shipped pole placement (all poles at -omega without delay; omega = 1.004 1/s at
    the realistic scene, section 10): for every Q eigenvalue in [0.1, 10] and a frame up
    to frame_prediction_max_s = 0.5 s old the observer error still decays, its slowest
    pole no slower than -0.5 1/s (computed: -0.52); at tau = 0 the matrix is the paper's
    error dynamics (14) with its triple pole at -omega."""
    cfg = load_controller("configs/realistic.yaml")
    c = cfg.law_params().coeffs
    w = cfg.observer_gains.bandwidth_rad_s
    assert cfg.frame_prediction_max_s == 0.5 and w == pytest.approx(0.401637 / 0.4, rel=1e-5)
    for s in np.geomspace(0.1, 10.0, 40):
        assert np.allclose(np.linalg.eigvals(observer_error_matrix(c, s, 0.0)).real, -w,
                           atol=1e-4)
        for tau in np.linspace(0.02, 0.5, 13):
            assert np.linalg.eigvals(observer_error_matrix(c, s, tau)).real.max() < -0.5


def test_predicted_q_of_a_batch_is_each_vehicles() -> None:
    """The basin's batch path and the one-vehicle fast path give the same prediction."""
    f = _features(np.array([-4.0, -1.0, -3.0]))
    x = np.random.default_rng(0).normal(size=(6, 3))
    one = predicted_q(f, FilterState(x), 0.21, 0.13)
    fb = compute_features(np.stack([f.p_B, f.p_B]), np.stack([f.n_B, f.n_B]))
    two = predicted_q(fb, FilterState(np.stack([x, x])), np.array([0.21, 0.21]), 0.13)
    want = f.q - f.Q @ (0.13 * (x[2] + 0.21 * x[3]) - 0.5 * 0.13**2 * (x[4] + 0.21 * x[5]))
    assert np.allclose(one, want, rtol=0, atol=1e-14) and np.allclose(two, want, atol=1e-14)
