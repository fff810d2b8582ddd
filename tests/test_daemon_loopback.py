"""Loopback flights: `sim-bridge serve` (PX4 / ArduPilot flavour, SITL-like plant, MJPEG
camera) and `companion run --engage` as two OS processes over real UDP / TCP MAVLink and
HTTP MJPEG, in lockstep (the emulator waits for the daemon's answer at each sync point:
the same flight on an idle or a loaded machine) at the product's defaults. Numbers come
from the emulator's ground truth and the daemon's tlog."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.daemon_harness import Flight, fly, tlog_messages

RATE_HZ = 50.0


def servo_window(f: Flight) -> tuple[float, float]:
    tr = f.transitions()
    t0 = next(t for t, _, dst in tr if dst == "SERVO")
    t1 = next(t for t, src, _ in tr if src == "SERVO")
    return t0, t1


def in_control(f: Flight) -> np.ndarray:
    return np.array([m in ("OFFBOARD", "GUIDED_NOGPS") for m in f.modes])


@pytest.fixture(scope="module")
def px4(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return fly(tmp_path_factory.mktemp("px4"), "px4", servo_s=24.0)


@pytest.fixture(scope="module")
def ardupilot(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    # trusts MOT_THST_HOVER = 0.39 while the true hover is 0.369 (a 5.7 % thrust-scale
    # error the observer must absorb); PX4 measures its hover throttle instead
    return fly(tmp_path_factory.mktemp("apm"), "ardupilot", servo_s=24.0,
               daemon_set=("link.hover_throttle=param",))


def _converged(f: Flight, ctrl_mode: str, safe_mode: str) -> None:
    assert f.rc == 0, f.stdout
    ctl = in_control(f)
    assert ctl.any(), f.stdout
    t, e = f.truth["t_s"], f.err_m()
    t_end = t[ctl][-1]
    last = ctl & (t >= t_end - 2.0)
    # within 0.10 m of xi* over the last 2 s of servoing (the emulator's reported yaw is
    # biased by 1 deg: ~0.05 m of lateral offset at 3 m is expected)
    assert e[last].max() < 0.10, e[last].max()
    # and within 0.15 m after at most 22 s of servoing (from 2.7 m away; 1.9 m for aruco)
    t_servo = t[ctl][0]
    t_in = t[ctl & (e < 0.15)][0]
    assert t_in - t_servo < 22.0
    assert f.modes[-1] == safe_mode  # handed back at the end
    assert f"-> {ctrl_mode}" in f.stdout


def test_px4_loopback_converges_by_ground_truth(px4: Flight) -> None:
    _converged(px4, "OFFBOARD", "AUTO_LOITER")
    c = px4.status["counters"]
    assert c["rejected_setpoints"] == 0 and c["nan_setpoints"] == 0


def test_ardupilot_loopback_converges_with_a_mis_set_hover_throttle(ardupilot: Flight
                                                                    ) -> None:
    assert "hover throttle from MOT_THST_HOVER: 0.3900" in ardupilot.stdout
    _converged(ardupilot, "GUIDED_NOGPS", "BRAKE")


def test_hover_throttle_is_measured_not_the_parameter(px4: Flight) -> None:
    # the emulator reports MPC_THR_HOVER = 0.39; the true hover is 0.365
    line = next(x for x in px4.stdout.splitlines() if "hover throttle measured" in x)
    assert float(line.split("measured")[1].split()[0]) == pytest.approx(0.365, abs=0.003)


def test_mode_changes_confirmed_by_command_ack_once_each(px4: Flight) -> None:
    """The daemon waited for PX4's 1 Hz heartbeat: DO_SET_MODE went out twice and
    OFFBOARD was confirmed ~0.8 s late. Now one DO_SET_MODE per switch, confirmed by its
    COMMAND_ACK (the emulator answers within a tick)."""
    sent = [m for m in tlog_messages(px4.out / "companion.tlog", {"COMMAND_LONG"})
            if m.command == 176 and m.get_srcComponent() == 191]
    assert [(m.param2, m.param3) for m in sent] == [(6.0, 0.0), (4.0, 3.0)]  # OFFBOARD, Hold
    assert "ENGAGING -> SERVO: control mode confirmed by COMMAND_ACK" in px4.stdout
    tr = px4.transitions()
    t_eng = next(t for t, _, dst in tr if dst == "ENGAGING")
    t_srv = next(t for t, _, dst in tr if dst == "SERVO")
    assert t_srv - t_eng <= 0.1  # two ticks, not a heartbeat period


def test_setpoint_stream_rate_and_gaps(px4: Flight) -> None:
    t0, t1 = servo_window(px4)
    sp = tlog_messages(px4.out / "companion.tlog", {"SET_ATTITUDE_TARGET"})
    assert all(m.type_mask == 128 for m in sp)
    ts = np.array([m.time_boot_ms * 1e-3 for m in sp])
    keep = (ts >= t0) & (ts <= t1)
    ts = ts[keep]
    rate = (len(ts) - 1) / (ts[-1] - ts[0])  # in the autopilot's clock
    assert rate == pytest.approx(RATE_HZ, rel=0.05)
    # No gap over two ticks (40 ms; the requirement is 100 ms) in the daemon's output,
    # autopilot clock (lockstep: the emulator's time waits for each answer, so a gap is
    # the daemon's own): a frame's tick takes the next slot early (by up to one ATTITUDE
    # period, 31 ms gaps after it are normal), the engage tick may take one more
    assert np.diff(ts).max() <= 2.0 / RATE_HZ + 1e-3, np.diff(ts).max()
    # what the emulator received and applied while in OFFBOARD
    c = px4.status["counters"]
    assert c["setpoints_accepted"] >= 0.95 * RATE_HZ * (t1 - t0)


def test_tlog_parses_and_holds_the_internal_state_at_the_control_rate(px4: Flight) -> None:
    t0, t1 = servo_window(px4)
    msgs = tlog_messages(px4.out / "companion.tlog",
                         {"DEBUG_FLOAT_ARRAY", "NAMED_VALUE_FLOAT", "STATUSTEXT", "ATTITUDE",
                          "HEARTBEAT"})
    types = {m.get_type() for m in msgs}
    assert {"DEBUG_FLOAT_ARRAY", "NAMED_VALUE_FLOAT", "STATUSTEXT", "ATTITUDE",
            "HEARTBEAT"} <= types
    arr = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == "ibvs"]
    t_arr = np.array([m.time_usec * 1e-6 for m in arr])
    assert len(arr) == pytest.approx(RATE_HZ * (t1 - t0), rel=0.05)
    assert np.all(np.diff(t_arr) > 0.0)
    nvf = {}
    for m in msgs:
        if m.get_type() == "NAMED_VALUE_FLOAT":
            nvf.setdefault(m.name, []).append(m.value)
    for name in ("state", "img_err", "lminQ", "a_hat", "rho_hat", "T_N", "thr", "lat_ms"):
        assert name in nvf, name
    assert len(nvf["img_err"]) == len(arr)
    assert nvf["img_err"][-1] < 0.1 * nvf["img_err"][0]  # the image error converged
    assert 0.0 < np.median(nvf["lat_ms"]) < 150.0
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("SERVO" in x for x in texts)


def _after(f: Flight, dst: str) -> float:
    return next(t for t, _, d in f.transitions() if d == dst)


def _no_setpoint_after(f: Flight, t_fs: float) -> None:
    sp = tlog_messages(f.out / "companion.tlog", {"SET_ATTITUDE_TARGET"})
    assert max(m.time_boot_ms * 1e-3 for m in sp) <= t_fs + 1e-6


def test_occlusion_fails_safe_within_the_configured_time(tmp_path: Path) -> None:
    t_fault = 14.0
    f = fly(tmp_path, "px4", servo_s=60.0,
            faults=[{"kind": "occlusion", "marks": [0], "start_s": t_fault}])
    t_fs = _after(f, "FAILSAFE")
    assert "target lost" in f.stdout
    # target_lost_max_s = 0.5 s, plus one frame (33 ms) and one tick
    assert t_fault < t_fs <= t_fault + 0.5 + 0.06
    _no_setpoint_after(f, t_fs)
    t, ml = f.truth["t_s"], f.modes
    k = int(np.searchsorted(t, t_fs + 0.3))
    assert ml[k] == "AUTO_LOITER"  # Hold requested and granted within 0.3 s
    assert all(m == "AUTO_LOITER" for m in ml[k:])  # never re-engaged


def test_link_outage_fails_safe_and_never_reengages(tmp_path: Path) -> None:
    t_fault = 14.0
    f = fly(tmp_path, "px4", servo_s=60.0, linger_s=4.0,
            faults=[{"kind": "link_outage", "direction": "both", "start_s": t_fault,
                     "end_s": t_fault + 2.0}])
    t_fs = _after(f, "FAILSAFE")
    # attitude_stale_s (the product's 0.2 s), + one tick and one sync point
    assert t_fault < t_fs <= t_fault + 0.2 + 0.03
    _no_setpoint_after(f, t_fs)
    t, ml = f.truth["t_s"], f.modes
    # PX4's own offboard-loss failsafe (COM_OF_LOSS_T 1 s) takes over meanwhile: with its
    # default COM_OBL_RC_ACT 0 that is POSCTL, which without RC descends (as PX4 1.15 SIH
    # does); the daemon's Hold once the link is back. Never OFFBOARD again.
    k = int(np.searchsorted(t, t_fault + 1.2))
    assert set(ml[k:]) <= {"POSCTL", "AUTO_LOITER"}, sorted(set(ml[k:]))
    assert ml[-1] == "AUTO_LOITER"  # the daemon's safe mode holds the vehicle at the end


def test_aruco_detector_loopback_converges_from_the_papers_start(tmp_path: Path) -> None:
    """ArUco from the paper's start (-4.5, -2, -4), the target 24 deg off the axis at the
    bottom-right. With the 65 deg camera the marker's white border touched the image edge
    in the first second (frames without the marker for up to 0.44 s, next to the 0.5 s
    target-lost failsafe); a wide-angle board camera (83 deg, both ends calibrated with
    it) keeps it in view throughout."""
    from tests.daemon_harness import ROOT

    cal = str(ROOT / "configs" / "cameras" / "sim_640x480_wide.yaml")
    f = fly(tmp_path, "px4", servo_s=24.0, target="aruco",
            serve_extra={"camera": {"calibration": cal}},
            daemon_set=(f"camera.calibration={cal}",))
    _converged(f, "OFFBOARD", "AUTO_LOITER")
    assert "target not seen" not in f.stdout
    from companion.logs.reader import read_tlog

    d = read_tlog(f.out / "companion.tlog", ["DEBUG_FLOAT_ARRAY"])["DEBUG_FLOAT_ARRAY"]
    m = d.fields["name"] == "ibvs"
    assert d.fields["data"][m][:, 51].max() < 0.15  # s: the frame used is never old


def test_mavlogdump_reads_the_tlog(px4: Flight) -> None:
    import subprocess

    from tests.daemon_harness import BIN

    p = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "NAMED_VALUE_FLOAT,STATUSTEXT",
                        str(px4.out / "companion.tlog")], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0
    assert p.stdout.count("NAMED_VALUE_FLOAT") > 1000 and "SERVO" in p.stdout


@pytest.mark.parametrize("flavour,pilot_mode,control_mode", [("px4", "POSCTL", "OFFBOARD"),
                                                             ("ardupilot", "ALT_HOLD",
                                                              "GUIDED_NOGPS")])
def test_pilot_mode_change_makes_the_daemon_passive(tmp_path: Path, flavour: str,
                                                    pilot_mode: str,
                                                    control_mode: str) -> None:
    """The pilot flips the mode switch while the daemon servos (the emulator's
    `pilot_mode` fault, as an RC switch would): the daemon goes PASSIVE within one
    heartbeat (1 s; the emulator also sends one at once on a mode change), sends no
    setpoint after, and never re-engages: the pilot's mode stays."""
    t_fault = 12.0
    f = fly(tmp_path, flavour, servo_s=60.0,
            faults=[{"kind": "pilot_mode", "mode": pilot_mode, "start_s": t_fault}])
    t_p = _after(f, "PASSIVE")
    assert t_fault - 0.005 <= t_p <= t_fault + 1.1  # printed to 10 ms
    _no_setpoint_after(f, t_p)
    t, ml = f.truth["t_s"], f.modes
    k0 = int(np.searchsorted(t, t_fault - 0.5))
    assert ml[k0] == control_mode  # it was servoing
    k = int(np.searchsorted(t, t_fault + 0.01))
    assert all(m == pilot_mode for m in ml[k:])  # the pilot keeps the vehicle


def test_replay_reproduces_the_logged_commands(px4: Flight) -> None:
    """`companion replay` on the loopback tlog re-runs every logged law step with the
    embedded configuration: every compared value (commands, observer states, estimates)
    equals the logged float32 after float32 rounding (the documented tolerance: the log
    keeps float32, half an ulp is 6e-8 relative)."""
    from companion.logs.replay import replay

    t0, t1 = servo_window(px4)
    r = replay(px4.out / "companion.tlog")
    assert r.config_source == "embedded"
    assert r.n_sessions == 1 and r.n_faults == 0
    assert r.n_compared == pytest.approx(RATE_HZ * (t1 - t0), rel=0.05)
    assert r.reproduced, (r.first_divergence_t_s, r.first_divergence_field)
    for f in r.fields:
        assert f.n_mismatch == 0, f
    om = next(f for f in r.fields if f.name == "omega_sent")
    assert om.max_abs <= 1.0 * 2.0**-24  # |omega| <= 1 rad/s (the rate limit)


def test_replay_with_a_changed_gain_departs_at_the_first_step(px4: Flight) -> None:
    from companion.logs.replay import replay

    base = replay(px4.out / "companion.tlog")
    r = replay(px4.out / "companion.tlog", {"tuning.depth_rate_1_s": 0.32})
    assert not r.reproduced
    assert r.first_divergence_t_s == pytest.approx(base.series.t_s[0], abs=1e-9)
    om = next(f for f in r.fields if f.name == "omega_sent")
    assert om.max_abs > 0.05  # rad/s: a visible change in the commands
    # the measurements are the logged ones: the image error is the same series
    assert np.array_equal(r.series.img_err_logged, base.series.img_err_logged)
