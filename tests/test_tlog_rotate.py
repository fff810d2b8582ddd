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


def _attitudes(path: Path) -> list[tuple[str, int]]:
    """(type, time_boot_ms or -1) of every message in a tlog, in order (pymavlink)."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path))
    out = []
    while (x := m.recv_match()) is not None:
        out.append((x.get_type(), getattr(x, "time_boot_ms", -1)))
    m.close()
    return out


def test_the_current_session_is_capped_in_parts_that_each_begin_with_the_header(tmp_path):
    """A 20 kB cap: every part ends at the first record that reaches the cap (at most one
    record over), the parts move up as earlier sessions' do, each begins with the header
    record (the session's config), and together they hold every record, in order."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from companion.logs.tlog_queue import AsyncTlog

    p = tmp_path / "companion.tlog"
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    q = AsyncTlog.open(p, append=False, max_bytes=20_000,
                       rollover=lambda: rotate(str(p), keep=50, max_total_bytes=10**9))
    q.write_header(bytes(mav.MAVLink_named_value_int_message(0, b"IBVSCFG1", 7).pack(enc)), 1)
    n = 2000
    pkts = [bytes(mav.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(enc))
            for k in range(n)]
    rec = max(len(b) for b in pkts) + 8  # a tlog record: 8-byte time stamp + packet
    for k, b in enumerate(pkts):
        q.write(b, 10 + k)
    said = q.close()
    parts = [Path(numbered(str(p), k)) for k in range(10) if Path(numbered(str(p), k)).exists()]
    assert len(parts) == q.rollovers + 1 >= 3
    assert sum("continued in a new file" in t for t in said) == q.rollovers, said
    seq = []
    for k, part in enumerate(reversed(parts)):  # the oldest is the highest number
        size = part.stat().st_size
        assert size < 20_000 + rec and (size >= 20_000 or k == len(parts) - 1)
        recs = _attitudes(part)
        assert recs[0] == ("NAMED_VALUE_INT", 0)  # the header first
        assert all(t == "ATTITUDE" for t, _ in recs[1:])
        seq += [ms for _, ms in recs[1:]]
    assert seq == list(range(n))  # none lost, none twice, in order


def test_a_part_that_cannot_be_moved_aside_grows_on_with_one_warning(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from companion.logs.tlog_queue import AsyncTlog

    def refuse() -> list[str]:
        raise PermissionError(13, "Permission denied")

    said: list[str] = []
    p = tmp_path / "companion.tlog"
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    q = AsyncTlog.open(p, append=False, max_bytes=5_000, rollover=refuse,
                       on_problem=lambda t: said.append(t) or True)
    for k in range(500):
        q.write(bytes(mav.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(enc)), k)
    said += q.close()
    assert [ms for _, ms in _attitudes(p)] == list(range(500))
    assert sum("cannot be moved aside" in t for t in said) == 1, said
    assert not Path(numbered(str(p), 1)).exists()


def test_the_cap_is_validated():
    with pytest.raises(ConfigError, match="tlog_max_mb"):
        build(DaemonConfig, {"tlog_max_mb": 0.0}, "x.yaml", "daemon")
    with pytest.raises(ConfigError, match="tlog_max_mb"):
        build(DaemonConfig, {"tlog_max_mb": 3000.0}, "x.yaml", "daemon")


def _config_text(path: Path) -> str | None:
    from pymavlink import mavutil

    from companion.daemon.logmsgs import parse_config

    m = mavutil.mavlink_connection(str(path))
    chunks = []
    while (x := m.recv_match(type="ENCAPSULATED_DATA")) is not None:
        chunks.append((x.seqnr, bytes(x.data)))
    m.close()
    return parse_config(chunks)


def test_a_capped_flight_is_logged_in_parts_that_each_carry_the_config(tmp_path):
    """The daemon with daemon.tlog_max_mb = 0.2 over a 3 s flight: several parts, each
    under the cap plus one record, and every part carries the session's config record
    (the same text), so replay can take any part alone."""
    f = fly(tmp_path, "px4", servo_s=3.0, daemon_set=("daemon.tlog_max_mb=0.2",))
    assert f.rc == 0, f.stdout
    p = tmp_path / "companion.tlog"
    parts = [Path(numbered(str(p), k)) for k in range(50) if Path(numbered(str(p), k)).exists()]
    assert len(parts) >= 3, [q.name for q in parts]
    assert all(q.stat().st_size < 200_000 + 300 for q in parts)
    texts = {_config_text(q) for q in parts}
    assert len(texts) == 1 and None not in texts
    assert "reached 0.2 MB: continued in a new file" in f.stdout
