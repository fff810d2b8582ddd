"""Fuzzing proxies between a real ``sim-bridge serve`` and a real ``companion run``: the
emulator's MAVLink (UDP, PX4 flavour) and MJPEG camera pass through the test process,
which during a burst mutates what the daemon receives and records every setpoint the
daemon sends (for :mod:`tests.fuzz_engaged`).

- :class:`MavlinkProxy`: emulator ``udpout`` -> proxy -> daemon ``udpin`` and back. In a
  burst each genuine ATTITUDE may be replaced or followed by a fuzzed one: angles and
  rates (the daemon's gyro is ATTITUDE's rates) set to NaN / +-inf / huge, or to
  plausible wrong values; times jumped far ahead or back; packets held back and
  delivered out of order. Every delivered ATTITUDE is labelled ``genuine``, ``valid``
  (plausible content the daemon may use) or ``invalid`` (the product must drop it:
  non-finite, out of range, or a time jump beyond the clock map's tolerance); an invalid
  one carries a unique fingerprint in its other fields, so a law input taken from it
  is recognised in the tlog.
- :class:`MjpegProxy`: the camera's parts re-served to the daemon; in a burst a part
  may be replaced by a corrupt one (empty, truncated, bit-flipped, garbage, PNG, wrong
  size, wrong or missing headers) or keep its image with an absurd ``X-Timestamp-Us``.
"""

from __future__ import annotations

import copy
import math
import random
import select
import socket
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import cv2
import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.vision.mjpeg_client import MjpegPartParser
from tests import fuzz_frames as ff
from tests.fuzz_corpus import F32_MAX, Packer

BAD_VALUES = (math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30, 1e6, 100.0, 51.0)
ANGLES = ("roll", "pitch", "yaw")
RATES = ("rollspeed", "pitchspeed", "yawspeed")


def f32(x: float) -> float:
    return float(np.float32(x))


def key(m: Any) -> tuple[float, ...]:
    """An ATTITUDE's six values as the daemon gets them (float32)."""
    return tuple(f32(getattr(m, n)) for n in (*ANGLES, *RATES))


@dataclass
class Burst:
    """One fuzz burst, in autopilot time: ``what`` of ``attitude`` (angles and times),
    ``gyro`` (rates), ``frames``, or ``all``; ``p`` the share of ATTITUDEs / parts hit;
    ``plausible``: also plausible wrong values (in-range angles and rates, bit-flipped
    JPEGs that still decode), which the product cannot tell from genuine ones."""

    what: str
    t0_s: float
    t1_s: float
    p: float = 0.5
    plausible: bool = True

    def hits(self, kind: str) -> bool:
        return self.what == "all" or self.what == kind or (
            kind == "attitude_or_gyro" and self.what in ("attitude", "gyro"))


@dataclass
class Delivered:
    t_s: float  # time_boot_ms as sent
    values: tuple[float, ...]
    label: str  # genuine | valid | invalid
    why: str  # the mutation


@dataclass
class Setpoint:
    time_boot_ms: int
    rates: tuple[float, float, float]
    thrust: float
    type_mask: int
    genuine_t_s: float  # the newest genuine ATTITUDE time when it passed


@dataclass
class ProxyLog:
    delivered: list[Delivered] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    mutations: Counter[str] = field(default_factory=Counter)
    frames: Counter[str] = field(default_factory=Counter)
    genuine_t_s: float = -1.0
    p_W_m: tuple[float, float, float] | None = None  # the newest LOCAL_POSITION_NED


class MavlinkProxy:
    """``emulator_url`` (give it to ``sim-bridge serve --url``) <-> ``daemon_url``."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(f"live:{seed}")
        self.e = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.e.bind(("127.0.0.1", 0))
        self.d = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.d.bind(("127.0.0.1", 0))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.daemon_port = s.getsockname()[1]
        self.emulator_url = f"udpout:127.0.0.1:{self.e.getsockname()[1]}"
        self.daemon_url = f"udpin:127.0.0.1:{self.daemon_port}"
        self.log = ProxyLog()
        self.bursts: list[Burst] = []
        self._em_addr: tuple[str, int] | None = None
        self._rx_e = mavlink2.MAVLink(None)
        self._rx_d = mavlink2.MAVLink(None)
        self._pk = Packer(1, 1)
        self._held: list[tuple[int, bytes, Delivered]] = []  # (release after n, packet)
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def burst_at(self, t_s: float) -> Burst | None:
        return next((b for b in self.bursts if b.t0_s <= t_s < b.t1_s), None)

    def close(self) -> None:
        self._stop.set()
        self._th.join(2.0)
        self.e.close()
        self.d.close()

    # --- forwarding -----------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready = select.select([self.e, self.d], [], [], 0.05)[0]
                if self.e in ready:
                    data, self._em_addr = self.e.recvfrom(65536)
                    self._from_emulator(data)
                if self.d in ready:
                    data = self.d.recv(65536)
                    self._from_daemon(data)
            except OSError:
                if self._stop.is_set():
                    return

    def _to_daemon(self, buf: bytes) -> None:
        if buf:
            self.d.sendto(buf, ("127.0.0.1", self.daemon_port))

    def _from_daemon(self, data: bytes) -> None:
        if self._em_addr is not None:
            self.e.sendto(data, self._em_addr)
        for m in self._parse(self._rx_d, data):
            if m.get_type() == "SET_ATTITUDE_TARGET":
                self.log.setpoints.append(Setpoint(
                    m.time_boot_ms, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
                    m.thrust, m.type_mask, self.log.genuine_t_s))

    @staticmethod
    def _parse(mav: Any, data: bytes) -> list[Any]:
        try:
            return [m for m in (mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        except Exception:  # the proxy forwards raw bytes whatever pymavlink thinks
            return []

    def _from_emulator(self, data: bytes) -> None:
        msgs = self._parse(self._rx_e, data)
        for m in msgs:
            if m.get_type() == "LOCAL_POSITION_NED":  # the emulator's: its true position
                self.log.p_W_m = (m.x, m.y, m.z)
        att = [m for m in msgs if m.get_type() == "ATTITUDE"]
        if not att:
            self._to_daemon(data)
            return
        for m in msgs:
            if m.get_type() != "ATTITUDE":
                self._to_daemon(bytes(m.get_msgbuf()))
                continue
            t = m.time_boot_ms * 1e-3
            self.log.genuine_t_s = max(self.log.genuine_t_s, t)
            b = self.burst_at(t)
            self._release()
            if b is None or not b.hits("attitude_or_gyro") or self.rng.random() >= b.p:
                self._deliver(bytes(m.get_msgbuf()), Delivered(t, key(m), "genuine", ""))
                continue
            self._fuzz(m, b)

    def _deliver(self, buf: bytes, d: Delivered) -> None:
        self._to_daemon(buf)
        self.log.delivered.append(d)

    def _release(self) -> None:
        keep = []
        for n, buf, d in self._held:
            if n <= 0:
                self._deliver(buf, d)
            else:
                keep.append((n - 1, buf, d))
        self._held = keep

    def _pack(self, m: Any) -> bytes:
        return self._pk.pack(m)

    # --- mutations ------------------------------------------------------------------
    def _fuzz(self, m: Any, b: Burst) -> None:
        """Replace (1/3) or follow (2/3) the genuine ``m`` by a fuzzed ATTITUDE."""
        rng = self.rng
        replace = rng.random() < 1 / 3
        if not replace:
            self._deliver(bytes(m.get_msgbuf()), Delivered(m.time_boot_ms * 1e-3, key(m),
                                                           "genuine", ""))
        if b.what == "gyro":
            kinds = ("gyro_bad", "gyro_valid")
        elif b.what == "attitude":
            kinds = ("angle_bad", "angle_valid", "time_ahead", "time_back", "reorder")
        else:
            kinds = ("gyro_bad", "gyro_valid", "angle_bad", "angle_valid", "time_ahead",
                     "time_back", "reorder")
        if not b.plausible:
            kinds = tuple(k for k in kinds if not k.endswith("_valid"))
        kind = rng.choice(kinds)
        x = copy.copy(m)
        label = "invalid"
        if kind == "reorder":  # the genuine packet itself, 1-5 ATTITUDEs late
            if replace:
                self._held.append((rng.randint(1, 5), bytes(m.get_msgbuf()),
                                   Delivered(m.time_boot_ms * 1e-3, key(m), "genuine",
                                             "reordered")))
                self.log.mutations["reorder"] += 1
            return
        if kind in ("gyro_bad", "angle_bad"):
            names = RATES if kind == "gyro_bad" else ANGLES
            for n in rng.sample(names, rng.randint(1, len(names))):
                v = rng.choice(BAD_VALUES)
                if n in ANGLES and abs(v) < 4.0:
                    v = 4.0  # beyond pi: out of range for every angle
                setattr(x, n, rng.choice((1, -1)) * v)
            self._fingerprint(x, [n for n in (*ANGLES, *RATES) if
                                  math.isfinite(getattr(x, n)) and abs(getattr(x, n)) < 3])
        elif kind == "gyro_valid":  # plausible, wrong: a bias or a spike within 50 rad/s
            n = rng.choice(RATES)
            setattr(x, n, getattr(x, n) + rng.choice((0.3, -0.3, 2.0, -8.0, 30.0, -49.0)))
            label = "valid"
        elif kind == "angle_valid":  # plausible, wrong: a tilt or yaw error within range
            n = rng.choice(ANGLES)
            lim = math.pi / 2 if n == "pitch" else math.pi
            setattr(x, n, max(-lim, min(lim, getattr(x, n) + rng.choice((0.05, -0.2, 0.6)))))
            label = "valid"
        elif kind == "time_ahead":  # beyond the clock map's 0.15 s tolerance
            dt_ms = rng.choice((500, 3_000, 600_000, 86_400_000, 2**31))
            x.time_boot_ms = min(m.time_boot_ms + dt_ms + rng.randrange(1000), 2**32 - 1)
            self._fingerprint(x, [*ANGLES, *RATES])
        elif kind == "time_back":  # more than 1 s behind the newest sample
            x.time_boot_ms = max(0, m.time_boot_ms - rng.choice((1_500, 4_000, 10**9)))
            if rng.random() < 0.2:
                x.time_boot_ms = 0
            self._fingerprint(x, [*ANGLES, *RATES])
        self.log.mutations[kind] += 1
        self._deliver(self._pack(x), Delivered(x.time_boot_ms * 1e-3, key(x), label, kind))

    def _fingerprint(self, x: Any, names: list[str]) -> None:
        """Unique plausible offsets in ``names``: if the daemon took this packet, the law
        input it logs has these values."""
        for n in names:
            setattr(x, n, getattr(x, n) + self.rng.uniform(0.01, 0.05))


# --- MJPEG ------------------------------------------------------------------------------

#: bad parts (tests.fuzz_frames.bad_part kinds, on the camera's own image and headers)
FRAME_KINDS = ("empty", "truncated", "flipped", "garbage", "small", "png", "not_jpeg_type",
               "bad_seq", "bad_ts", "neg_ts", "huge_ts", "no_length", "short_length",
               "no_headers", "huge_header")
#: absurd capture times (autopilot us) for an intact image: the daemon must not use it
ABSURD_TS = ("hour_ahead", "hour_back", "zero", "int64_max", "u64_beyond")


def absurd_ts(kind: str, ts_us: int) -> str:
    return {"hour_ahead": str(ts_us + 3_600_000_000), "hour_back": str(ts_us - 3_600_000_000),
            "zero": "0", "int64_max": str(2**63 - 1), "u64_beyond": str(2**64 + 5)}[kind]


class MjpegProxy(ff.LoopbackServer):
    """Serves ``url`` (give it to ``companion run --camera``): the emulator's stream at
    ``upstream`` (set it once the emulator is up), parts fuzzed in the bursts of ``mav``
    (autopilot time from the parts' own ``X-Timestamp-Us``)."""

    JOIN_S = 3.0

    def __init__(self, mav: MavlinkProxy, seed: int) -> None:
        self.upstream, self.mav = "", mav
        self.rng = random.Random(f"live-frames:{seed}")
        super().__init__()

    def _handle(self, c: socket.socket) -> None:
        threading.Thread(target=self._client, args=(c,), daemon=True).start()

    def _client(self, c: socket.socket) -> None:
        for _ in range(200):
            if self.upstream or self._stop.wait(0.05):
                break
        u = urlsplit(self.upstream)
        with c, socket.create_connection((u.hostname, u.port), timeout=5.0) as up:
            try:
                c.recv(4096)
                up.sendall(f"GET {u.path} HTTP/1.0\r\nHost: {u.netloc}\r\n\r\n".encode())
                head = b""
                while b"\r\n\r\n" not in head:
                    head += up.recv(4096)
                boundary = head.split(b"boundary=")[1].split(b"\r\n")[0].decode().strip()
                parser = MjpegPartParser(boundary)
                parser.feed(head.partition(b"\r\n\r\n")[2])
                c.sendall(ff.http_head())
                while not self._stop.is_set():
                    data = up.recv(65536)
                    if not data:
                        return
                    for p in parser.feed(data):
                        c.sendall(self._part(p.headers, p.body))
            except OSError:
                return

    def _part(self, h: dict[str, str], body: bytes) -> bytes:
        seq = int(h.get("x-frame-seq", "0"))
        ts = int(h.get("x-timestamp-us", "0"))
        ok = {"X-Frame-Seq": str(seq), "X-Timestamp-Us": str(ts)}
        b = self.mav.burst_at(ts * 1e-6)
        log = self.mav.log.frames
        if b is None or not b.hits("frames") or self.rng.random() >= b.p:
            log["genuine"] += 1
            return ff.part(body, ok)
        if self.rng.random() < 0.3:
            k = self.rng.choice(ABSURD_TS)
            log[f"ts_{k}"] += 1
            return ff.part(body, {**ok, "X-Timestamp-Us": absurd_ts(k, ts)})
        k = self.rng.choice(FRAME_KINDS if b.plausible else
                            tuple(x for x in FRAME_KINDS if x != "flipped"))
        log[k] += 1
        if k == "small":
            img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_GRAYSCALE)
            return ff.part(bytes(cv2.imencode(".jpg", cv2.resize(img, (320, 240)))[1]), ok)
        if k == "png":  # the same image, losslessly: an intact frame
            img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_GRAYSCALE)
            return ff.part(bytes(cv2.imencode(".png", img)[1]), ok)
        return ff.bad_part(k, self.rng, seq, jpeg=body, headers=ok)[0]

