"""Hand-overs on the emulator with the shipped defaults (docs/daemon.md#hand-over): another
controller holds the vehicle in the control mode (GUIDED_NOGPS / OFFBOARD, through
:class:`tests.handover_router.Router`), then `companion run --engage` starts. Real
processes (`sim-bridge serve`, `companion run`) on real UDP sockets, in real time.

Each flight checks, by the emulator's ground truth, that every hand-over failure (a
refused engage, an engage that times out) and the end of a session leave the vehicle in
a mode that holds altitude within 1 s (the requirement), and that it did hold it.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.serve_process import child_env, start_serve, stop_process
from tests.daemon_harness import BIN, ROOT, STALE_SET, read_truth, serve_config
from tests.handover_router import Router

SAFE = {"ardupilot": "BRAKE", "px4": "HOLD"}
CONTROL = {"ardupilot": "GUIDED_NOGPS", "px4": "OFFBOARD"}
TRUTH_NAME = {"HOLD": "AUTO_LOITER"}  # the emulator's ground truth names PX4's Hold so


def _daemon(tmp: Path, name: str, flavour: str, r: Router, camera: str, *extra: str,
            until: str, linger_s: float = 1.7, timeout_s: float = 40.0) -> str:
    """`companion run --engage` through the router until ``until`` shows in its output
    (then ``linger_s`` more) or it exits; its stdout."""
    out = tmp / name
    out.mkdir()
    cmd = [str(BIN / "companion"), "run", str(ROOT / "configs" / "daemon" /
                                              f"emulator_{flavour}.yaml"),
           "--mavlink", r.daemon_url, "--camera", camera, "--engage", "--out", str(out),
           "--set", STALE_SET, *extra]
    with open(out / "daemon.txt", "w") as log:
        d = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True,
                             env=child_env(), cwd=tmp)
        t_end, seen = time.monotonic() + timeout_s, None
        while d.poll() is None and time.monotonic() < t_end:
            time.sleep(0.1)
            if seen is None and until in (out / "daemon.txt").read_text():
                seen = time.monotonic()
            if seen is not None and time.monotonic() - seen > linger_s:
                break
        stop_process(d, 5.0)
    return (out / "daemon.txt").read_text()


def _t(stdout: str, marker: str) -> float:
    """The autopilot time of the daemon's line containing ``marker``."""
    line = next(x for x in stdout.splitlines() if marker in x and x.startswith("companion: t="))
    return float(line.split()[1][2:])


def _line(stdout: str, marker: str) -> str:
    return next(x for x in stdout.splitlines() if marker in x)


def _held(truth: dict[str, np.ndarray], modes: list[str], t0: float, safe: str) -> float:
    """Seconds from ``t0`` until the truth shows ``safe``; and asserts the altitude is
    held from then for 1.5 s (within 0.15 m: BRAKE / Hold stop a ~0.1 m/s drift; the
    2.4 m/s descent of LOITER with RC3 low would leave it in 0.1 s)."""
    t = truth["t_s"]
    safe = TRUTH_NAME.get(safe, safe)
    k = next(i for i in range(len(t)) if t[i] >= t0 and modes[i] == safe)
    win = (t >= t[k]) & (t <= t[k] + 1.5)
    assert t[win][-1] - t[k] > 1.4  # the truth covers the window
    z = truth["z_m"][win]
    assert np.ptp(z) < 0.15, (safe, np.ptp(z))
    assert all(m == safe for m, w in zip(modes, win, strict=True) if w)
    return float(t[k] - t0)


def _fly(tmp: Path, flavour: str) -> tuple[list[str], dict[str, np.ndarray], list[str]]:
    cfg = serve_config(tmp, flavour)
    r = Router(flavour)
    serve = start_serve([str(cfg), "--autopilot", flavour, "--url", r.emulator_url,
                         "--speed", "1", "--mjpeg-port", "0", "--truth-log",
                         str(tmp / "truth.csv")], cwd=tmp, ready_timeout_s=30.0)
    outs = []
    try:
        cam = serve.camera_url
        r.wait_held(1.0, 20.0)
        if flavour == "ardupilot":  # 1. no take-over allowed: refused, handed to BRAKE
            outs.append(_daemon(tmp, "refused", flavour, r, cam, until="-> FAILSAFE"))
        else:  # 1. the law would trip at once: waits, times out, handed to Hold
            outs.append(_daemon(tmp, "timeout", flavour, r, cam, "--takeover", "--set",
                                "daemon.failsafe.delta1_max=0.05", "--set",
                                "daemon.machine.engage_timeout_s=5", until="-> FAILSAFE"))
        r.take()
        r.wait_held(1.0, 20.0)
        # 2. the plain hand-over: take-over from the other controller, 3 s of servoing
        outs.append(_daemon(tmp, "takeover", flavour, r, cam, "--takeover", "--duration",
                            "3", until="exit:", linger_s=0.5))
        time.sleep(1.8)  # the truth of the safe mode's first 1.5 s
    finally:
        serve.stop()
        r.close()
    truth, modes = read_truth(tmp / "truth.csv")
    return outs, truth, modes


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_handover_from_another_controller_and_every_failure_holds_altitude(
        tmp_path: Path, flavour: str) -> None:
    (first, take), truth, modes = _fly(tmp_path, flavour)
    safe, ctl = SAFE[flavour], CONTROL[flavour]
    # the safe mode was chosen and said at start (the emulator has a position estimate)
    assert f"safe mode {safe}: holds position and altitude" in first, first
    # 1. the failure, with its reason, handed to the safe mode within 1 s
    if flavour == "ardupilot":
        assert f"engage refused: the autopilot is already in {ctl}" in first, first
        assert "set daemon.takeover: true (--takeover)" in first
    else:
        assert "engage waits: |delta1| =" in first, first
        assert "engage timed out after 5." in first, first
        assert "daemon.failsafe.delta1_max 0.05 (the image" in _line(first, "timed out")
    assert f"handing the vehicle to {safe}" in first
    dt = _held(truth, modes, _t(first, "-> FAILSAFE"), safe)
    assert dt < 1.0, (dt, first)
    # 2. the take-over: hover measured in the other controller's mode, engaged at once
    assert "median of" in take and f"samples in {ctl})" in take, take
    assert f"-> SERVO: engage: taking over {ctl}" in take, take
    assert "SERVO -> DONE: servoed 3.0 s" in take
    dt = _held(truth, modes, _t(take, "SERVO -> DONE"), safe)
    assert dt < 1.0, (dt, take)
