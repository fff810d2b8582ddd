"""Start a SITL the user has built (docs/sitl.md), for tests/test_sitl_*.py: PX4 SIH from
``PX4_SITL_DIR`` (its build dir: bin/px4, etc/), ArduCopter from ``ARDUPILOT_SITL_BIN``
with ``ARDUPILOT_SITL_DEFAULTS``. Only runs built binaries, headless, on loopback, in a
temporary working dir; never builds anything. Tests skip when the variables are unset."""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

AP_HOME = "-35.363261,149.165230,584,353"  # CMAC, ArduPilot's autotest home


def px4_dir() -> Path:
    d = os.environ.get("PX4_SITL_DIR", "")
    if not d or not (Path(d) / "bin" / "px4").exists():
        pytest.skip("PX4_SITL_DIR (a PX4 SITL build dir with bin/px4) not set")
    return Path(d)


def ardupilot_bin() -> tuple[Path, Path]:
    b, p = os.environ.get("ARDUPILOT_SITL_BIN", ""), os.environ.get("ARDUPILOT_SITL_DEFAULTS", "")
    if not b or not p or not Path(b).exists() or not Path(p).exists():
        pytest.skip("ARDUPILOT_SITL_BIN / ARDUPILOT_SITL_DEFAULTS not set")
    return Path(b), Path(p)


@contextlib.contextmanager
def px4_sih(tmp: Path) -> Iterator[subprocess.Popen[bytes]]:
    """PX4 SIH quadx, real time; links: GCS udp 14550, offboard 14540 (docs/sitl.md)."""
    d = px4_dir()
    env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim",
               PX4_SIM_MODEL="sihsim_quadx")
    env.pop("PX4_SIM_SPEED_FACTOR", None)
    with _launch([str(d / "bin" / "px4"), "-d", "-w", str(tmp), str(d / "etc"), "-s",
                  "etc/init.d-posix/rcS"], tmp, "px4.log", env) as p:
        yield p


@contextlib.contextmanager
def arducopter(tmp: Path) -> Iterator[subprocess.Popen[bytes]]:
    """ArduCopter SITL quad +, real time; TCP SERIAL0 5760, SERIAL1 5762, SERIAL2 5763."""
    b, defaults = ardupilot_bin()
    with _launch([str(b), "--model", "+", "--speedup", "1", "-I", "0", "--wipe", "--home",
                  AP_HOME, "--defaults", str(defaults), "--serial0", "tcp:0", "--serial1",
                  "tcp:2", "--serial2", "tcp:3"], tmp, "arducopter.log") as p:
        yield p


@contextlib.contextmanager
def _launch(cmd: list[str], tmp: Path, log_name: str, env: dict[str, str] | None = None
            ) -> Iterator[subprocess.Popen[bytes]]:
    """One SITL process in ``tmp``, its output in ``tmp/log_name``, stopped at the end.
    One SITL at a time on this machine (their ports are fixed): the suite's parallel
    workers queue on a lock file."""
    with open(Path(tempfile.gettempdir()) / "ibvs-sitl.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        with open(tmp / log_name, "wb") as log:
            p = subprocess.Popen(cmd, cwd=tmp, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                 stderr=subprocess.STDOUT, start_new_session=True)
        try:
            yield p
        finally:
            _stop(p)


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(10.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5.0)
