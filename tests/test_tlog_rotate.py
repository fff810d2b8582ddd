"""Earlier sessions' tlogs are kept (companion.logs.tlog_rotate): a restarted daemon never
overwrites the log of the flight before; the oldest go beyond daemon.tlog_keep files or
daemon.tlog_keep_total_mb together."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.configtools import ConfigError, build
from companion.daemon.config import DaemonConfig
from companion.logs.tlog_rotate import numbered, rotate
from tests.daemon_harness import fly


def sessions(tmp: Path, sizes: list[int]) -> Path:
    """companion.tlog and companion.1..N.tlog with the given sizes (newest first), each
    file's bytes naming its session."""
    p = tmp / "companion.tlog"
    for k, n in enumerate(sizes):
        Path(numbered(str(p), k)).write_bytes(bytes([k]) * n)
    return p


def contents(p: Path) -> list[tuple[str, int, int]]:
    return sorted((q.name, q.stat().st_size, q.read_bytes()[0]) for q in p.parent.glob("*.tlog"))


def test_each_session_moves_up_one_and_the_current_name_is_free(tmp_path):
    p = sessions(tmp_path, [10, 20, 30])
    assert rotate(str(p), keep=5, max_total_bytes=10**6) == []
    assert not p.exists()
    assert contents(p) == [("companion.1.tlog", 10, 0), ("companion.2.tlog", 20, 1),
                           ("companion.3.tlog", 30, 2)]


def test_beyond_keep_the_oldest_go(tmp_path):
    p = sessions(tmp_path, [10, 20, 30])
    notes = rotate(str(p), keep=2, max_total_bytes=10**6)
    assert contents(p) == [("companion.1.tlog", 10, 0), ("companion.2.tlog", 20, 1)]
    assert notes == [f"removed {numbered(str(p), 2)} (daemon.tlog_keep 2)"]
    sub = tmp_path / "keep0"
    sub.mkdir()
    p = sessions(sub, [5])
    rotate(str(p), keep=0, max_total_bytes=10**6)  # keep none: the old one is removed
    assert contents(p) == []


def test_beyond_the_total_size_the_oldest_go_newest_kept(tmp_path):
    p = sessions(tmp_path, [40, 50, 30, 20])
    notes = rotate(str(p), keep=10, max_total_bytes=100)
    assert contents(p) == [("companion.1.tlog", 40, 0), ("companion.2.tlog", 50, 1)]
    assert len(notes) == 2 and all("tlog_keep_total_mb" in n for n in notes)


def test_no_previous_tlog_is_nothing_to_do(tmp_path):
    assert rotate(str(tmp_path / "companion.tlog"), 3, 100) == []
    assert list(tmp_path.iterdir()) == []


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="tlog_keep"):
        build(DaemonConfig, {"tlog_keep": -1}, "x.yaml", "daemon")
    with pytest.raises(ConfigError, match="tlog_keep_total_mb"):
        build(DaemonConfig, {"tlog_keep_total_mb": 0.0}, "x.yaml", "daemon")


def test_a_second_daemon_run_keeps_the_first_flights_tlog(tmp_path):
    """Two loopback flights with the same --out DIR (a service restarted): the first
    flight's tlog is companion.1.tlog, byte for byte, and the second's companion.tlog."""
    first = fly(tmp_path, "px4", servo_s=3.0)
    assert first.rc == 0, first.stdout
    tlog = tmp_path / "companion.tlog"
    data = tlog.read_bytes()
    assert len(data) > 10_000
    second = fly(tmp_path, "px4", servo_s=3.0)
    assert second.rc == 0, second.stdout
    assert (tmp_path / "companion.1.tlog").read_bytes() == data
    assert tlog.stat().st_size > 10_000 and tlog.read_bytes() != data
