"""Fast tlog reader == pymavlink's own decoding, field by field (floats bit-exact).

Reference: ``mavutil.mavlink_connection(path)`` + ``recv_match()`` loop, pymavlink's
MAVLink 2 ``ardupilotmega`` dialect. Logs: synthetic ones made by pymavlink's encoder
(tests/tlog_synth.py) and the real ArduCopter flight /work/shared/data/dronekit_flight.tlog.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from companion.logs.mavcrc import crc_with_extra
from companion.logs.mavframe import PacketStatus
from companion.logs.mavschema import load_dialect
from companion.logs.reader import (
    MessageColumns,
    TlogFormatError,
    iter_tlog_packets,
    read_tlog,
)
from tests.tlog_synth import (
    UNKNOWN_MSGID,
    _strict_v1,
    make_records,
    pymavlink_messages,
    write_tlog,
)

# ../shared beside the checkout (as CI lays it), else the workplace's copy
_SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "dronekit_flight.tlog"
DRONEKIT = Path(os.environ.get("DRONEKIT_TLOG", _SHARED if _SHARED.exists()
                               else "/work/shared/data/dronekit_flight.tlog"))


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(
        np.ascontiguousarray(a).view(np.uint8), np.ascontiguousarray(b).view(np.uint8))


def assert_equals_pymavlink(col: MessageColumns, msgs: list) -> None:
    """Every field of every message equal (bit-exact), plus timestamps and header."""
    assert len(col) == len(msgs), col.name
    assert _same_bits(col.t_s, np.array([m._timestamp for m in msgs])), col.name
    assert np.array_equal(col.sysid, [m.get_srcSystem() for m in msgs])
    assert np.array_equal(col.compid, [m.get_srcComponent() for m in msgs])
    assert np.array_equal(col.seq, [m.get_seq() for m in msgs])
    assert list(col.fields) == list(msgs[0].get_fieldnames()) if msgs else True
    for name, arr in col.fields.items():
        ref = [getattr(m, name) for m in msgs]
        if arr.dtype == object:
            assert list(arr) == ref, (col.name, name)
        else:
            assert _same_bits(arr, np.array(ref, dtype=arr.dtype)), (col.name, name)


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    recs = make_records(6000, seed=11)
    path = tmp_path_factory.mktemp("tlog") / "synth.tlog"
    write_tlog(path, recs)
    return path, recs


def test_synthetic_log_equals_pymavlink_field_by_field(synth: tuple[Path, list]) -> None:
    path, recs = synth
    data = read_tlog(path)
    ref = pymavlink_messages(path)
    known = {k: v for k, v in ref.items() if not k.startswith("UNKNOWN_")}
    assert "BAD_DATA" not in ref
    assert set(data.columns) == set(known)
    assert len(known) == 25  # incl. ATTITUDE, HIGHRES_IMU, SET_ATTITUDE_TARGET, STATUSTEXT...
    for name, msgs in known.items():
        assert_equals_pymavlink(data[name], msgs)
    st = data.stats
    n_unknown = sum(r.name is None for r in recs)
    assert len(ref[f"UNKNOWN_{UNKNOWN_MSGID}"]) == n_unknown == st.n_unknown_msgid > 30
    assert st.n_packets_ok == len(recs) - n_unknown == sum(len(v) for v in known.values())
    assert st.n_crc_errors == st.n_garbage_bytes == st.n_bad_timestamps == st.n_truncated == 0
    # the log really exercises every framing case
    dia = load_dialect()
    v1 = [r for r in recs if r.packet[0] == 0xFE]
    v2 = [r for r in recs if r.packet[0] == 0xFD and r.name]
    assert st.n_v1 == len(v1) > 500 and st.n_v2 == len(v2) > 3000
    assert st.n_signed == sum(r.packet[2] & 1 for r in v2) > 1000
    short_v2 = [r for r in v2 if r.packet[1] < dia.by_name[r.name].size]
    short_v1 = [r for r in v1 if r.packet[1] < dia.by_name[r.name].size]
    assert len(short_v2) > 1000 and len(short_v1) > 100  # truncated / base-fields-only


def test_type_filter_and_crc_modes_give_the_same_columns(synth: tuple[Path, list]) -> None:
    path, _ = synth
    full = read_tlog(path)
    wanted = ["ATTITUDE", "SET_ATTITUDE_TARGET", "STATUSTEXT", "GPS_RAW_INT"]
    for mode in ("all", "requested"):
        part = read_tlog(path, wanted, verify_crc=mode)
        assert list(part.columns) == wanted
        for name in wanted:
            a, b = full[name], part[name]
            assert _same_bits(a.t_s, b.t_s) and np.array_equal(a.seq, b.seq)
            for f in a.fields:
                assert (list(a.fields[f]) == list(b.fields[f]) if a.fields[f].dtype == object
                        else _same_bits(a.fields[f], b.fields[f]))
        assert part.stats.counts_by_type == full.stats.counts_by_type
    part = read_tlog(path, wanted, verify_crc="requested")
    # verified: the requested types (+ the few others checked while synchronising)
    n_req = sum(len(part[n]) for n in wanted)
    assert n_req <= part.stats.n_packets_ok <= n_req + 5
    assert part.stats.n_unverified + part.stats.n_packets_ok == full.stats.n_packets_ok
    calls: list[tuple[int, int]] = []
    read_tlog(path, wanted, chunk_bytes=100_000, progress=lambda d, t: calls.append((d, t)))
    size = path.stat().st_size
    assert calls == [(min(k * 100_000, size), size) for k in range(1, len(calls) + 1)]
    assert calls[-1] == (size, size)
    # per-source selection
    att = full["ATTITUDE"]
    gimbal = att.from_source(1, 154)
    assert 0 < len(gimbal) < len(att) and set(gimbal.compid) == {154}
    assert np.array_equal(gimbal.fields["roll"], att.fields["roll"][att.compid == 154])
    # a requested type absent from the log gives empty, correctly typed columns
    empty = read_tlog(path, ["ESC_TELEMETRY_1_TO_4"])["ESC_TELEMETRY_1_TO_4"]
    assert len(empty) == 0 and empty.fields["rpm"].shape == (0, 4)


def test_raw_packets_carry_the_wire_packets(synth: tuple[Path, list]) -> None:
    path, recs = synth
    pk = list(iter_tlog_packets(path, chunk_bytes=50_000))
    assert len(pk) == len(recs)
    for p, r in zip(pk, recs, strict=True):
        assert p.packet == r.packet and p.timestamp_us == r.ts_us
        assert p.status is (PacketStatus.OK if r.name else PacketStatus.UNKNOWN_MSGID)
        assert p.name == r.name and p.version == (2 if r.packet[0] == 0xFD else 1)
        assert (p.signature is not None) == (p.version == 2 and bool(r.packet[2] & 1))
        if p.signature is not None:
            assert len(p.signature) == 13 and p.signature[0] == 3  # link id of the signer
    assert pk[1].offset == 8 + len(recs[0].packet)


def test_short_v1_packets_after_v2_pymavlink_misframes_we_do_not(tmp_path: Path) -> None:
    """A strict MAVLink 1 COMMAND_ACK is 11 bytes. After a MAVLink 2 packet pymavlink's
    parser asks for ``HEADER_LEN_V2 + 2 = 12`` bytes, swallows the first byte of the next
    record's timestamp and mis-frames what follows (also while mavmmaplog indexes the
    file). The generator ground truth is the reference here."""
    mav = apm.MAVLink(None, 1, 1)
    pkts = []
    for msg, v1 in ((apm.MAVLink_heartbeat_message(2, 3, 81, 5, 4, 3), False),
                    (apm.MAVLink_command_ack_message(400, 0, 0, 0, 0, 0), True),
                    (apm.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6), False),
                    (apm.MAVLink_attitude_message(1001, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6), False),
                    (apm.MAVLink_heartbeat_message(2, 3, 81, 5, 4, 3), False)):
        p = msg.pack(mav, force_mavlink1=v1)
        pkts.append(_strict_v1(p, "COMMAND_ACK", msg.crc_extra) if v1 else p)
        mav.seq += 1
    assert len(pkts[1]) == 11
    path = tmp_path / "short.tlog"
    t0 = 1_700_000_000_000_000
    path.write_bytes(b"".join(struct.pack(">Q", t0 + 1000 * i) + p for i, p in enumerate(pkts)))
    got = [(p.timestamp_us, p.packet) for p in iter_tlog_packets(path)]
    assert got == [(t0 + 1000 * i, p) for i, p in enumerate(pkts)]
    assert dict(read_tlog(path).stats.counts_by_type) == {
        "HEARTBEAT": 2, "COMMAND_ACK": 1, "ATTITUDE": 2}
    ref = pymavlink_messages(path)
    print("pymavlink on the same 5 records:", {k: len(v) for k, v in ref.items()})
    # the same records in a longer synthetic log: our reader gets every one
    recs = make_records(3000, seed=5, short_v1=True)
    write_tlog(tmp_path / "mixed.tlog", recs)
    got = [(p.timestamp_us, p.packet) for p in iter_tlog_packets(tmp_path / "mixed.tlog")]
    assert got == [(r.ts_us, r.packet) for r in recs]


def test_bad_input_is_named(tmp_path: Path) -> None:
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    d = read_tlog(empty)
    assert d.stats.n_records == 0 and dict(d.columns) == {}
    noise = tmp_path / "noise.tlog"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 20_000, np.uint8).tobytes())
    with pytest.raises(TlogFormatError, match="no MAVLink tlog record in 20000 bytes"):
        read_tlog(noise)
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        read_tlog(empty, ["ATTITUDE", "NOT_A_MESSAGE"])
    with pytest.raises(ValueError, match="chunk_bytes"):
        read_tlog(empty, chunk_bytes=0)
    with pytest.raises(ValueError, match="verify_crc"):
        read_tlog(empty, verify_crc="some")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dialect"):
        read_tlog(empty, dialect="no_such_dialect")
    with pytest.raises(FileNotFoundError):
        read_tlog(tmp_path / "missing.tlog")
    with pytest.raises(KeyError, match="HEARTBEAT"):
        d["HEARTBEAT"]


# ------------------------------------------------------------------ real flight log
ACM_MODES = {0: "STABILIZE", 3: "AUTO", 5: "LOITER", 6: "RTL"}


@pytest.fixture(scope="module")
def dronekit() -> Path:
    if not DRONEKIT.is_file():
        pytest.skip(f"shared flight log {DRONEKIT} not present (set DRONEKIT_TLOG)")
    return DRONEKIT


def test_dronekit_flight_equals_pymavlink(dronekit: Path) -> None:
    data = read_tlog(dronekit)
    ref = pymavlink_messages(dronekit)
    st = data.stats
    # pymavlink: 36 types + 1314 BAD_DATA "invalid MAVLink CRC in msgID 142"
    bad = ref.pop("BAD_DATA")
    assert len(bad) == 1314 and all("msgID 142" in m.reason for m in bad)
    assert {k: len(v) for k, v in ref.items()} == dict(st.counts_by_type)
    for name, msgs in ref.items():
        assert_equals_pymavlink(data[name], msgs)
    assert st.n_records == 76_791 and st.n_packets_ok == 75_477
    assert dict(st.crc_errors_by_msgid) == {142: 1314} and st.n_crc_errors == 1314
    # the last record is cut: 8 timestamp bytes + 11 of a 17-byte HEARTBEAT
    assert (st.n_truncated, st.n_truncated_bytes) == (1, 19)
    assert st.n_garbage_bytes == st.n_bad_timestamps == st.n_unknown_msgid == 0


def test_dronekit_msgid_142_is_a_foreign_definition_not_line_noise(dronekit: Path) -> None:
    """All 1314 "CRC errors" are the same 5-byte packet from the GCS (sysid 255, compid 0)
    and all check out with one crc_extra (113) -- a message 142 of an older or private
    dialect. The dialect's 142 is RESOURCE_REQUEST (243 bytes, crc_extra 72)."""
    bad = [p for p in iter_tlog_packets(dronekit) if p.status is PacketStatus.CRC_ERROR]
    assert len(bad) == 1314
    assert {(p.msgid, p.version, p.sysid, p.compid, p.payload) for p in bad} == {
        (142, 1, 255, 0, b"\xff\xff\xff\xff\x01")}
    extras = {e for e in range(256)
              if all(crc_with_extra(p.packet[1:-2], e) == p.crc for p in bad[:50])}
    assert extras == {113}
    lay = load_dialect().by_id[142]
    assert (lay.name, lay.size, lay.crc_extra) == ("RESOURCE_REQUEST", 243, 72)


def test_dronekit_flight_report(dronekit: Path) -> None:
    data = read_tlog(dronekit, ["HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"])
    st = data.stats
    assert st.duration_s == pytest.approx(1377.03, abs=0.01)
    hb = data["HEARTBEAT"]
    veh = (hb.sysid == 1) & (hb.fields["type"] == 2)  # quadrotor, autopilot 3 (ArduPilot)
    assert np.all(hb.fields["autopilot"][veh] == 3) and veh.sum() == 1047
    mode = hb.fields["custom_mode"][veh].astype(np.int64)
    t = hb.t_s[veh] - st.t_first_s
    first = np.concatenate([[0], np.flatnonzero(np.diff(mode)) + 1])
    seq = [ACM_MODES[int(mode[i])] for i in first]
    assert seq == ["STABILIZE", "LOITER", "AUTO", "LOITER", "STABILIZE", "LOITER",
                   "STABILIZE", "RTL", "STABILIZE"]
    armed = (hb.fields["base_mode"][veh] & 128) != 0
    n_arm = int(np.count_nonzero(np.diff(armed.astype(int)) == 1))
    assert n_arm == 7 and t[np.argmax(armed)] == pytest.approx(462.0, abs=0.1)
    att = data["ATTITUDE"]
    rate_hz = len(att) / st.duration_s
    median_hz = 1.0 / np.median(np.diff(att.t_s))
    assert rate_hz == pytest.approx(2.05, abs=0.01) and median_hz == pytest.approx(2.83, abs=0.05)
    alt_m = data["GLOBAL_POSITION_INT"].fields["relative_alt"].max() / 1000
    print(f"\ndronekit_flight.tlog: {st.duration_s:.1f} s, modes "
          + ", ".join(f"{ACM_MODES[int(mode[i])]}@{t[i]:.1f}s" for i in first)
          + f"; {n_arm} arm cycles; ATTITUDE {rate_hz:.2f} Hz mean, {median_hz:.2f} Hz median;"
          f" max rel. alt {alt_m:.2f} m; roll max {np.degrees(abs(att.fields['roll'])).max():.1f}"
          " deg")
