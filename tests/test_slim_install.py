"""The daemon's slim install (issue 14): ``companion run``, ``companion doctor`` and
``companion analyze`` work
with only ``[project.dependencies]`` (numpy, pymavlink, mavsdk, OpenCV, PyYAML). The
extras' modules (matplotlib, numba, pyulog, dask, pyarrow) and ``sim_bridge`` are refused
at import by ``tests/slim_runner.py`` in the daemon's own process, and any attempt to
import one is a failure: the boundary holds, not merely a fallback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.daemon_harness import Flight, fly
from tests.dataflash_synth import write_log
from tests.emulator_helpers import served
from tests.test_daemon_loopback import in_control

ROOT = Path(__file__).resolve().parents[1]
RUNNER = ROOT / "tests" / "slim_runner.py"


def slim(args: list[str], tmp: Path, attempts: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SLIM_ATTEMPTS": str(attempts)}
    return subprocess.run([sys.executable, str(RUNNER), *args], cwd=tmp, env=env,
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Flight, Path]:
    tmp = tmp_path_factory.mktemp("slim")
    attempts = tmp / "attempts.txt"
    os.environ["SLIM_ATTEMPTS"] = str(attempts)  # the daemon's environment (child_env)
    try:
        f = fly(tmp, "px4", servo_s=20.0,
                daemon_argv0=(sys.executable, str(RUNNER)))
    finally:
        del os.environ["SLIM_ATTEMPTS"]
    return f, attempts


def test_the_daemon_flies_the_emulator_without_the_extras(flight):
    """The px4 loopback of tests/test_daemon_loopback.py, the daemon on the slim set:
    it engages, streams setpoints and is within 0.10 m of the set point over its last
    2 s of servoing, then hands back to Hold; no module of an extra was asked for but
    numba (the optional ``[fast]`` extra), whose absence runs the kernels as plain
    Python."""
    f, attempts = flight
    assert f.rc == 0, f.stdout
    tried = set(attempts.read_text().split()) if attempts.exists() else set()
    assert tried <= {"numba"}, tried
    assert "law and feature kernels: plain Python (numba is not installed" in f.stdout
    ctl = in_control(f)
    assert ctl.any(), f.stdout
    t, e = f.truth["t_s"], f.err_m()
    last = ctl & (t >= t[ctl][-1] - 2.0)
    assert e[last].max() < 0.10, e[last].max()
    assert f.modes[-1] == "AUTO_LOITER"
    assert f.status["counters"]["setpoints_accepted"] > 0.95 * 50 * 15


def test_analyze_writes_the_text_and_html_report_without_plots(flight, tmp_path):
    """The slim flight's own tlog and a DataFlash log: summary, JSON and HTML are written,
    the missing plots are said once per log, and the exit code is 0."""
    f, _ = flight
    attempts = tmp_path / "attempts.txt"
    dflog = tmp_path / "flight.bin"
    write_log(str(dflog), generation="2014", seconds=60.0)
    out = tmp_path / "an"
    p = slim(["analyze", str(f.out / "companion.tlog"), str(dflog), "--out", str(out),
              "--json"], tmp_path, attempts)
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("report written without the plots: matplotlib is not "
                          "installed") == 2, p.stderr
    reports = sorted(out.rglob("report.html"))
    assert len(reports) == 2 and not list(out.rglob("*.png"))
    assert "Written without the plots" in reports[0].read_text()
    summary = (out / "summary.csv").read_text()
    assert "OFFBOARD" in summary and "tlog" in summary and "dataflash" in summary.lower()
    assert sorted(set(attempts.read_text().split())) == ["matplotlib"]  # asked, refused


def test_a_ulog_without_pyulog_is_a_row_naming_the_extra(tmp_path):
    attempts = tmp_path / "attempts.txt"
    ulg = tmp_path / "x.ulg"
    ulg.write_bytes(b"ULog\x01\x12\x35\x01" + np.uint64(1000).tobytes() + bytes(64))
    p = slim(["analyze", str(ulg), "--out", str(tmp_path / "an")], tmp_path, attempts)
    summary = (tmp_path / "an" / "summary.csv").read_text()
    assert "pip install 'ibvs-companion[analysis]'" in summary, (summary, p.stderr)
    assert "internal error" not in summary


def test_doctor_runs_without_the_extras(tmp_path):
    """``companion doctor`` against the PX4 emulator on the slim set: its table, exit 0,
    the target seen; no module of an extra was asked for."""
    attempts = tmp_path / "attempts.txt"
    with served(tmp_path, flavour="px4", camera=True) as s:
        p = slim(["doctor", str(ROOT / "configs/daemon/emulator_px4.yaml"), "--mavlink",
                  s.client_url, "--camera", s.camera_url, "--timeout", "20"], tmp_path,
                 attempts)
    assert p.returncode == 0, p.stdout + p.stderr
    assert not attempts.exists(), attempts.read_text()
    table = p.stdout.splitlines()[2:-1]  # under the title and the header, above the summary
    status = {}
    for x in table:  # "stream ATTITUDE  PASS  100.0 Hz / 100  ...": name, then its status
        toks = x.split()
        i = next(k for k, t in enumerate(toks) if t in ("PASS", "WARN", "FAIL", "SKIP"))
        status[" ".join(toks[:i])] = toks[i]
    assert status["target"] == "PASS" and status["link"] == "PASS", p.stdout
    assert set(status.values()) <= {"PASS", "WARN"}, p.stdout
    assert p.stdout.splitlines()[-1].endswith("0 FAIL -> exit 0"), p.stdout
