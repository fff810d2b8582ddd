"""Data safety in loopback flights (real processes, real MAVLink and MJPEG): the tlog of a
SIGKILLed daemon parses and loses at most the last 100 ms; a restart after a kill while
servoing comes up passive; a disk that fills up mid-flight, or is read-only at start, is
a warning while control goes on. The full campaign (>= 20 kills, the read-only-mid-flight
ext4 case) is `benchmarks/kill_campaign.py`; results in docs/reliability.md."""

from __future__ import annotations

import os
import random
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.data_safety_disk import disk_at_start, disk_midflight, mounts_available
from tests.data_safety_harness import (
    LOSS_BUDGET_MS,
    Session,
    emulator,
    kill_run,
    restart_is_passive,
)

KILLS = int(os.environ.get("DATA_SAFETY_KILLS", "2"))
needs_mounts = pytest.mark.skipif(not mounts_available(),
                                  reason="`unshare -m` cannot mount a tmpfs here (needs root or "
                                  "user namespaces): the disk cases need it")


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    with emulator(tmp_path_factory.mktemp("kills")) as s:
        yield s


def test_sigkill_tlogs_parse_and_lose_at_most_100_ms(session: Session) -> None:
    rng = random.Random(int(os.environ.get("DATA_SAFETY_SEED", "6")))
    results = []
    for i in range(KILLS):
        # the first kill in the pre-engage phases, the others anywhere up to ~6 s of servo
        results.append(kill_run(session, i, rng, (0.5, 2.0) if i == 0 else (1.0, 11.0)))
    for r in results:
        assert r.parsed, r
        # requirement: at most the last 100 ms lost; plus the time the daemon's threads on
        # the record's path waited for a CPU just before the kill (the load's term, 0 idle)
        assert r.loss_ms is not None and r.loss_ms <= LOSS_BUDGET_MS + r.load_ms, r
        assert r.loss_pymavlink_ms == pytest.approx(r.loss_ms, abs=1e-3)
    phases = {r.phase for r in results}
    assert phases & {"WAIT_TARGET", "READY", "PRESTREAM", "ENGAGING"}, results
    servo = [r for r in results if r.phase == "SERVO"]
    if not servo:  # make sure one kill hits the servo phase
        servo = [kill_run(session, KILLS, rng, (9.0, 11.0))]
        assert servo[0].ok_under_load and servo[0].phase == "SERVO", servo
    ok, text = restart_is_passive(session, session.tmp / f"kill{servo[0].run:02d}")
    assert ok, text


@needs_mounts
def test_read_only_tlog_at_start_is_a_warning_and_control_runs(session: Session) -> None:
    r = disk_at_start(session, "tmpfs_ro")
    assert r.rc == 0, r.stdout
    path = session.tmp / "tmpfs_ro_disk" / "companion.tlog"
    assert r.warnings[0].endswith(f"warning: tlog {path} cannot be opened: Read-only file "
                                  "system (EROFS); flying without a flight log (retrying "
                                  "every 5 s), control continues"), r.stdout
    assert r.rate_ok(), r
    assert any("Read-only file system (EROFS)" in t for t in r.statustexts), r


@needs_mounts
def test_disk_full_mid_flight_is_a_warning_and_the_flight_converges(tmp_path: Path) -> None:
    r = disk_midflight(tmp_path, "tmpfs", servo_s=20.0)
    assert r.rc == 0, r.stdout
    path = tmp_path / "disk" / "companion.tlog"
    assert r.warnings[0].endswith(f"warning: tlog {path}: No space left on device (ENOSPC): "
                                  "flight-log records are being dropped, control continues")
    assert any("writing again" in w for w in r.warnings), r.warnings
    assert any("ENOSPC" in t for t in r.statustexts), r
    # setpoints went on at the rate through the failure, and the flight converged
    assert r.rate_ok(), r
    assert r.err_end_m is not None and r.err_end_m < 0.15, r
    # what the daemon wrote parses, up to after the disk had room again
    c = r.tlog
    assert c is not None and c["n_crc_errors"] == 0 and c["n_garbage_bytes"] == 0, c
    assert c["n_truncated"] <= 1 and c["t_last_s"] > r.t_back_s + 2.0, c
