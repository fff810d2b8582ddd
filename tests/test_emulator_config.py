"""Emulator config loading, the clock and the fault schedule (pure parts)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.clock import Pacer, check_speed, lag_s, wall_deadline_s
from sim_bridge.emulator import Emulator
from sim_bridge.emulator_config import EmulatorConfigError, load_emulator
from sim_bridge.faults import DelayLine, FaultEvent
from sim_bridge.serve_camera import CameraSpec, Renderer
from sim_bridge.world_config import load_world


def test_builtin_scenario_defaults() -> None:
    cfg, doc = load_emulator(None)
    w = load_world(doc)
    assert cfg.autopilot.flavour == "px4" and cfg.url == "udpout:127.0.0.1:14540"
    assert cfg.start_mode == "hold" and cfg.camera.mjpeg_port == 8554
    assert w.vehicle.mass_kg == 5.0 and w.initial.p_W_m == (-4.5, -2.0, -4.0)
    assert w.target.marks_W_m.shape == (4, 3) and list(w.target.normal_W) == [1, 0, 0]
    cfg2, _ = load_emulator(None, "ardupilot")
    assert cfg2.url == "tcpin:127.0.0.1:5760" and cfg2.start_mode == "loiter"


@pytest.mark.parametrize("text,needle", [
    ("autopilot: {flavor: px4}", "autopilot.flavor: unknown key"),
    ("autopilot: {flavour: inav}", "autopilot.flavour"),
    ("camera: {jpeg_quality: 300}", "camera.jpeg_quality"),
    ("camera: {mount: sideways}", "camera.mount"),
    ("camera: {calibration: nope.yaml}", "camera.calibration"),
    ("link: {url: 5}", "link.url: expected a string"),
    ("faults: [{kind: link_loss, start_s: 1, probability: 2}]", "faults[0]"),
    ("faults: [{kind: rain, start_s: 1}]", "faults[0]"),
    ("faults: [{kind: occlusion, start_s: 1, mark: 2}]", "unknown key"),
    ("gremlins: 1", "gremlins: unknown section"),
])
def test_bad_config_names_file_key_reason(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(EmulatorConfigError) as ei:
        load_emulator(p)
    assert str(p) in str(ei.value) and needle in str(ei.value)


def test_faults_parse_and_combine(tmp_path: Path) -> None:
    p = tmp_path / "f.yaml"
    p.write_text("""
faults:
  seed: 3
  events:
    - {kind: link_loss, start_s: 1, end_s: 3, probability: 0.5, direction: up}
    - {kind: link_loss, start_s: 2, end_s: 3, probability: 0.5}
    - {kind: link_latency, start_s: 0, latency_s: 0.05}
    - {kind: occlusion, start_s: 5, end_s: 6, marks: [2]}
    - {kind: gyro_bias, start_s: 0, bias_B_rad_s: [0.01, 0, 0]}
    - {kind: thrust_scale, start_s: 4, scale: 0.9}
    - {kind: wind_gust, start_s: 10, end_s: 14, W_m_s: [0, 4, 0], ramp_s: 1}
""")
    cfg, _ = load_emulator(p)
    f = cfg.faults
    assert f.seed == 3 and len(f.events) == 7
    a = f.at(2.5)
    assert a.up.loss_probability == pytest.approx(0.75) and a.down.loss_probability == 0.5
    assert a.up.latency_s == 0.05 and a.gyro_bias_B_rad_s == (0.01, 0.0, 0.0)
    assert f.at(5.5).occluded_marks == {2} and f.at(4.5).thrust_scale == 0.9
    assert f.at(10.5).gust_W_m_s[1] == pytest.approx(2.0) and f.at(12).gust_W_m_s[1] == 4.0
    assert f.at(20).gust_W_m_s == (0.0, 0.0, 0.0)


def test_fault_event_validation() -> None:
    with pytest.raises(ValueError, match="end_s"):
        FaultEvent("link_outage", 5.0, 4.0)
    with pytest.raises(ValueError, match="direction"):
        FaultEvent("link_outage", 0.0, direction="sideways")


def test_delay_line_and_pacer() -> None:
    d: DelayLine[int] = DelayLine()
    d.push(0.3, 3)
    d.push(0.1, 1)
    d.push(0.1, 2)
    assert d.pop_due(0.2) == [1, 2] and d.pop_due(0.29) == [] and d.pop_due(0.3) == [3]
    assert wall_deadline_s(6.0, 100.0, 0.0, 10.0) == pytest.approx(100.6)
    assert lag_s(1.0, 100.2, 100.0, 0.0, 10.0) == pytest.approx(1.0)
    p = Pacer(10.0, wall_start_s=100.0)
    assert p.wait_s(1.0, 100.05) == pytest.approx(0.05)
    assert p.wait_s(1.0, 100.2) == 0.0
    assert p.wait_s(1.0, 105.0) == 0.0 and p.late_total_s > 0  # re-anchored, no burst
    assert Pacer(0.0, 0.0).wait_s(1e9, 0.0) == 0.0
    with pytest.raises(ValueError):
        check_speed(-1.0)
    with pytest.raises(ValueError):
        check_speed(math.inf)


def test_emulator_applies_thrust_and_gyro_faults() -> None:
    cfg, doc = load_emulator({"autopilot": {"flavour": "px4"}, "faults": [
        {"kind": "thrust_scale", "start_s": 0.5, "scale": 0.8},
        {"kind": "gyro_bias", "start_s": 0.0, "bias_B_rad_s": [0.0, 0.0, 0.05]},
        {"kind": "camera_drop", "start_s": 0.0, "end_s": 1.0, "probability": 1.0},
    ], **{k: v for k, v in load_emulator(None)[1].items() if k != "autopilot"}})
    e = Emulator(load_world(doc), cfg)
    from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

    tx, rx = M.MAVLink(None, 255, 190), M.MAVLink(None)
    sp = rx.parse_buffer(M.MAVLink_set_attitude_target_message(
        0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.365).pack(tx))[0]
    off = rx.parse_buffer(M.MAVLink_command_long_message(
        1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(tx))[0]
    jobs = []
    for k in range(3000):
        if k % 20 == 0:
            e.handle(sp)
        if k == 1500:
            assert e.handle(off)[0].result == 0
        e.step()
        j = e.frame_due()
        if j is not None:
            jobs.append(j)
    assert e.vparams.thrust_scale == pytest.approx(0.8)
    # the rate loop regulates the *measured* rate to 0: the true yaw rate is -bias
    assert e.state.omega_B_rad_s[2] == pytest.approx(-0.05, abs=0.005)
    assert e.view().gyro_B_rad_s[2] == pytest.approx(0.0, abs=0.005)
    assert all(j.drop for j in jobs if j.t_capture_s < 1.0)
    assert not any(j.drop for j in jobs if j.t_capture_s >= 1.0)
    assert len(jobs) == 91  # 30 fps over [0, 3] s


def test_renderer_occlusion_and_out_of_view() -> None:
    cfg, doc = load_emulator(None)
    w = load_world(doc)
    r = Renderer(CameraSpec.of(cfg.camera, w.target))
    e = Emulator(w, cfg)
    e.step()
    job = e.frame_due()
    assert job is not None

    def n_blobs(img: np.ndarray) -> int:
        import cv2

        return cv2.connectedComponents((img > 128).astype(np.uint8))[0] - 1

    assert n_blobs(r.image(job)) == 4
    assert n_blobs(r.image(job.__class__(**{**job.__dict__,
                                           "hidden_marks": frozenset({1})}))) == 3
    assert n_blobs(r.image(job.__class__(**{**job.__dict__, "out_of_view": True}))) == 0


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[1] / "configs/emulator")
                                        .glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_emulator_configs_load(path: Path) -> None:
    cfg, doc = load_emulator(path)
    Emulator(load_world(doc), cfg)  # builds: world, personality, params, streams


def test_renderer_aruco_target_is_detected_at_its_corners() -> None:
    import cv2

    cfg, doc = load_emulator({**load_emulator(None)[1], "camera": {"target": "aruco"}})
    w = load_world(doc)
    r = Renderer(CameraSpec.of(cfg.camera, w.target))
    e = Emulator(w, cfg)
    e.step()
    job = e.frame_due()
    assert job is not None
    img = r.image(job)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(img)
    assert ids is not None and ids.ravel().tolist() == [0]
    from sim_bridge.render import ArucoTarget, project_marks

    tgt = ArucoTarget(w.target.marks_W_m[[1, 0, 3, 2]])
    truth = project_marks(tgt, r.calib, r.R_BC, np.array(job.p_W_m),
                          np.array(job.R_WB).reshape(3, 3))
    err = np.linalg.norm(corners[0].reshape(4, 2) - truth.pixels_px, axis=1)
    assert np.max(err) < 1.5  # the detector without sub-pixel refinement is integer


@pytest.mark.parametrize("flavour,mode", [("px4", "POSCTL"), ("ardupilot", "ALT_HOLD")])
def test_pilot_mode_fault_switches_mode_at_its_time(flavour: str, mode: str) -> None:
    """The `pilot_mode` fault is the pilot's RC mode switch: one-shot at start_s."""
    from sim_bridge.emulator import Emulator
    from sim_bridge.faults import FaultEvent, FaultSchedule
    from sim_bridge.world_config import load_world

    cfg, doc = load_emulator(None, flavour)
    cfg = dataclasses.replace(cfg, faults=FaultSchedule(
        (FaultEvent(kind="pilot_mode", start_s=0.5, mode=mode),), 0))
    e = Emulator(load_world(doc), cfg)
    for _ in range(1000):  # 1 s at 1 kHz
        e.step()
    t_sw, name = e.personality.mode_log[-1]
    assert name == mode and abs(t_sw - 0.5) <= 1e-3
    with pytest.raises(ValueError, match="mode"):
        FaultEvent(kind="pilot_mode", start_s=1.0)


def test_camera_freeze_stamps_new_or_repeat() -> None:
    """``camera_freeze`` re-sends the image under new stamps (default) or, with
    ``stamps: repeat``, under the frozen frame's own seq / time (a stuck stream)."""
    from sim_bridge.faults import fault_event_from_mapping

    new = fault_event_from_mapping({"kind": "camera_freeze", "start_s": 0.1, "end_s": 0.3})
    rep = fault_event_from_mapping({"kind": "camera_freeze", "start_s": 0.1, "end_s": 0.3,
                                    "stamps": "repeat"})
    assert new.stamps == "new" and rep.stamps == "repeat"
    with pytest.raises(ValueError, match="stamps"):
        FaultEvent("camera_freeze", 0.0, stamps="stale")
    cfg, doc = load_emulator({"autopilot": {"flavour": "px4"}, "faults": [
        {"kind": "camera_freeze", "start_s": 0.1, "end_s": 0.3, "stamps": "repeat"}],
        **{k: v for k, v in load_emulator(None)[1].items() if k != "autopilot"}})
    assert cfg.faults.at(0.2).camera_freeze_repeat and not cfg.faults.at(0.4).camera_freeze
    e = Emulator(load_world(doc), cfg)
    jobs = []
    for _ in range(500):
        e.step()
        j = e.frame_due()
        if j is not None:
            jobs.append(j)
    assert [j.freeze_repeat for j in jobs] == [j.freeze for j in jobs]
    assert [j.freeze for j in jobs] == [0.1 <= j.t_capture_s < 0.3 for j in jobs]


def test_thrust_scale_active_from_t0_is_applied() -> None:
    """A ``thrust_scale`` fault starting at t = 0 scales the vehicle from the first step
    (it was ignored: only a change of scale after start reached the plant)."""
    cfg, doc = load_emulator({"autopilot": {"flavour": "px4"}, "faults": [
        {"kind": "thrust_scale", "start_s": 0.0, "scale": 0.8}],
        **{k: v for k, v in load_emulator(None)[1].items() if k != "autopilot"}})
    e = Emulator(load_world(doc), cfg)
    assert e.vparams.thrust_scale == pytest.approx(0.8 * e.base_params.thrust_scale)
    for _ in range(2000):  # 2 s holding: starts at the scaled hover throttle, stays put
        e.step()
    assert e.vparams.thrust_scale == pytest.approx(0.8 * e.base_params.thrust_scale)
    assert abs(e.state.v_W_m_s[2]) < 0.05


def test_camera_rate_and_jitter_faults_shape_the_frame_schedule() -> None:
    """camera_rate 0.5 from t = 1 s: 30 fps on [0, 1) s, 15 fps after (no burst, no gap);
    camera_jitter 0.2 s on [1, 2) s: publish - capture uniform in [0, 0.2] s there, 0
    elsewhere (camera_latency_s 0)."""
    cfg, doc = load_emulator({"autopilot": {"flavour": "px4"}, "faults": [
        {"kind": "camera_rate", "start_s": 1.0, "rate_scale": 0.5},
        {"kind": "camera_jitter", "start_s": 1.0, "end_s": 2.0, "jitter_s": 0.2},
    ], **{k: v for k, v in load_emulator(None)[1].items() if k != "autopilot"}})
    e = Emulator(load_world(doc), cfg)
    jobs = []
    for _ in range(3000):
        e.step()
        j = e.frame_due()
        if j is not None:
            jobs.append(j)
    t = np.array([j.t_capture_s for j in jobs])
    dt = np.diff(t)
    # 1 ms physics steps: a capture lands on the first step at or after its slot
    assert np.all(np.abs(dt[t[1:] <= 1.0] - 1 / 30) < 1.5e-3)
    assert np.all(np.abs(dt[t[:-1] >= 1.0] - 1 / 15) < 1.5e-3)
    assert len(jobs) == 30 + 31  # [0, 1): 30 frames; [1, 3]: 15 fps, both ends included
    lat = np.array([j.t_publish_s - j.t_capture_s for j in jobs])
    inside = (t >= 1.0) & (t < 2.0)
    assert np.all(lat[(t < 1.0) | (t >= 2.2)] == 0.0)  # 2.2: the FIFO has drained
    assert lat[inside].min() >= 0.0 and lat[inside].max() <= 0.2 + 1e-3  # + FIFO spacing
    pub = np.array([j.t_publish_s for j in jobs])
    assert np.all(np.diff(pub) >= 1e-3 - 1e-9)  # in order, one per physics step at most
    assert lat[inside].std() > 0.03  # uniform on [0, 0.2]: std 0.058; a constant fails


def test_camera_rate_and_jitter_fault_validation() -> None:
    with pytest.raises(ValueError, match="rate_scale"):
        FaultEvent("camera_rate", 0.0, rate_scale=0.0)
    with pytest.raises(ValueError, match="rate_scale"):
        FaultEvent("camera_rate", 0.0, rate_scale=2.0)
    with pytest.raises(ValueError, match="jitter_s"):
        FaultEvent("camera_jitter", 0.0, jitter_s=-0.1)
