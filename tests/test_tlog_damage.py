"""Damaged tlogs: every intact packet still parses, the damage is counted, never fatal;
and the result does not depend on the chunk size."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from companion.logs.mavframe import PacketStatus, TimestampPolicy
from companion.logs.reader import TlogData, iter_tlog_packets, read_tlog
from tests.tlog_synth import SynthRecord, make_records, tlog_bytes

DAY_US = 86_400 * 10**6


def _accepted(path: Path, **kw: object) -> list[tuple[int, bytes]]:
    return [(p.timestamp_us, p.packet) for p in iter_tlog_packets(path, **kw)
            if p.status is PacketStatus.OK]


def _known(recs: list[SynthRecord]) -> list[tuple[int, bytes]]:
    return [(r.ts_us, r.packet) for r in recs if r.name is not None]


def _unsigned(pkt: bytes) -> bytes:
    """The CRC-covered part of a packet (the 13-byte signature is not covered)."""
    return pkt[:-13] if pkt[0] == 0xFD and pkt[2] & 1 else pkt


@pytest.fixture(scope="module")
def recs() -> list[SynthRecord]:
    return make_records(5000, seed=3, short_v1=True)


def test_garbage_between_records(tmp_path: Path, recs: list[SynthRecord]) -> None:
    rng = np.random.default_rng(7)
    parts: list[bytes] = []
    injected = skipped_unknown = 0
    after_garbage = False
    for k, r in enumerate(recs):
        if k == 0 or k == 2500 or rng.random() < 0.02:
            size = 100_000 if k == 2500 else int(rng.integers(1, 300))
            g = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            parts.append(g)
            injected += len(g)
            after_garbage = True
        rec = struct.pack(">Q", r.ts_us) + r.packet
        if after_garbage and r.name is None:  # resync wants a CRC-verified packet
            skipped_unknown += len(rec)
        else:
            after_garbage = False
        parts.append(rec)
    path = tmp_path / "garbage.tlog"
    path.write_bytes(b"".join(parts))
    assert _accepted(path) == _known(recs)
    st = read_tlog(path).stats
    assert st.n_garbage_bytes == injected + skipped_unknown
    assert injected > 110_000 and st.n_resyncs > 90
    assert st.n_crc_errors == st.n_bad_timestamps == st.n_truncated == 0


@pytest.mark.parametrize("cut_into", [3, 8, 12, -3])  # timestamp, magic, header, CRC
def test_truncated_end(tmp_path: Path, recs: list[SynthRecord], cut_into: int) -> None:
    data = tlog_bytes(recs)
    last = 8 + len(recs[-1].packet)
    keep = len(data) - last + (cut_into if cut_into > 0 else last + cut_into)
    path = tmp_path / "cut.tlog"
    path.write_bytes(data[:keep])
    assert _accepted(path) == _known(recs[:-1])
    st = read_tlog(path).stats
    assert (st.n_truncated, st.n_truncated_bytes) == (1, keep - (len(data) - last))
    assert st.n_garbage_bytes == st.n_crc_errors == 0


def test_cut_record_then_appended_session(tmp_path: Path, recs: list[SynthRecord]) -> None:
    """A writer killed mid-record, then a new session appended to the same file."""
    data = tlog_bytes(recs[:3000])
    cut = len(data) - 8 - len(recs[2999].packet) + 8 + 7  # 7 bytes into record 2999
    later = [SynthRecord(r.ts_us + 600 * 10**6, r.packet, r.name) for r in recs[3000:]]
    path = tmp_path / "appended.tlog"
    path.write_bytes(data[:cut] + tlog_bytes(later))
    assert _accepted(path) == _known(recs[:2999]) + _known(later)
    st = read_tlog(path).stats
    # the cut record is still a record: its header is there, its CRC or msgid is not
    assert st.n_records == len(recs) and st.n_garbage_bytes == st.n_bad_timestamps == 0
    n_unknown = sum(r.name is None for r in recs)
    assert st.n_crc_errors + st.n_unknown_msgid - n_unknown == 1


def test_bit_flips(tmp_path: Path, recs: list[SynthRecord]) -> None:
    data = bytearray(tlog_bytes(recs))
    starts = np.cumsum([0] + [8 + len(r.packet) for r in recs])
    rng = np.random.default_rng(11)
    flips = rng.choice(len(data) * 8, 300, replace=False)
    hit: set[int] = set()
    for f in flips.tolist():
        data[f // 8] ^= 1 << (f % 8)
        hit.add(int(np.searchsorted(starts, f // 8, side="right")) - 1)
    path = tmp_path / "flipped.tlog"
    path.write_bytes(bytes(data))
    got = _accepted(path)
    intact = [(r.ts_us, r.packet) for k, r in enumerate(recs) if k not in hit and r.name]
    assert set(intact) <= set(got)
    originals = {_unsigned(r.packet) for r in recs}
    assert all(_unsigned(p) in originals for _, p in got)  # nothing made up
    # a record whose CRC-covered bytes were hit is never accepted
    covered_hit = set()
    for f in flips.tolist():
        k = int(np.searchsorted(starts, f // 8, side="right")) - 1
        off = f // 8 - int(starts[k])
        if 8 <= off < 8 + len(_unsigned(recs[k].packet)):
            covered_hit.add(recs[k].packet)
    assert not covered_hit & {p for _, p in got}
    st = read_tlog(path).stats
    assert len(got) == st.n_packets_ok
    assert len(hit) > 280 and len(intact) == len(_known(recs)) - len(
        [k for k in hit if recs[k].name])
    assert st.n_crc_errors > 150 and st.n_resyncs > 5
    assert st.n_crc_errors + st.n_bad_timestamps + st.n_unknown_msgid <= st.n_records


def _with_ts(recs: list[SynthRecord], change: dict[int, int]) -> list[SynthRecord]:
    return [SynthRecord(change.get(k, r.ts_us), r.packet, r.name) for k, r in enumerate(recs)]


def test_broken_timestamps_are_skipped_and_counted(tmp_path: Path,
                                                   recs: list[SynthRecord]) -> None:
    known = [k for k, r in enumerate(recs) if r.name]
    broken = {known[0]: 0,  # first record: zero
              known[100]: 0,
              known[200]: recs[known[200]].ts_us + 365 * DAY_US,  # far outside the span
              known[300]: recs[known[300]].ts_us - 3600 * 10**6,  # an hour backwards
              known[400]: 2**64 - 1}
    path = tmp_path / "ts.tlog"
    path.write_bytes(tlog_bytes(_with_ts(recs, broken)))
    pk = list(iter_tlog_packets(path))
    assert len(pk) == len(recs)
    bad = [k for k, p in enumerate(pk) if p.status is PacketStatus.BAD_TIMESTAMP]
    assert bad == sorted(broken)
    st = read_tlog(path).stats
    assert st.n_bad_timestamps == 5 and st.n_packets_ok == len(known) - 5
    assert st.t_first_s == recs[known[1]].ts_us * 1e-6


def test_clock_steps_are_followed_spikes_are_not(tmp_path: Path,
                                                 recs: list[SynthRecord]) -> None:
    """A companion computer's clock set by NTP mid-flight (+3 days), a 2 s step back and a
    60 s gap (link lost) are followed: no record lost. Isolated spikes (+200 s, +3 s, a
    flipped bit 24 = +16.8 s) are not confirmed by the records after them: bad."""
    ts = [r.ts_us for r in recs]
    ts = ts[:1000] + [t + 3 * DAY_US for t in ts[1000:]]
    ts = ts[:2000] + [t - 2 * 10**6 for t in ts[2000:]]
    ts = ts[:2500] + [t + 60 * 10**6 for t in ts[2500:]]
    known = [k for k, r in enumerate(recs) if r.name]
    spikes = [known[3000], known[3500], known[4000]]
    ts[spikes[0]] += 200 * 10**6
    ts[spikes[1]] += 3 * 10**6
    ts[spikes[2]] ^= 1 << 24
    moved = [SynthRecord(t, r.packet, r.name) for t, r in zip(ts, recs, strict=True)]
    path = tmp_path / "steps.tlog"
    path.write_bytes(tlog_bytes(moved))
    bad = [(p.timestamp_us, p.packet) for p in iter_tlog_packets(path)
           if p.status is PacketStatus.BAD_TIMESTAMP]
    assert bad == [(moved[k].ts_us, moved[k].packet) for k in spikes]
    assert _accepted(path) == [x for k, x in enumerate(_known(moved)) if known[k] not in spikes]
    st = read_tlog(path).stats
    assert st.n_bad_timestamps == 3
    assert st.duration_s == pytest.approx((ts[-1] - ts[0]) * 1e-6)
    # without confirmation every plausible jump is taken at face value
    blind = read_tlog(path, timestamps=TimestampPolicy(confirm_records=1))
    assert blind.stats.n_packets_ok == st.n_packets_ok + 3
    with pytest.raises(ValueError, match="confirm_records"):
        TimestampPolicy(confirm_records=0)
    with pytest.raises(ValueError, match="min_us"):
        TimestampPolicy(min_us=10, max_us=5)
    with pytest.raises(ValueError, match="confirm_gap_s"):
        TimestampPolicy(confirm_gap_s=500.0)


def _assert_same(a: TlogData, b: TlogData) -> None:
    assert a.stats == b.stats
    assert list(a.columns) == list(b.columns)
    for name, ca in a.columns.items():
        cb = b.columns[name]
        assert np.array_equal(ca.t_s, cb.t_s) and np.array_equal(ca.seq, cb.seq)
        for f, x in ca.fields.items():
            y = cb.fields[f]
            assert list(x) == list(y) if x.dtype == object else np.array_equal(
                x.view(np.uint8), y.view(np.uint8)), (name, f)


def test_chunk_size_does_not_change_anything(tmp_path: Path) -> None:
    recs = make_records(1500, seed=21, short_v1=True)
    rng = np.random.default_rng(3)
    data = bytearray()
    for k, r in enumerate(recs):
        if rng.random() < 0.03:
            data += rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
        ts = 0 if k % 97 == 5 else r.ts_us
        data += struct.pack(">Q", ts) + r.packet
    for f in rng.choice(len(data) * 8, 40, replace=False).tolist():
        data[f // 8] ^= 1 << (f % 8)
    path = tmp_path / "mess.tlog"
    path.write_bytes(bytes(data[:-5]))
    ref = read_tlog(path)
    st = ref.stats
    assert st.n_garbage_bytes > 0 and st.n_crc_errors > 0 and st.n_bad_timestamps > 10
    assert st.n_truncated == 1 and st.n_unknown_msgid > 0
    # Every reading path is checked with a chunk smaller than the smallest record (19 B),
    # so that every record and most headers straddle chunks, and with larger chunks. The
    # two small sizes (7 and 13 B: boundaries at every offset of the records, in two
    # patterns) are shared out between the paths rather than each path reading at both:
    # a 7-byte read feeds the framer 12,600 times (~70 % of this test's time before).
    req = ["ATTITUDE", "STATUSTEXT"]
    ref_req = read_tlog(path, req, verify_crc="requested")
    for chunk in (7, 1000, 4096):
        _assert_same(ref, read_tlog(path, chunk_bytes=chunk))
    for chunk in (13, 1000, 4096):
        _assert_same(ref_req, read_tlog(path, req, verify_crc="requested", chunk_bytes=chunk))
    assert list(iter_tlog_packets(path, chunk_bytes=13)) == list(iter_tlog_packets(path))


def test_analyze_survives_a_log_whose_every_timestamp_is_implausible(tmp_path: Path) -> None:
    """Found by fuzzing: every record refused for its timestamp left nothing for the
    link-quality table, which then crashed; now it is an empty table and a damage count."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from companion.logs.analyze_load import analyze_log

    packer = mav.MAVLink(None, 1, 1)
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    p = tmp_path / "bad_ts.tlog"
    p.write_bytes(b"".join(struct.pack(">Q", 2**62 + k * 7919) + bytes(hb.pack(packer))
                           for k in range(200)))
    a = analyze_log(p)
    assert a.summary.links == () and a.summary.damage.bad_timestamps == 200
