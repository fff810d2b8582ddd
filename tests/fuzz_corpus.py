"""MAVLink fuzz corpus and mutators (pure: seeded ``random.Random`` in, bytes out).

- **Templates**: the messages the daemon and the emulator really exchange, made by the
  product's own emitters: the emulator personalities' HEARTBEAT, the telemetry builders
  (ATTITUDE, ATTITUDE_TARGET, ...), TIMESYNC answers, PARAM_VALUE, COMMAND_ACK and
  STATUSTEXT (autopilot -> daemon); the daemon's :class:`MavlinkLink` sends
  (SET_ATTITUDE_TARGET, COMMAND_LONG DO_SET_MODE / SET_MESSAGE_INTERVAL,
  REQUEST_DATA_STREAM, PARAM_SET, PARAM_REQUEST_READ, TIMESYNC, HEARTBEAT, COMMAND_ACK)
  captured on the wire (daemon -> autopilot); plus what a GCS or the autopilot adds
  (COMMAND_LONG engage, RC_CHANNELS, SET_MODE, arming, COMMAND_INT, PARAM_REQUEST_LIST).
- **Packing**: MAVLink 1 or 2, signed or unsigned (:class:`Packer`), re-timed per case.
- **Mutations** of a byte stream (:func:`mutate`): bit flips, random bytes, truncation,
  splicing, length-field lies, flag lies, magic swaps, header edits, garbage, deletion,
  duplication (replay), signature stripping / forging; and *valid* packets with nasty
  field values (:func:`nasty_copy`: NaN, +-inf, extremes) or re-checksummed random
  payloads (:func:`refinish`), which must pass the parser and be stopped by the product.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import math
import os
import random
import struct
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from companion.link.autopilot import AutopilotProfile, Flavour
from companion.link.mavlink_io import MavlinkLink, Peer
from companion.link.signing import signing_timestamp_now
from companion.logs.mavcrc import crc_with_extra
from sim_bridge.personality import messages as emsg
from sim_bridge.personality.ardupilot import ArduCopterPersonality
from sim_bridge.personality.common import ControlDemand, VehicleView, ack, statustext
from sim_bridge.personality.px4 import Px4Personality

ENGAGE_COMMAND = 31010  # the daemon's default engage_command (MAV_CMD_USER_1)
DAEMON_COMPID = 191
STX_V1, STX_V2 = 0xFE, 0xFD
SIGNED = 0x01
RADIO_STATUS = 109  # may come unsigned (SiK radios cannot sign)

F32_MAX = 3.4028234e38
NASTY_FLOATS = (math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30, -1e30, 1e-45, -0.0,
                0.0, 1.0, -1.0, 0.5, 0.99, 1.01, 2.0 * math.pi, 4.0, 100.0, -100.0, 1e6)
INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
              "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
              "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
              "int64_t": (-2**63, 2**63 - 1)}


def view_at(t_s: float) -> VehicleView:
    R = np.array([[0.996, -0.087, 0.0], [0.087, 0.996, 0.0], [0.0, 0.0, 1.0]])
    return VehicleView(t_s, np.array([-4.5, -2.0, -4.0]), np.array([0.1, 0.0, -0.05]), R,
                       np.array([0.01, -0.02, 0.03]), np.array([0.0, 0.0, -9.81]), True, False,
                       0.365)


# --- templates -------------------------------------------------------------------------

def autopilot_templates(flavour: str) -> list[Any]:
    """What the autopilot sends the daemon (times are re-stamped per case)."""
    v = view_at(10.0)
    ap = Px4Personality(view0=v) if flavour == "px4" else ArduCopterPersonality(view0=v)
    hover = "MPC_THR_HOVER" if flavour == "px4" else "MOT_THST_HOVER"
    out = [ap.heartbeat(v), emsg.msg_attitude(v), emsg.msg_attitude(v), emsg.msg_attitude(v),
           emsg.msg_attitude_target(v, ControlDemand("level"), np.zeros(3)),
           emsg.timesync_reply(M.MAVLink_timesync_message(0, 1), v),
           ap.params.value_msg(hover), emsg.msg_highres_imu(v), emsg.msg_sys_status(v),
           statustext(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not "
                      "available"),
           M.MAVLink_command_long_message(0, DAEMON_COMPID, ENGAGE_COMMAND, 0, *[0.0] * 7),
           M.MAVLink_rc_channels_message(10_000, 8, *([1500] * 7 + [1900] + [0] * 10), 200),
           M.MAVLink_camera_trigger_message(v.time_usec, 3),
           M.MAVLink_radio_status_message(200, 190, 100, 40, 40, 0, 0)]
    out.append(ack(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                  *[0.0] * 7), M.MAV_RESULT_ACCEPTED))
    if flavour != "px4":
        out.append(ap.params.value_msg("GUID_OPTIONS"))
    return out


class _Capture:
    """Stands in for the daemon's AsyncTlog: keeps what MavlinkLink sends."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, packet: bytes, _timestamp_us: int) -> None:
        self.packets.append(bytes(packet))


def daemon_templates(flavour: str) -> list[Any]:
    """What the daemon sends the autopilot, captured from a real :class:`MavlinkLink`."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a sink nobody reads; the link only writes to it
    port = s.getsockname()[1]
    cap = _Capture()
    fl = Flavour(flavour)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", tlog=cap)  # type: ignore[arg-type]
    try:
        link.peer = Peer(1, 1, fl)
        link.conn.mav.srcSystem = 1
        prof = AutopilotProfile(fl)
        link.heartbeat()
        link.set_attitude_target(12_345, np.array([0.1, -0.2, 0.05]), 0.37)
        link.set_attitude_target(12_365, np.zeros(3), 0.365)
        link.set_mode(prof.control_request())
        link.set_mode(prof.safe_request())
        link.request_streams(prof, prof.streams(100.0))
        link.param_request(prof.hover_param)
        link.param_set("GUID_OPTIONS", 8.0, 6)
        link.timesync(123_456_789)
        link.command_ack(ENGAGE_COMMAND, 0, 1, 1)
    finally:
        link.close()
        s.close()
    rx = M.MAVLink(None)
    msgs = [m for p in cap.packets for m in (rx.parse_buffer(p) or [])]
    msgs += [M.MAVLink_set_mode_message(1, 1, 20),
             M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0,
                                            *[0.0] * 6),
             M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1.0, 6.0,
                                           0.0, 0.0, 0, 0, 0.0),
             M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148.0,
                                            *[0.0] * 6),
             M.MAVLink_param_request_list_message(1, 1),
             M.MAVLink_statustext_message(6, b"companion: t=1.00 READY -> PRESTREAM")]
    assert all(m.get_type() != "BAD_DATA" for m in msgs)
    return msgs


def retime(msg: Any, t_s: float, local_ns: int) -> Any:
    """A copy of ``msg`` stamped at autopilot time ``t_s`` (TIMESYNC answers echo
    ``local_ns``, as the daemon's request carried)."""
    m = copy.copy(msg)
    if "time_boot_ms" in m.fieldnames:
        m.time_boot_ms = int(t_s * 1000) & 0xFFFFFFFF
    if "time_usec" in m.fieldnames:
        m.time_usec = int(t_s * 1e6)
    if m.get_type() == "TIMESYNC" and m.tc1 != 0:
        m.tc1, m.ts1 = int(t_s * 1e9), local_ns
    return m


# --- packing -----------------------------------------------------------------------------

class Packer:
    """Packs messages as one sender: MAVLink 2 (signed with ``key``) or MAVLink 1."""

    def __init__(self, sysid: int, compid: int, key: bytes | None = None, link_id: int = 2,
                 timestamp: int | None = None) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.key = key
        if key is not None:
            s = self.mav.signing
            s.secret_key, s.link_id, s.sign_outgoing = key, link_id, True
            s.timestamp = timestamp if timestamp is not None else signing_timestamp_now()

    def pack(self, msg: Any, v1: bool = False) -> bytes:
        if self.key is not None:  # as the daemon and the emulator do: never behind the wall
            s = self.mav.signing
            s.timestamp = max(s.timestamp, signing_timestamp_now())
        try:
            buf = bytes(msg.pack(self.mav, force_mavlink1=v1))
        except (struct.error, OverflowError, TypeError, ValueError):
            buf = b""  # a nasty value that the wire format cannot carry
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf


def crc_extra_of(msgid: int) -> int | None:
    cls = M.mavlink_map.get(msgid)
    return None if cls is None else int(cls.crc_extra)


def split_packet(buf: bytes) -> tuple[int, int, bool] | None:
    """(header length, total length, signed) of a packet starting at buf[0], if any."""
    if not buf or buf[0] not in (STX_V1, STX_V2) or len(buf) < 3:
        return None
    if buf[0] == STX_V1:
        return 6, 6 + buf[1] + 2, False
    signed = bool(buf[2] & SIGNED)
    return 10, 10 + buf[1] + 2 + (13 if signed else 0), signed


def msgid_of(buf: bytes) -> int:
    return buf[5] if buf[0] == STX_V1 else buf[7] | buf[8] << 8 | buf[9] << 16


def refinish(buf: bytes, key: bytes | None) -> bytes:
    """Recompute the CRC (and the signature, with ``key``, stamped now) of a packet whose
    header or payload was edited: the result is a *valid* packet with whatever content."""
    sp = split_packet(buf)
    if sp is None or len(buf) < sp[1]:
        return buf
    _hl, n, signed = sp
    extra = crc_extra_of(msgid_of(buf))
    if extra is None:
        return buf
    end = n - (13 if signed else 0)
    out = bytearray(buf[:n])
    out[end - 2:end] = struct.pack("<H", crc_with_extra(bytes(out[1:end - 2]), extra))
    if signed and key is not None:  # a key holder stamps the current time
        ts = signing_timestamp_now()
        out[-12:-6] = struct.pack("<IH", ts & 0xFFFFFFFF, ts >> 32)
        out[-6:] = hashlib.sha256(key + bytes(out[:-6])).digest()[:6]
    return bytes(out) + buf[n:]


def packet_valid(buf: bytes, key: bytes | None) -> bool:
    """The independent oracle: ``buf`` is exactly one packet with a correct CRC (and,
    with ``key``, a correct signature) of a message id the dialect knows."""
    sp = split_packet(buf)
    if sp is None or len(buf) != sp[1]:
        return False
    _hl, n, signed = sp
    if buf[0] == STX_V2 and buf[2] & ~SIGNED:
        return False
    extra = crc_extra_of(msgid_of(buf))
    if extra is None:
        return False
    end = n - (13 if signed else 0)
    if struct.unpack("<H", buf[end - 2:end])[0] != crc_with_extra(buf[1:end - 2], extra):
        return False
    if key is not None and not (msgid_of(buf) == RADIO_STATUS and not signed):
        return signed and hashlib.sha256(key + buf[:-6]).digest()[:6] == buf[-6:]
    return True


# --- nasty values ------------------------------------------------------------------------

def _nasty_scalar(rng: random.Random, ftype: str, name: str) -> Any:
    if ftype in ("float", "double"):
        return rng.choice(NASTY_FLOATS) if rng.random() < 0.8 else rng.uniform(-1e4, 1e4)
    if ftype == "char":
        n = rng.randint(0, 60)
        return bytes(rng.randrange(256) for _ in range(n))
    lo, hi = INT_RANGES[ftype]
    pick = rng.random()
    if pick < 0.3:
        return rng.choice((lo, hi, 0, 1))
    if name == "time_boot_ms" and pick < 0.6:
        return rng.randrange(hi + 1)
    return rng.randint(lo, hi)


def nasty_copy(msg: Any, rng: random.Random, p_field: float = 0.4) -> Any:
    """A copy of ``msg`` with random fields set to NaN / +-inf / extremes (still packable:
    floats within float32, integers within their type)."""
    m = copy.copy(msg)
    alens = dict(zip(m.ordered_fieldnames, m.array_lengths, strict=True))
    for name, ftype in zip(m.fieldnames, m.fieldtypes, strict=True):
        alen = alens[name]
        if rng.random() >= p_field:
            continue
        if alen and ftype != "char":
            vals = list(getattr(m, name))
            for i in range(len(vals)):
                if rng.random() < 0.5:
                    vals[i] = _nasty_scalar(rng, ftype, name)
            setattr(m, name, vals)
        else:
            setattr(m, name, _nasty_scalar(rng, ftype, name))
    return m


# --- byte mutations ----------------------------------------------------------------------

@dataclass
class Case:
    """One fuzz input: the datagrams, and what was done to them."""

    datagrams: list[bytes]
    mutations: list[str]


def _packet_spans(stream: bytes) -> list[tuple[int, int]]:
    spans, i = [], 0
    while i < len(stream):
        sp = split_packet(stream[i:])
        if sp is None:
            break
        spans.append((i, min(i + sp[1], len(stream))))
        i += sp[1]
    return spans


def mutate(stream: bytes, rng: random.Random, key: bytes | None, other: bytes) -> tuple[bytes, str]:
    """One random mutation of a stream of packets; ``other`` is material to splice in."""
    spans = _packet_spans(stream) or [(0, len(stream))]
    a, b = rng.choice(spans)
    s = bytearray(stream)
    kind = rng.choice(("flip", "flip", "bytes", "truncate", "splice", "length", "flags",
                       "magic", "header", "garbage", "delete", "duplicate", "refinish",
                       "unsign", "wrongkey", "sigjunk"))
    if kind == "flip" and s:
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(a, max(a + 1, b)) if rng.random() < 0.8 else rng.randrange(len(s))
            if i < len(s):
                s[i] ^= 1 << rng.randrange(8)
    elif kind == "bytes" and s:
        for _ in range(rng.randint(1, 8)):
            s[rng.randrange(len(s))] = rng.randrange(256)
    elif kind == "truncate":
        s = s[:rng.randrange(len(s) + 1)] if rng.random() < 0.5 else s[:rng.randint(a, b)] + s[b:]
    elif kind == "splice":
        cut = rng.randint(a, b)
        j = rng.randrange(len(other) + 1)
        s = s[:cut] + bytearray(other[j:j + rng.randint(0, 300)]) + s[cut:] \
            if rng.random() < 0.5 else s[:cut] + bytearray(other[j:])
    elif kind == "length" and b - a > 1:
        s[a + 1] = rng.choice((0, 1, 255, (s[a + 1] + 1) % 256, (s[a + 1] - 1) % 256,
                               rng.randrange(256)))
    elif kind == "flags" and b - a > 2 and s[a] == STX_V2:
        s[a + 2] = rng.choice((SIGNED, 0, 2, 0x80, 0xFF, s[a + 2] ^ SIGNED))
    elif kind == "magic" and b > a:
        s[a] = rng.choice((STX_V1, STX_V2, 0x55, 0x00))
    elif kind == "header" and b - a > 9:
        s[a + rng.randrange(3, 10)] = rng.randrange(256)
        if rng.random() < 0.5:  # keep it valid: a packet from / to someone else
            s = bytearray(stream[:a] + refinish(bytes(s[a:b]), key) + stream[b:])
    elif kind == "garbage":
        g = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        if rng.random() < 0.3:
            g = bytes([STX_V2, rng.randrange(256)]) + g  # a fake start of a packet
        i = rng.choice((a, b, rng.randrange(len(s) + 1)))
        s = s[:i] + bytearray(g) + s[i:]
    elif kind == "delete" and s:
        i = rng.randrange(len(s))
        del s[i:i + rng.randint(1, 20)]
    elif kind == "duplicate":
        s = s[:b] + s[a:b] + s[b:]
    elif kind == "refinish" and b - a > 12:  # random payload, valid CRC (and signature)
        hl = 6 if s[a] == STX_V1 else 10
        end = b - (13 if s[a] == STX_V2 and s[a + 2] & SIGNED else 0) - 2  # not the trailer:
        for _ in range(rng.randint(1, 6)):  # a re-signed future timestamp would be genuine
            i = rng.randrange(a + hl, max(a + hl + 1, end))
            if i < end:
                s[i] = rng.randrange(256)
        s = bytearray(stream[:a] + refinish(bytes(s[a:b]), key) + stream[b:])
    elif kind == "unsign" and b - a > 23 and s[a] == STX_V2 and s[a + 2] & SIGNED:
        s[a + 2] &= ~SIGNED  # signature dropped, CRC recomputed: a valid unsigned packet
        s = bytearray(stream[:a] + refinish(bytes(s[a:b - 13]), None) + stream[b:])
    elif kind == "wrongkey" and s and s[a] == STX_V2:
        s = bytearray(stream[:a] + refinish(bytes(s[a:b]), os.urandom(32)) + stream[b:])
    elif kind == "sigjunk" and b - a > 13 and s[a] == STX_V2 and s[a + 2] & SIGNED:
        s[b - 13:b] = bytes(rng.randrange(256) for _ in range(13))
    else:
        kind = "none"
    return bytes(s), kind


def garbage(rng: random.Random) -> bytes:
    n = rng.choice((0, 1, 2, 3, 10, 40, rng.randrange(600)))
    g = bytearray(rng.randrange(256) for _ in range(n))
    for _ in range(rng.randint(0, 4)):  # sprinkle start bytes so the parser gets busy
        if g:
            g[rng.randrange(len(g))] = rng.choice((STX_V1, STX_V2))
    return bytes(g)


def chop(stream: bytes, rng: random.Random) -> list[bytes]:
    """Split a stream into 1-3 datagrams at random points."""
    cuts = sorted(rng.randrange(len(stream) + 1) for _ in range(rng.randint(0, 2)))
    pts = [0, *cuts, len(stream)]
    return [stream[x:y] for x, y in itertools.pairwise(pts) if y > x] or [b""]


def mutated_case(stream: bytes, rng: random.Random, key: bytes | None, other: bytes) -> Case:
    """The case of both fuzz targets: 0 (12 %) or 1-3 mutations of ``stream``, cut into
    datagrams, sometimes (10 %) with a datagram of pure garbage among them."""
    muts = []
    for _ in range(0 if rng.random() < 0.12 else rng.randint(1, 3)):
        stream, kind = mutate(stream, rng, key, other)
        muts.append(kind)
    grams = chop(stream, rng)
    if rng.random() < 0.1:
        grams.insert(rng.randrange(len(grams) + 1), garbage(rng))
        muts.append("garbage-datagram")
    return Case(grams, muts)
