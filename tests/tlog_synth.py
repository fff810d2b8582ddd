"""Synthetic tlogs made with pymavlink's own encoder (test support for test_tlog_*.py).

Every packet is produced by ``MAVLink_*_message(...).pack(mav)`` of
``pymavlink.dialects.v20.ardupilotmega``: MAVLink 2 (zero-truncated payloads), MAVLink 1
(full payload, as pymavlink's ``force_mavlink1`` does, and base-fields-only "strict" v1 as
ArduPilot sends on MAVLink 1 links), signed MAVLink 2, several systems/components, and a
few packets of a message id the dialect does not know.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.generator import mavcrc, mavparse

TYPES = (
    "HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "SET_ATTITUDE_TARGET",
    "ATTITUDE_TARGET", "STATUSTEXT", "PARAM_VALUE", "COMMAND_LONG", "COMMAND_ACK",
    "NAMED_VALUE_FLOAT", "DEBUG_VECT", "SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED", "RC_CHANNELS", "SERVO_OUTPUT_RAW", "TIMESYNC", "BATTERY_STATUS",
    "ODOMETRY", "DISTANCE_SENSOR", "AHRS2", "EKF_STATUS_REPORT", "SYSTEM_TIME",
)
UNKNOWN_MSGID = 60_123  # not in ardupilotmega
_INT_RANGES = {
    "uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}
_SPECIAL_F32 = [0.0, -0.0, float("inf"), float("-inf"), float("nan"), 1e-45, 3.4e38, -1.5]


@dataclass(frozen=True)
class SynthRecord:
    ts_us: int
    packet: bytes
    name: str | None  # None for the unknown-id packets


def _min_lengths() -> dict[str, int]:
    """MAVLink 1 (base fields) payload length per message, from the dialect's XML files."""
    here = os.path.dirname(apm.__file__)
    out: dict[str, int] = {}
    todo, seen = ["ardupilotmega.xml"], set()
    with contextlib.redirect_stdout(io.StringIO()):
        while todo:
            xml = todo.pop()
            if xml in seen:
                continue
            seen.add(xml)
            x = mavparse.MAVXML(os.path.join(here, xml), mavparse.PROTOCOL_2_0)
            out.update({m.name: m.wire_min_length for m in x.message})
            todo.extend(os.path.basename(inc) for inc in x.include)
    return out


_MIN_LEN = _min_lengths()


def _value(rng: np.random.Generator, mav_type: str, alen: int, zero: bool) -> object:
    def one() -> object:
        if zero:
            return 0.0 if mav_type in ("float", "double") else 0
        if mav_type in ("float", "double"):
            if rng.random() < 0.05:
                return _SPECIAL_F32[int(rng.integers(len(_SPECIAL_F32)))]
            return float(np.float32(rng.normal(0.0, 10.0 ** rng.integers(-3, 6))))
        lo, hi = _INT_RANGES[mav_type]
        return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if hi < 2**63 else np.uint64))

    if mav_type == "char":
        if zero:
            return b""
        k = int(rng.integers(0, alen + 1))
        return bytes(rng.integers(32, 127, k, dtype=np.uint8))
    if alen:
        return [one() for _ in range(alen)]
    return one()


def random_message(name: str, rng: np.random.Generator) -> apm.MAVLink_message:
    """A message of type ``name`` with random field values (trailing fields sometimes 0)."""
    cls = apm.mavlink_map[apm.__dict__[f"MAVLINK_MSG_ID_{name}"]]
    alen_by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    n_zero_tail = int(rng.integers(0, 4)) if rng.random() < 0.4 else 0
    wire_pos = {f: i for i, f in enumerate(cls.ordered_fieldnames)}
    args = []
    for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        zero = wire_pos[f] >= len(cls.ordered_fieldnames) - n_zero_tail
        args.append(_value(rng, t, alen_by_name[f], zero))
    return cls(*args)


def _strict_v1(pkt: bytes, name: str, crc_extra: int) -> bytes:
    """Cut a full-payload MAVLink 1 packet to the base fields and re-checksum it."""
    base = _MIN_LEN[name]
    head = bytearray(pkt[:6 + base])
    head[1] = base
    crc = mavcrc.x25crc(bytes(head[1:]) + bytes([crc_extra])).crc
    return bytes(head) + struct.pack("<H", crc)


def _unknown_packet(rng: np.random.Generator, seq: int) -> bytes:
    payload = bytes(rng.integers(1, 256, int(rng.integers(1, 40)), dtype=np.uint8))
    mid = UNKNOWN_MSGID
    hdr = bytes([0xFD, len(payload), 0, 0, seq, 7, 9, mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16])
    crc = mavcrc.x25crc(hdr[1:] + payload + bytes([123])).crc
    return hdr + payload + struct.pack("<H", crc)


def make_records(n: int, seed: int = 0, t0_us: int = 1_700_000_000_000_000,
                 types: tuple[str, ...] = TYPES, short_v1: bool = False) -> list[SynthRecord]:
    """``n`` records with strictly increasing timestamps (1..20 ms apart).

    ``short_v1``: also emit strict MAVLink 1 packets shorter than 12 bytes (COMMAND_ACK
    with its 3-byte base payload). pymavlink's tlog reader mis-frames those when they
    follow a MAVLink 2 packet (see test_tlog_reader), so they are off by default.
    """
    rng = np.random.default_rng(seed)
    links = []
    for sysid, compid, signed in ((1, 1, False), (255, 190, False), (1, 154, True), (2, 1, False)):
        mav = apm.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signed:
            mav.signing.secret_key = bytes(range(32))
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 3
            mav.signing.timestamp = 1_000_000
        links.append(mav)
    out: list[SynthRecord] = []
    t = t0_us
    for k in range(n):
        t += int(rng.integers(1_000, 20_000))
        if rng.random() < 0.01:
            out.append(SynthRecord(t, _unknown_packet(rng, k & 0xFF), None))
            continue
        name = types[int(rng.integers(len(types)))]
        mav = links[int(rng.integers(len(links)))]
        msg = random_message(name, rng)
        v1_ok = msg.id < 256 and not mav.signing.sign_outgoing
        mode = rng.random()
        if v1_ok and mode < 0.15:
            pkt = msg.pack(mav, force_mavlink1=True)
        elif v1_ok and mode < 0.3 and _MIN_LEN[name] < msg.unpacker.size and (
                short_v1 or _MIN_LEN[name] + 8 >= 12):
            pkt = _strict_v1(msg.pack(mav, force_mavlink1=True), name, msg.crc_extra)
        else:
            pkt = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        out.append(SynthRecord(t, bytes(pkt), name))
    return out


def tlog_bytes(records: list[SynthRecord]) -> bytes:
    return b"".join(struct.pack(">Q", r.ts_us) + r.packet for r in records)


def write_tlog(path: str | os.PathLike[str], records: list[SynthRecord]) -> None:
    with open(path, "wb") as f:
        f.write(tlog_bytes(records))


@contextlib.contextmanager
def _pymavlink_v2() -> object:
    """pymavlink's mavutil on the MAVLink 2 ardupilotmega dialect, restored afterwards."""
    from pymavlink import mavutil

    saved_env, saved_mod = os.environ.get("MAVLINK20"), mavutil.mavlink
    saved_dialect = mavutil.current_dialect
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("ardupilotmega")
    try:
        yield mavutil
    finally:
        if saved_env is None:
            os.environ.pop("MAVLINK20", None)
        else:
            os.environ["MAVLINK20"] = saved_env
        mavutil.mavlink, mavutil.current_dialect = saved_mod, saved_dialect


def pymavlink_messages(path: str | os.PathLike[str]) -> dict[str, list]:
    """Every message pymavlink's own tlog reader returns (``recv_match()`` loop), by type."""
    out: dict[str, list] = {}
    with _pymavlink_v2() as mavutil:
        conn = mavutil.mavlink_connection(os.fspath(path))
        try:
            while True:
                m = conn.recv_match()
                if m is None:
                    break
                out.setdefault(m.get_type(), []).append(m)
        finally:
            conn.close()
    return out
