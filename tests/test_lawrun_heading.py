"""The compass-free heading in the daemon's tick (companion.daemon.lawrun): the
autopilot's yaw does not reach the features or the commands, a yaw bias of the autopilot
costs nothing in a closed loop (issue 11: 5 deg < 0.02 m, 15 deg < 1 cm against no bias),
the yaw loop holds the heading relative to the target, and the configuration switch."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.configtools import ConfigError, load_yaml
from companion.daemon import lawrun
from companion.frames import R_WB_to_euler, euler_to_R_WB
from sim_bridge.simulate import load_scenario
from tests.lawrun_loop import fly, session_params

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
REALISTIC = ROOT / "configs" / "realistic.yaml"


def _params(source: str) -> lawrun.SessionParams:
    sc = load_scenario(REALISTIC, {"heading.source": source})
    return session_params(sc.controller)


def _inputs(sp: lawrun.SessionParams, yaw_of, n: int = 120) -> list[lawrun.TickInput]:
    """A vehicle drifting towards xi* and yawing, its bearings from the true attitude;
    the ATTITUDE yaw field is ``yaw_of(k, true_yaw)`` (the autopilot's estimate)."""
    rng = np.random.default_rng(5)
    c = sp.controller
    marks = np.asarray(c.desired.marks_W_m, dtype=float)
    xs = np.asarray(c.desired.xi_star_W_m, dtype=float)
    p0 = np.array([-4.5, -1.0, -3.5])
    out = []
    for k in range(n):
        t = lawrun.tick_time_s(5.0 + 0.02 * k)
        p = p0 + (xs - p0) * (1.0 - math.exp(-k / 100.0))
        roll, pitch = 0.03 * math.sin(0.1 * k), 0.02 * math.cos(0.07 * k)
        yaw = 0.2 * math.sin(0.02 * k)
        rate = 0.2 * math.cos(0.02 * k)  # d(yaw)/dt, rad/s (level enough)
        d = marks - p
        b = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ euler_to_R_WB(roll, pitch, yaw)
        b += rng.normal(0.0, 1e-4, b.shape)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        rpy = tuple(float(np.float32(v)) for v in (roll, pitch, yaw_of(k, yaw)))
        om = (0.0, 0.0, float(np.float32(rate)))
        out.append(lawrun.TickInput(t, rpy, om, lawrun.f32(b), 0.36, k == 0))  # type: ignore[arg-type]
    return out


def flown(sp: lawrun.SessionParams, inputs: list[lawrun.TickInput]
          ) -> tuple[np.ndarray, lawrun.Session]:
    """Commands, q, q* and the features' normal of every tick, as one array, and the
    session after the last tick."""
    sess = None
    rows = []
    for inp in inputs:
        f = lawrun.features(inp, sp, None if inp.init else sess)
        if inp.init:
            sess = lawrun.start(sp, inp, f)
        assert sess is not None
        out, fault, sess = lawrun.step(sp, sess, inp, f)
        assert out is not None, fault
        sess, cmd = lawrun.command(sp, sess, inp, out)
        rows.append(np.r_[cmd.omega_sent_B_rad_s, cmd.throttle, f.q, out.state.q_star, f.n_B])
    assert sess is not None
    return np.asarray(rows), sess


def _run(sp: lawrun.SessionParams, inputs: list[lawrun.TickInput]) -> np.ndarray:
    return flown(sp, inputs)[0]


def test_the_autopilot_yaw_does_not_reach_the_features_or_the_commands() -> None:
    """The same flight with the ATTITUDE yaw replaced by a constant 15 deg offset, or by
    noise of +-180 deg at every tick: bit-identical features and commands (the autopilot's
    yaw is used only among a symmetric target's matches, and this one has none). With
    ``heading.source: autopilot`` the same change moves them: the test sees a leak."""
    sp = _params("target")
    rng = np.random.default_rng(1)
    base = _run(sp, _inputs(sp, lambda k, y: y))
    biased = _run(sp, _inputs(sp, lambda k, y: y + math.radians(15.0)))
    noise = _run(sp, _inputs(sp, lambda k, y: rng.uniform(-math.pi, math.pi)))
    assert np.array_equal(base, biased) and np.array_equal(base, noise)
    spa = _params("autopilot")
    a0 = _run(spa, _inputs(spa, lambda k, y: y))
    a15 = _run(spa, _inputs(spa, lambda k, y: y + math.radians(15.0)))
    assert np.max(np.abs(a15[:, 7:10] - a0[:, 7:10])) > 0.1  # q* turned by 15 deg


def test_the_heading_offset_is_logged_and_the_frame_keeps_roll_and_pitch() -> None:
    sp = _params("target")
    inputs = _inputs(sp, lambda k, y: y + math.radians(10.0), n=3)
    f = lawrun.features(inputs[0], sp, None)
    assert abs(math.degrees(f.heading_offset_rad) + 10.0) < 0.5  # estimate - autopilot
    # the frame's roll and pitch are the autopilot's plus the tilt filter's offsets
    # (companion.ibvs.tilt: its information-weighted start fuses this first fix too);
    # the heading adds nothing to them
    assert f.heading is not None
    off = f.heading.tilt_offset_rad
    r, p, _ = R_WB_to_euler(f.R_WB)
    assert abs(r - inputs[0].rpy_rad[0] - off[0]) < 1e-12
    assert abs(p - inputs[0].rpy_rad[1] - off[1]) < 1e-12


@pytest.fixture(scope="module")
def forward_flights() -> dict[tuple[str, float], np.ndarray]:
    """The realistic scene (forward camera, 1 m square, set point 3 m away; 0.15 deg
    roll/pitch bias, bearing and gyro noise), 12 s from (-4.5, -2, -4), physics at 250 Hz:
    the final position for each (heading source, autopilot yaw bias)."""
    out = {}
    for source, bias in (("target", 0.0), ("target", 5.0), ("target", 15.0),
                         ("autopilot", 0.0), ("autopilot", 5.0)):
        sc = load_scenario(REALISTIC, {"heading.source": source})
        r = fly(sc, 12.0, bias, physics_rate_hz=250.0)
        assert r.failsafe is None and r.fault is None
        out[(source, bias)] = r.p_W_m[-1]
    return out


def test_an_autopilot_yaw_bias_costs_nothing_in_closed_loop(forward_flights) -> None:
    """Issue 11: a 5 deg yaw error costs < 0.02 m and 15 deg < 1 cm against no bias. The
    compass-free frame does not use the autopilot's yaw, so both are (far) inside; with
    the autopilot's yaw the goal moves by 3 m x sin 5 deg = 0.26 m (0.31 m apart at 12 s,
    mid-transient): more than 0.15 m is the test's check that the bias is applied."""
    ref = forward_flights[("target", 0.0)]
    assert np.linalg.norm(forward_flights[("target", 5.0)] - ref) < 0.02
    assert np.linalg.norm(forward_flights[("target", 15.0)] - ref) < 0.01
    moved = forward_flights[("autopilot", 5.0)] - forward_flights[("autopilot", 0.0)]
    assert np.linalg.norm(moved) > 0.15


def test_the_yaw_loop_holds_the_heading_relative_to_the_target() -> None:
    """A downward camera over a square pad (symmetric: the autopilot's yaw at engage picks
    among the four matches), the vehicle starting 20 deg off the desired heading, the
    autopilot's yaw 15 deg off: after 8 s the true heading is the desired one (0) within
    0.5 deg with the compass-free frame, and 15 deg off with the autopilot's."""
    d = load_yaml(REALISTIC)
    pad = [[0.5, 0.5, 0.0], [-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]]
    d["target"] = {"marks_W_m": pad, "normal_W": [0.0, 0.0, 1.0]}
    d["initial"] = {"p_W_m": [0.3, -0.2, -2.3], "euler_deg": [0.0, 0.0, 20.0]}
    d["controller"]["desired"] = {"normal_W": [0.0, 0.0, 1.0], "marks_W_m": pad,
                                  "xi_star_W_m": [0.0, 0.0, -2.0]}
    d["simulation"]["hover_thrust_error"] = 0.0
    for source, expect_deg in (("target", 0.0), ("autopilot", -15.0)):
        d["controller"]["heading"] = {"source": source}
        r = fly(load_scenario(d), 8.0, 15.0, physics_rate_hz=250.0)
        assert r.failsafe is None and r.fault is None
        # the law's frame yaw minus the true yaw is the frame's heading error; the law
        # drives its frame yaw to 0, so the true yaw ends at -(frame error)
        true_yaw_deg = -math.degrees(float(r.heading_err_rad[-1]))
        assert abs(true_yaw_deg - expect_deg) < 0.5, (source, true_yaw_deg)


def test_heading_configuration_is_validated_and_old_logs_replay_with_the_autopilot_yaw(
) -> None:
    sc = load_scenario(REALISTIC)
    assert sc.controller.heading.source == "target"  # the default: compass-free
    with pytest.raises(ConfigError, match="source must be one of"):
        load_scenario(REALISTIC, {"heading.source": "compass"})
    with pytest.raises(ConfigError, match="needs the desired image's bearings"):
        load_scenario(REALISTIC, {"desired.b_star_W": [3.9, 0.0, 1.0]})
    with pytest.raises(ConfigError, match="bias_gain_1_s2"):
        load_scenario(REALISTIC, {"heading.bias_gain_1_s2": 1.0})
    sp = session_params(sc.controller)
    text = lawrun.params_json(sp, 0.2)
    assert lawrun.params_from_json(text, "x").controller.heading.source == "target"
    import json

    d = json.loads(text)
    del d["controller"]["heading"]  # a log written before the compass-free heading
    old = lawrun.params_from_json(json.dumps(d), "x")
    assert old.controller.heading.source == "autopilot" and old.desired_view is None
    assert replace(sp).desired_view is not None
