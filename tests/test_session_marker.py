"""The servo-session marker (companion/daemon/session_marker.py): written atomically,
read back, cleared; failures are reported as text, never raised."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from companion.daemon import session_marker as sm


def test_mark_read_clear(tmp_path: Path) -> None:
    p = str(tmp_path / "companion.session")
    assert sm.stale_session(p) is None
    assert sm.mark(p, 12.3456, "companion.tlog") is None
    d = json.loads(Path(p).read_text())
    assert d == {"pid": os.getpid(), "t_engaged_s": 12.346, "tlog": "companion.tlog"}
    desc = sm.stale_session(p)
    assert desc is not None and f"pid {os.getpid()}" in desc and "12.346" in desc
    assert [f.name for f in tmp_path.iterdir()] == ["companion.session"]  # no temp left
    assert sm.clear(p) is None and sm.stale_session(p) is None
    assert sm.clear(p) is None  # clearing twice is fine


def test_disabled_and_unreadable(tmp_path: Path) -> None:
    assert sm.stale_session("") is None and sm.mark("", 1.0, "") is None
    p = tmp_path / "s"
    p.write_text("{not json")
    assert sm.stale_session(str(p)) == "unreadable marker"  # still counts as stale


@pytest.mark.skipif(os.geteuid() == 0, reason="running as root: root ignores the "
                    "read-only directory mode this test relies on")
def test_read_only_directory_is_reported_not_raised(tmp_path: Path) -> None:
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        err = sm.mark(str(d / "s"), 1.0, "x")
        assert err is not None and "not written" in err
    finally:
        d.chmod(0o700)


def test_unwritable_path_is_reported_not_raised(tmp_path: Path) -> None:
    err = sm.mark(str(tmp_path / "no" / "such" / "dir" / "s"), 1.0, "x")
    assert err is not None and "not written" in err
