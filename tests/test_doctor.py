"""`companion doctor` against the real emulator (`sim-bridge serve`, real MAVLink over
UDP / TCP, its real MJPEG camera), as two OS processes: the built-in scenario passes on
both flavours, and each injected fault fails with one row naming it, the value measured
(no camera, GUID_OPTIONS bit 3 clear, a stale hover parameter, no target in view; and a
vehicle on the ground, whose hover cannot be measured). Each test reads doctor's --json:
the row's status and the number it measured."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from sim_bridge.emulator_config import default_scenario
from sim_bridge.serve_process import free_port
from tests.emulator_helpers import served

ROOT = Path(__file__).resolve().parents[1]
CONFIG = {"px4": ROOT / "configs/daemon/emulator_px4.yaml",
          "ardupilot": ROOT / "configs/daemon/emulator_ardupilot.yaml"}
#: the ArduPilot emulator as a vehicle set up per docs/deploy.md (GUID_OPTIONS bit 3)
APM_SET_UP = {"GUID_OPTIONS": 8, "GUID_TIMEOUT": 0.5}


def scenario(tmp: Path, flavour: str, name: str, **autopilot: Any) -> str:
    """The built-in scenario of ``flavour`` with ``autopilot`` keys changed, as a file;
    ``yaw_deg`` turns the vehicle (and its forward camera) away from the target."""
    d = default_scenario(flavour)
    yaw = autopilot.pop("yaw_deg", None)
    if yaw is not None:
        d["initial"]["euler_deg"] = [0.0, 0.0, float(yaw)]
    d["autopilot"].update(autopilot)
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d))
    return str(path)


def doctor(tmp: Path, flavour: str, client_url: str, camera_url: str,
           *extra: str) -> tuple[int, dict[str, Any], str]:
    """Run ``companion doctor`` as a process; (exit code, its JSON, its stdout + stderr)."""
    out = tmp / "doctor.json"
    p = subprocess.run([sys.executable, "-m", "companion.cli", "doctor",
                        str(CONFIG[flavour]), "--mavlink", client_url, "--camera", camera_url,
                        "--timeout", "20", "--json", str(out), "--out", str(tmp), *extra],
                       cwd=tmp, capture_output=True, text=True, timeout=180, check=False)
    text = p.stdout + p.stderr
    assert "Traceback" not in text, text
    return p.returncode, json.loads(out.read_text()) if out.exists() else {}, text


def rows(doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {c["name"]: c for c in doc["checks"]}


def failed(doc: dict[str, Any]) -> set[str]:
    return {c["name"] for c in doc["checks"] if c["status"] == "FAIL"}


def run_against(tmp: Path, flavour: str, config: str | None = None, camera: bool = True,
                camera_url: str = "", serve_args: tuple[str, ...] = ()
                ) -> tuple[int, dict[str, Any], str]:
    with served(tmp, *serve_args, flavour=flavour, camera=camera, config=config) as s:
        url = camera_url or s.camera_url
        return doctor(tmp, flavour, s.client_url, url)


def test_the_px4_emulator_passes(tmp_path: Path) -> None:
    """Exit 0 (COM_OBL_RC_ACT's PX4 default 0 and the bench's CPU may warn): the link,
    the daemon's three streams at their rates, the hover parameter 0.39 against the
    0.365 the emulated vehicle hovers at (+6.8 %, inside 10 %), the camera at 30 fps with
    its capture times, the 4 marks in the frames."""
    code, doc, text = run_against(tmp_path, "px4")
    assert code == 0, text
    assert not failed(doc), text
    r = rows(doc)
    assert r["link"]["status"] == "PASS" and r["link"]["value"] == "px4 v1.15.2", text
    assert r["stream ATTITUDE"]["number"] == pytest.approx(100.0, abs=5.0)
    assert r["stream ATTITUDE_TARGET"]["number"] == pytest.approx(20.0, abs=2.0)
    assert r["stream VFR_HUD"]["number"] == pytest.approx(20.0, abs=3.0)
    assert r["hover MPC_THR_HOVER"]["status"] == "PASS"
    assert doc["facts"]["hover"]["throttle"] == pytest.approx(0.365, abs=0.005)
    assert r["hover MPC_THR_HOVER"]["number"] == pytest.approx(0.39 / 0.365 - 1, abs=0.015)
    assert r["param COM_OBL_RC_ACT"]["status"] == "WARN"
    assert r["param COM_OBL_RC_ACT"]["number"] == 0
    assert r["param COM_OF_LOSS_T"]["status"] == "PASS"
    assert r["safe mode"]["value"] == "HOLD"
    assert r["camera"]["number"] > 4.0  # fps; 30 on an idle machine
    assert r["camera size"]["value"] == "640x480" and r["camera size"]["status"] == "PASS"
    assert r["camera timestamps"]["status"] in ("PASS", "WARN")
    # capture -> receive, s: the emulator renders with no latency; the clock map of
    # ATTITUDE and TIMESYNC places it within a few ms
    assert -0.02 <= r["camera timestamps"]["number"] < 0.5
    assert r["target"]["status"] == "PASS" and r["target"]["number"] >= 0.8
    assert r["calibration"]["number"] == pytest.approx(65.2, abs=0.1)  # hfov, deg
    assert r["clock sync"]["number"] < 0.2  # TIMESYNC round trip, s
    assert r["disk"]["status"] == "PASS"
    assert "doctor: " in text and "-> exit 0" in text


def test_the_ardupilot_emulator_set_up_as_documented_passes(tmp_path: Path) -> None:
    """GUID_OPTIONS 8 and GUID_TIMEOUT 0.5 as docs/deploy.md says: exit 0, nothing warns
    but the CPU; MOT_THST_HOVER 0.39 against the measured 0.369 (+5.7 %)."""
    code, doc, text = run_against(tmp_path, "ardupilot",
                                  scenario(tmp_path, "ardupilot", "apm", params=APM_SET_UP))
    assert code == 0, text
    r = rows(doc)
    assert r["link"]["value"] == "ardupilot v4.5.7"
    assert r["param GUID_OPTIONS"]["status"] == "PASS" and r["param GUID_OPTIONS"]["number"] == 8
    assert r["param GUID_TIMEOUT"]["status"] == "PASS"
    assert doc["facts"]["hover"]["throttle"] == pytest.approx(0.369, abs=0.005)
    assert r["hover MOT_THST_HOVER"]["status"] == "PASS"
    assert r["safe mode"]["value"] == "BRAKE"
    assert r["stream ATTITUDE"]["number"] == pytest.approx(100.0, abs=5.0)
    assert {c["status"] for n, c in r.items() if n != "cpu"} == {"PASS"}, text


def test_no_camera_fails_the_camera_row(tmp_path: Path) -> None:
    """The emulator with --no-camera: nobody serves the URL; the camera row fails naming
    it, its dependants are skipped, the link's rows still pass."""
    url = f"http://127.0.0.1:{free_port(socket.SOCK_STREAM)}/stream.mjpg"
    code, doc, text = run_against(tmp_path, "px4", camera=False, camera_url=url)
    assert code == 1, text
    assert failed(doc) == {"camera"}, text
    r = rows(doc)
    assert r["camera"]["value"] == "no frames" and doc["facts"]["camera"]["frames"] == 0
    assert "cannot open camera" in r["camera"]["detail"] and url in r["camera"]["detail"]
    assert r["target"]["status"] == "SKIP"
    assert r["stream ATTITUDE"]["status"] == "PASS"
    assert "camera                  FAIL    no frames" in text


def sent_by_doctor(tlog: Path) -> dict[str, int]:
    """What reached the emulator from our component (191): message or command -> count."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    out: dict[str, int] = {}
    while (x := m.recv_match()) is not None:
        if x.get_srcComponent() != 191:
            continue
        k = x.get_type()
        if k == "COMMAND_LONG":
            k = f"COMMAND_LONG {x.command}"
        out[k] = out.get(k, 0) + 1
    return out


def test_guid_options_bit_3_clear_fails(tmp_path: Path) -> None:
    """ArduPilot's default GUID_OPTIONS 0: the one failure, naming the value to set.
    Doctor is read-only: by the emulator's own tlog of what it received, no PARAM_SET,
    no mode change, no arming, no setpoint came from it; only the daemon's stream
    requests, parameter reads, AUTOPILOT_VERSION, TIMESYNC and HEARTBEAT."""
    tlog = tmp_path / "emulator.tlog"
    code, doc, text = run_against(tmp_path, "ardupilot", serve_args=("--tlog", str(tlog)))
    sent = sent_by_doctor(tlog)
    read_only = {"HEARTBEAT", "TIMESYNC", "PARAM_REQUEST_READ", "REQUEST_DATA_STREAM",
                 "COMMAND_LONG 511", "COMMAND_LONG 512"}  # SET_MESSAGE_INTERVAL, REQUEST_MESSAGE
    assert set(sent) <= read_only, sent
    assert sent["PARAM_REQUEST_READ"] >= 3 and sent["COMMAND_LONG 511"] >= 3, sent
    assert code == 1, text
    assert failed(doc) == {"param GUID_OPTIONS"}, text
    r = rows(doc)["param GUID_OPTIONS"]
    assert r["number"] == 0 and r["value"] == "0"
    assert "bit 3 (8) clear" in r["detail"] and "set GUID_OPTIONS = 8" in r["detail"]
    assert rows(doc)["param GUID_TIMEOUT"]["status"] == "WARN"  # ArduPilot's default 3 s


def test_a_stale_hover_parameter_fails(tmp_path: Path) -> None:
    """MPC_THR_HOVER 0.55 where the vehicle hovers at 0.365: +51 %, beyond 15 %."""
    code, doc, text = run_against(tmp_path, "px4", scenario(
        tmp_path, "px4", "stale", hover_throttle_reported=0.55))
    assert code == 1, text
    assert failed(doc) == {"hover MPC_THR_HOVER"}, text
    r = rows(doc)["hover MPC_THR_HOVER"]
    assert r["number"] == pytest.approx(0.55 / 0.365 - 1, abs=0.03)
    assert doc["facts"]["params"]["MPC_THR_HOVER"] == pytest.approx(0.55)
    assert r["detail"].startswith("stale hover parameter: MPC_THR_HOVER 0.550")


def test_no_target_in_view_fails(tmp_path: Path) -> None:
    """The vehicle yawed 90 deg: the forward camera sees the sky, not the 4 marks."""
    code, doc, text = run_against(tmp_path, "px4", scenario(tmp_path, "px4", "away",
                                                            yaw_deg=90.0))
    assert code == 1, text
    assert failed(doc) == {"target"}, text
    r = rows(doc)["target"]
    assert r["number"] == 0.0 and doc["facts"]["camera"]["seen"] == 0
    assert doc["facts"]["camera"]["frames"] > 10
    assert r["detail"].startswith("target not seen: ")
    assert rows(doc)["camera"]["status"] == "PASS"


def test_on_the_ground_the_hover_cannot_be_measured(tmp_path: Path) -> None:
    """Disarmed: no failure for the hover, a warning saying why, and the parameter read
    (the emulated vehicle on the ground does not see the target: that row fails)."""
    code, doc, text = run_against(tmp_path, "px4", scenario(
        tmp_path, "px4", "ground", start_armed=False, boot_s=0.0))
    r = rows(doc)["hover MPC_THR_HOVER"]
    assert r["status"] == "WARN" and r["number"] is None, text
    assert "disarmed" in r["detail"] and "cannot be measured" in r["detail"]
    assert r["value"] == "0.390 / -"
    assert "disarmed" in rows(doc)["link"]["detail"]
    assert code == 1 and failed(doc) == {"target"}, text


# ----------------------------------------------------------------- no emulator needed
def _main(*argv: str) -> int:
    from companion.cli import main

    return main(["doctor", *argv])


@pytest.mark.parametrize("argv, says", [
    (("missing.yaml",), "missing.yaml"),
    ((str(CONFIG["px4"]), "--timeout", "0"), "--timeout: must be in (0, 3600] s"),
    ((str(CONFIG["px4"]), "--mavlink", "udpin:14540"), "--mavlink"),
    ((str(CONFIG["px4"]), "--set", "link.attitude_rate_hz=10"), "attitude_rate_hz"),
    ((str(CONFIG["px4"]), "--json", "/nonexistent/dir/d.json"), "--json"),
])
def test_a_bad_command_line_is_exit_2_with_one_line(argv: tuple[str, ...], says: str,
                                                    capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    assert _main(*argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("companion: error: ") and says in err[0], err


def test_no_link_and_no_camera_fail_their_rows_and_skip_the_rest(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Nobody on the UDP port, nobody on the camera's: two failures naming the URL."""
    port = free_port()
    cam = f"http://127.0.0.1:{free_port(socket.SOCK_STREAM)}/stream.mjpg"
    out = tmp_path / "d.json"
    code = _main(str(CONFIG["px4"]), "--mavlink", f"udpin:127.0.0.1:{port}", "--camera", cam,
                 "--set", "link.connect_timeout_s=1", "--timeout", "3", "--json", str(out))
    assert code == 1
    doc = json.loads(out.read_text())
    assert failed(doc) == {"camera", "link"}
    r = rows(doc)
    assert f"no autopilot heartbeat on udpin:127.0.0.1:{port} within 1.0 s" in \
        r["link"]["detail"]
    assert r["clock sync"]["status"] == r["target"]["status"] == "SKIP"
    assert r["calibration"]["status"] == "PASS"
    assert "-> exit 1" in capsys.readouterr().out


def _facts(**kw: Any) -> Any:
    from companion.doctor.facts import Facts, HoverFacts, LinkFacts

    return Facts(LinkFacts("udpin:x", flavour=kw.pop("flavour", "px4")),
                 params=kw.pop("params", {}), hover=kw.pop("hover", HoverFacts(0.4, 41, "")))


@pytest.mark.parametrize("param, status", [(0.43, "PASS"), (0.45, "WARN"), (0.47, "FAIL"),
                                           (0.33, "FAIL"), (0.37, "PASS")])
def test_the_hover_bound_is_10_percent_warn_15_percent_fail(param: float, status: str
                                                            ) -> None:
    from companion.daemon.config import load_run_config
    from companion.doctor.checks import hover_check

    rc = load_run_config(CONFIG["px4"])
    c = hover_check(rc, _facts(params={"MPC_THR_HOVER": param}))
    assert c.status.value == status, c
    assert c.number == pytest.approx(param / 0.4 - 1.0)


def test_attitude_below_the_daemons_rate_or_with_a_stale_gap_fails() -> None:
    from companion.daemon.config import load_run_config
    from companion.doctor.checks import stream_check
    from companion.doctor.facts import StreamFacts

    rc = load_run_config(CONFIG["px4"])
    slow = stream_check(rc, StreamFacts("ATTITUDE", 100.0, 101, 2.0, 0.03))  # 50 Hz
    assert slow.status.value == "FAIL" and slow.number == pytest.approx(50.0)
    assert "< 80 Hz" in slow.detail
    gap = stream_check(rc, StreamFacts("ATTITUDE", 100.0, 271, 3.0, 0.31))  # 90 Hz
    assert gap.status.value == "FAIL" and "0.310 s gap" in gap.detail
    ok = stream_check(rc, StreamFacts("ATTITUDE", 100.0, 301, 3.0, 0.011))
    assert ok.status.value == "PASS" and ok.number == pytest.approx(100.0)


def test_a_distortion_that_folds_inside_the_image_fails() -> None:
    import numpy as np

    from companion.doctor.checks_camera import calibration_check
    from companion.vision.calibration import CameraCalibration

    K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
    good = calibration_check(CameraCalibration(640, 480, K, np.zeros(5)))
    assert good.status.value == "PASS" and good.number == pytest.approx(65.2, abs=0.1)
    bad = calibration_check(CameraCalibration(640, 480, K, [-1.0, 0.0, 0.0, 0.0, 0.0]))
    assert bad.status.value == "FAIL" and "calibrate again" in bad.detail, bad


def test_v4l2_driver_timestamps_are_judged_per_frame() -> None:
    """Every frame with a plausible driver stamp: PASS with the median capture ->
    receive; some without: FAIL (the daemon stamps those receive - latency); slow: WARN."""
    from companion.daemon.config import load_run_config
    from companion.doctor.checks_camera import _timestamps
    from companion.doctor.facts import CameraFacts

    rc = load_run_config(CONFIG["px4"], overrides={"camera.source": "/dev/video0"})
    ok = _timestamps(rc, CameraFacts("/dev/video0", frames=30,
                                     driver_latency_s=(0.012,) * 29 + (0.020,)))
    assert ok.status.value == "PASS" and ok.number == pytest.approx(0.012)
    assert "V4L2 driver's buffer timestamps" in ok.detail
    some = _timestamps(rc, CameraFacts("/dev/video0", frames=30, driver_latency_s=(0.01,) * 20))
    assert some.status.value == "FAIL" and some.value == "20 of 30"
    slow = _timestamps(rc, CameraFacts("/dev/video0", frames=30, driver_latency_s=(0.2,) * 30))
    assert slow.status.value == "WARN"
    none = _timestamps(rc, CameraFacts("/dev/video0", frames=30))
    assert none.status.value == "WARN" and "assumed" in none.value
