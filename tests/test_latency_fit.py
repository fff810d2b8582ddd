"""The camera's latency measured from the image's motion against the attitude (issue 14:
"the latency measured, not assumed, where a source has none"):
companion.vision.latency_fit on known answers, and `companion latency` against the
emulator held by hand (the ``hand_held`` fault) with a known camera latency."""

from __future__ import annotations

import math
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from companion.frames import exp_so3
from companion.vision.latency_fit import fit_latency
from sim_bridge.faults import FaultEvent
from sim_bridge.serve_process import child_env, link_urls, start_serve
from tests.daemon_harness import BIN, serve_config

ROOT = Path(__file__).resolve().parents[1]


def _hand(u: np.ndarray, amp_deg: float = 8.0) -> np.ndarray:
    a = math.radians(amp_deg)
    return exp_so3(np.stack([a * np.sin(2 * np.pi * 0.7 * u),
                             a * np.sin(2 * np.pi * 0.9 * u + 1.0),
                             0.5 * a * np.sin(2 * np.pi * 0.45 * u + 2.0)], -1))


def _record(latency_s: float, seed: int, drift_m_s: float = 0.0, amp_deg: float = 8.0):
    """100 Hz attitude; 30 fps frames of a target 3 m ahead received ``latency_s`` after
    capture, 0.5 mrad of noise per mean bearing; the vehicle drifting sideways."""
    rng = np.random.default_rng(seed)
    ta = np.arange(0.0, 20.0, 0.01)
    tc = np.arange(0.5, 19.5, 1.0 / 30.0)
    d_W = np.array([3.0, 0.2, -0.1])[None, :] - np.outer(tc, [0.0, drift_m_s, 0.0])
    d_W /= np.linalg.norm(d_W, axis=1, keepdims=True)
    m = np.einsum("kji,kj->ki", _hand(tc, amp_deg), d_W) + rng.normal(0.0, 5e-4, (tc.size, 3))
    return tc + latency_s, m, ta, _hand(ta, amp_deg)


@pytest.mark.parametrize("latency_s", [0.012, 0.047, 0.150])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_fit_recovers_a_known_latency(latency_s: float, seed: int) -> None:
    """To 1 ms (3 % of a 30 fps frame; measured < 0.1 ms): at 0.9 rad/s rms the residual
    of a 1 ms error is 0.1 mrad per pair against 0.7 mrad of noise, over 560 pairs."""
    f = fit_latency(*_record(latency_s, seed))
    assert f.ok and abs(f.latency_s - latency_s) < 1e-3, f
    assert f.residual_rad < 0.5 * f.residual_at_zero_rad  # a pronounced minimum


def test_a_hands_sideways_drift_barely_moves_the_fit() -> None:
    """5 cm/s sideways at 3 m (1.7e-2 rad/s of bearing drift, 2 % of the rotation):
    within 2 ms."""
    f = fit_latency(*_record(0.047, 0, drift_m_s=0.05))
    assert f.ok and abs(f.latency_s - 0.047) < 2e-3, f


def test_no_latency_without_motion_or_frames() -> None:
    rx, m, ta, Ra = _record(0.047, 0, amp_deg=0.5)  # 0.06 rad/s rms
    f = fit_latency(rx, m, ta, Ra)
    assert not f.ok and "turn it by hand" in f.reason and f.rate_rms_rad_s < 0.15
    rx, m, ta, Ra = _record(0.047, 0)
    f = fit_latency(rx[:40], m[:40], ta, Ra)
    assert not f.ok and "at least 60 needed" in f.reason
    f = fit_latency(rx + 0.4, m, ta, Ra)  # beyond the 0.3 s searched
    assert not f.ok and "edge" in f.reason


def test_the_hand_held_fault_is_checked() -> None:
    with pytest.raises(ValueError, match=r"amplitude_deg 45.0 not in \(0, 30\]"):
        FaultEvent("hand_held", 0.0, amplitude_deg=45.0)


def test_companion_latency_measures_the_emulators_camera_latency() -> None:
    """`sim-bridge serve` held by hand (6 deg, about 0.5 rad/s rms) with a camera 80 ms
    late; `companion latency` over MAVLink and the MJPEG stream (its headers unused):
    80 ms plus the loopback's encode and transport (2 ms measured), within 10 ms (the
    clock map's offset lags by the link's delay; a busy machine's scheduling)."""
    with tempfile.TemporaryDirectory(prefix="lat_") as d:
        tmp = Path(d)
        s_url, d_url = link_urls("px4")
        cfg = serve_config(tmp, "px4", [{"kind": "hand_held", "start_s": 0.0,
                                         "amplitude_deg": 6.0}],
                           extra={"sensing": {"camera_latency_s": 0.08}})
        serve = start_serve([str(cfg), "--url", s_url, "--mjpeg-port", "0"],
                            ready_timeout_s=30.0)
        try:
            r = subprocess.run([str(BIN / "companion"), "latency",
                                str(ROOT / "configs/daemon/emulator_px4.yaml"), "--mavlink",
                                d_url, "--camera", serve.camera_url, "--duration", "12"],
                               capture_output=True, text=True, env=child_env(), timeout=120)
        finally:
            serve.stop(10.0)
    assert r.returncode == 0, r.stdout + r.stderr
    got = re.search(r"camera latency \(capture -> receive, on the autopilot clock\): "
                    r"([\d.]+) ms over (\d+) frame pairs", r.stdout)
    assert got is not None, r.stdout
    assert abs(float(got.group(1)) - 80.0) < 10.0 and int(got.group(2)) >= 150, r.stdout
    assert "set camera.latency_s: 0.0" in r.stdout
