"""The SITL camera bridge's pure parts: geodetic <-> local NED in the autopilots' own
small-area projections, ArduPilot's / PX4's ground-truth messages decoded, the scene
shift, and the complementary pose filter (known answers)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.frames import (
    EARTH_RADIUS_ARDUPILOT_M,
    EARTH_RADIUS_PX4_M,
    geodetic_from_ned,
    ned_from_geodetic,
)
from sim_bridge.sitl_truth import (
    FilterParams,
    Pose,
    Scene,
    TruthError,
    TruthSample,
    default_origin_W_m,
    filter_step,
    sample_from_hil_state_quaternion,
    sample_from_sim_state,
)

LAT0, LON0, ALT0 = -35.363262, 149.165237, 584.0  # ArduPilot's CMAC home


def test_ned_from_geodetic_known_answers() -> None:
    # ArduPilot: LATLON_TO_M = 0.011131884502145034 m per 1e-7 deg
    n = ned_from_geodetic(LAT0 + 1e-7, LON0, ALT0, LAT0, LON0, ALT0, EARTH_RADIUS_ARDUPILOT_M)
    assert n[0] == pytest.approx(0.011131884502145034, rel=1e-6)  # float64 of 35 deg + 1e-7
    # east scales with cos(lat): at 60 deg half of the north metre per degree
    e = ned_from_geodetic(60.0, 1.0, 10.0, 60.0, 0.0, 12.0, EARTH_RADIUS_PX4_M)
    assert e[1] == pytest.approx(EARTH_RADIUS_PX4_M * math.radians(1.0) * 0.5, rel=1e-12)
    assert e[0] == 0.0 and e[2] == pytest.approx(2.0)  # 2 m lower: +2 m down
    # across the antimeridian: 0.2 deg apart, not 359.8
    w = ned_from_geodetic(0.0, -179.9, 0.0, 0.0, 179.9, 0.0, EARTH_RADIUS_PX4_M)
    assert w[1] == pytest.approx(EARTH_RADIUS_PX4_M * math.radians(0.2), rel=1e-9)
    # round trip to well below a millimetre over 100 m
    p = np.array([73.2, -41.9, -12.5])
    back = ned_from_geodetic(*geodetic_from_ned(p, LAT0, LON0, ALT0, EARTH_RADIUS_PX4_M),
                             LAT0, LON0, ALT0, EARTH_RADIUS_PX4_M)
    assert np.abs(back - p).max() < 1e-6


def test_sim_state_and_hil_state_quaternion_decoded() -> None:
    q = [math.cos(0.1), 0.0, 0.0, math.sin(0.1)]
    # ArduPilot fills the float lat/lon with degE7 too; lat_int/lon_int are the exact ints
    m = mav.MAVLink_sim_state_message(*q, 0.0, 0.0, 0.2, 0, 0, -9.8, 0.01, 0.02, 0.03,
                                      LAT0 * 1e7, LON0 * 1e7, 590.25, 0, 0, 0.5, -0.25, 0.1,
                                      round(LAT0 * 1e7), round(LON0 * 1e7))
    s = sample_from_sim_state(m, 12.5)
    # the mean of lat_int's one-short quirk (0.31 of 1e-7 deg away from zero) added back
    assert (s.lat_deg * 1e7, s.lon_deg * 1e7, s.alt_m) == pytest.approx(
        (round(LAT0 * 1e7) - 0.31, round(LON0 * 1e7) + 0.31, 590.25), abs=1e-6)
    assert s.t_boot_s == 12.5 and np.allclose(s.v_ned_m_s, [0.5, -0.25, 0.1])
    assert np.allclose(s.omega_B_rad_s, [0.01, 0.02, 0.03]) and np.allclose(s.q_wxyz, q)
    old = mav.MAVLink_sim_state_message(*q, 0, 0, 0, 0, 0, 0, 0, 0, 0, LAT0 * 1e7,
                                        LON0 * 1e7, 590.0, 0, 0, 0, 0, 0)  # no *_int
    assert sample_from_sim_state(old, 0.0).lat_deg == pytest.approx(LAT0, abs=1e-6)
    h = mav.MAVLink_hil_state_quaternion_message(0, q, 0.01, 0.02, 0.03, 473977420,
                                                 85455940, 488123, 51, -26, 10, 0, 0,
                                                 0, 0, 0)
    s = sample_from_hil_state_quaternion(h, 3.0)
    # PX4 truncates each double towards zero: half a quantum is added back, away from 0
    assert (s.lat_deg, s.lon_deg, s.alt_m) == pytest.approx(
        (47.39774205, 8.54559405, 488.1235), abs=1e-10)
    assert np.allclose(s.v_ned_m_s, [0.515, -0.265, 0.105])
    # ArduPilot, with the origin known: offsets (1e-7 deg) and the altitude (cm) were
    # truncated towards zero, and lat_int / lon_int land one short (towards zero) for
    # 31 % of values: over many Location values the decoded offset is unbiased
    o = (LAT0, LON0, ALT0)
    errs = []
    for k in range(-400, 400):
        true_n = k * 0.37 + 0.123  # offsets in 1e-7 deg, spread over many quanta
        lat_L = round(LAT0 * 1e7) + int(true_n)  # Location.offset: truncation
        lon_L = round(LON0 * 1e7) + int(-true_n)
        m2 = mav.MAVLink_sim_state_message(*q, 0, 0, 0, 0, 0, 0, 0, 0, 0, lat_L, lon_L,
                                           590.25, 0, 0, 0, 0, 0, int(lat_L * 1e-7 * 1e7),
                                           int(lon_L * 1e-7 * 1e7))  # as SITL.cpp fills
        s2 = sample_from_sim_state(m2, 0.0, o)
        errs.append((s2.lat_deg * 1e7 - round(LAT0 * 1e7) - true_n,
                     s2.lon_deg * 1e7 - round(LON0 * 1e7) + true_n))
    e = np.array(errs)
    assert np.abs(e.mean(axis=0)).max() < 0.1  # in 1e-7 deg: < 1.1 mm of bias
    assert np.abs(e).max() < 1.5  # within 1.5 quanta, every one
    assert s2.alt_m == pytest.approx(590.255)
    bad = mav.MAVLink_sim_state_message(2.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                        0, 0, 0, 0, 0, 1, 1)
    with pytest.raises(TruthError, match="quaternion norm"):
        sample_from_sim_state(bad, 0.0)


def _scene() -> Scene:
    return Scene(LAT0, LON0, ALT0, default_origin_W_m(np.array([-4.5, -2.0, -4.0])),
                 EARTH_RADIUS_ARDUPILOT_M)


def test_scene_puts_the_origin_below_the_start() -> None:
    sc = _scene()
    assert sc.origin_W_m == (-4.5, -2.0, 0.0)
    assert np.allclose(sc.world_of(LAT0, LON0, ALT0), [-4.5, -2.0, 0.0])
    p = np.array([-3.0, 0.0, -3.0])  # the desired pose
    assert np.abs(sc.world_of(*sc.geodetic_of(p)) - p).max() < 1e-8  # float64 of 149 deg: 3 nm
    assert np.allclose(sc.local_of(p), [1.5, 2.0, -3.0])


def _truth(t: float, p: np.ndarray, v: np.ndarray, sc: Scene, quantise: bool) -> TruthSample:
    lat, lon, alt = sc.geodetic_of(p)
    if quantise:  # as ArduPilot's Location: int 1e-7 deg, int cm
        lat, lon, alt = round(lat * 1e7) * 1e-7, round(lon * 1e7) * 1e-7, round(alt * 100) / 100
    return TruthSample(t, lat, lon, alt, v, np.array([1.0, 0, 0, 0]), np.zeros(3))


def test_filter_pulls_an_offset_to_the_fix_at_the_known_rate() -> None:
    """Exact velocity and exact fixes, the estimate starting 0.2 m off: the error decays
    exactly as (tau / (tau + dt))^n."""
    sc, par, dt = _scene(), FilterParams(tau_s=2.0), 0.02
    v = np.array([0.3, -0.1, 0.05])
    p0 = np.array([-4.0, -1.0, -3.0])
    e0 = np.array([0.2, 0.0, 0.0])
    est = Pose(0.0, p0 + e0, v, np.eye(3), np.zeros(3))
    for k in range(1, 101):
        est = filter_step(est, _truth(k * dt, p0 + v * k * dt, v, sc, False), sc, par)
    want = 0.2 * (2.0 / 2.02) ** 100  # 0.0739 m
    assert np.linalg.norm(est.p_W_m - (p0 + v * 100 * dt)) == pytest.approx(want, rel=1e-6)
    assert est.restarts == 0


def test_filter_averages_the_quantisation_of_a_moving_vehicle() -> None:
    """ArduPilot's 1.1 cm / 1 cm quantised fixes, exact velocity: the raw fix is
    0.3 cm RMS off; the requirement (a fraction of a pixel at 3 m, 1 cm = 1.3 px) is the
    filtered position within a third of that."""
    sc, par, dt = _scene(), FilterParams(tau_s=2.0), 0.02
    est, raw, filt = None, [], []
    for k in range(2000):  # 40 s of a slow figure: 0.2 m amplitude, 0.1-0.2 m/s
        t = k * dt
        p = np.array([-3.0 + 0.2 * math.sin(0.5 * t), 0.2 * math.sin(0.7 * t), -3.0 + 0.1 * t / 40])
        v = np.array([0.1 * math.cos(0.5 * t), 0.14 * math.cos(0.7 * t), 0.1 / 40])
        s = _truth(t, p, v, sc, True)
        est = filter_step(est, s, sc, par)
        if t > 10.0:  # after 5 tau
            raw.append(sc.world_of(s.lat_deg, s.lon_deg, s.alt_m) - p)
            filt.append(est.p_W_m - p)
    rms_raw = float(np.sqrt(np.mean(np.square(raw))))
    rms = float(np.sqrt(np.mean(np.square(filt))))
    assert 0.0025 < rms_raw < 0.0035
    assert rms < rms_raw / 3.0, (rms, rms_raw)


def test_filter_restarts_on_a_gap_or_a_jump_and_extrapolates() -> None:
    sc = _scene()
    v = np.array([1.0, 0.0, 0.0])
    a = filter_step(None, _truth(0.0, np.array([-4.0, 0, -3]), v, sc, False), sc)
    b = filter_step(a, _truth(1.0, np.array([-3.0, 0, -3]), v, sc, False), sc)  # 1 s gap
    assert b.restarts == 1 and np.allclose(b.p_W_m, [-3.0, 0, -3])
    c = filter_step(b, _truth(1.02, np.array([-2.0, 0, -3]), v, sc, False), sc)  # 1 m jump
    assert c.restarts == 2 and np.allclose(c.p_W_m, [-2.0, 0, -3])
    w = Pose(5.0, np.zeros(3), v, np.eye(3), np.array([0.0, 0.0, 0.5]))
    x = w.at(5.1)
    assert np.allclose(x.p_W_m, [0.1, 0, 0]) and x.t_boot_s == pytest.approx(5.1)
    assert math.atan2(x.R_WB[1, 0], x.R_WB[0, 0]) == pytest.approx(0.05)
    assert w.at(9.0).t_boot_s == pytest.approx(5.2)  # at most 0.2 s ahead


def test_filter_starts_as_the_mean_of_its_fixes_until_its_memory_reaches_tau() -> None:
    """Exact velocity, fixes off by known offsets: after a (re)start the estimate is
    exactly the mean of the velocity-compensated fixes (a start on the first fix alone
    kept its error, decaying only with tau); from n = (tau + dt) / dt on, the tau pull."""
    sc, par, dt = _scene(), FilterParams(tau_s=0.2), 0.02  # memory full at n = 11
    v = np.array([0.4, 0.2, 0.0])
    p0 = np.array([-4.0, -1.0, -3.0])
    rng = np.random.default_rng(3)
    e = rng.uniform(-0.01, 0.01, (30, 3))  # 1 cm: a quantised fix's size of error
    est = None
    for k in range(30):
        p = p0 + v * k * dt
        est = filter_step(est, _truth(k * dt, p + e[k], v, sc, False), sc, par)
        if k < 10:  # n = k + 1 fixes; 1/n > dt / (tau + dt) = 1/11
            assert est.fixes == k + 1
            # float64 geodetic round trip: 1e-9 m
            assert np.allclose(est.p_W_m - p, e[: k + 1].mean(axis=0), atol=1e-9), k
    assert est is not None and est.fixes is None  # settled: the tau pull alone
    jump = filter_step(est, _truth(0.6, p0 + np.array([2.0, 0, 0]), v, sc, False), sc, par)
    assert jump.restarts == 1 and jump.fixes == 1  # a restart grows its memory again


def test_bridge_renders_frames_only_after_its_filter_averaged_settle_s() -> None:
    """`sim-bridge sitl-camera` fed ATTITUDE + SIM_STATE twins at 100 Hz: no frame before
    SETTLE_S of fixes (frames from one quantised fix were 0.7 px off at 4.5 m), then
    frames on the 30 Hz grid."""
    from sim_bridge.emulator_config import load_emulator
    from sim_bridge.sitl_camera import SETTLE_S, BridgeOptions, SitlCamera
    from sim_bridge.world_config import load_world

    cfg, doc = load_emulator(None, "ardupilot")
    world = load_world(doc, source=cfg.source)
    br = SitlCamera(world, cfg.camera, BridgeOptions("ardupilot", origin=(LAT0, LON0, ALT0)),
                    start_camera=False)
    sc = br.scene
    assert sc is not None
    q = [1.0, 0.0, 0.0, 0.0]
    first: float | None = None
    t0 = 2.0
    for k in range(150):
        t = t0 + 0.01 * k
        local = 100.0 + t
        lat, lon, alt = sc.geodetic_of(np.array([-4.5, -2.0, -4.0]))
        br.feed(mav.MAVLink_attitude_message(round(t * 1e3), 0, 0, 0, 0, 0, 0), local)
        br.feed(mav.MAVLink_sim_state_message(
            *q, 0, 0, 0, 0, 0, -9.8, 0, 0, 0, lat * 1e7, lon * 1e7, alt, 0, 0, 0, 0, 0,
            round(lat * 1e7), round(lon * 1e7)), local + 1e-4)
        if br.tick(local + 2e-4) and first is None:
            first = t
    assert br.samples > 100 and first is not None, (br.samples, br.paired)
    t_start = t0 + 0.01 * (150 - br.samples)  # the first sample the filter took
    assert SETTLE_S - 0.02 <= first - t_start <= SETTLE_S + 0.05, (first, t_start)
    assert br.seq >= 0.3 * 30 * (1.5 - SETTLE_S)  # then frames (30 Hz, grid start)
