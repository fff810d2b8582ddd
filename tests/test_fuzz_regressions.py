"""Minimal reproducers of what the fuzz campaign found (docs/reliability.md, "Fuzzing");
each failed before its fix."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from companion.link.autopilot import ModeKind, ThrustMap
from companion.link.clock import JUMP_CONFIRM, ClockMap
from companion.vision.camera import CameraFrame, CameraReader, _Source, open_camera
from companion.vision.mjpeg_client import MjpegPartParser
from sim_bridge.personality.px4 import Px4Personality
from tests import fuzz_corpus as fc
from tests import fuzz_frames as ff
from tests.fuzz_daemon import DaemonTarget

_rx = M.MAVLink(None)
_rx.robust_parsing = True


def wire(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    """As the daemon gets it: packed by the autopilot, parsed by pymavlink."""
    out = _rx.parse_buffer(fc.Packer(sysid, compid).pack(msg))
    assert out and len(out) == 1
    return out[0]


def attitude(t_s: float, roll: float = 0.0, rate: float = 0.0) -> Any:
    return wire(M.MAVLink_attitude_message(round(t_s * 1000), roll, 0.0, 0.3, rate,
                                           0.0, 0.0))


@pytest.fixture()
def dt(tmp_path: Path) -> Any:
    t = DaemonTarget(tmp_path, "px4", hover="param")
    yield t
    t.close()


def stream(d: Any, t0: float, t1: float, local0: float = 1000.0, hz: float = 100.0) -> int:
    """ATTITUDE at ``hz`` over [t0, t1) of autopilot time, local time ``local0 + t - t0``,
    ticking as the loop does; returns the number of ticks."""
    n, k = 0, 0
    while (t := t0 + k / hz) < t1 - 1e-9:
        d._handle(attitude(t), local0 + (t - t0))
        if d.tick_due is not None:
            t_due, d.tick_due = d.tick_due, None
            d._tick(t_due, local0 + (t - t0))
            n += 1
        k += 1
    return n


# --- MAVLink: counting and unverified packets ------------------------------------------

@pytest.mark.parametrize("signed", [False, True])
def test_unknown_message_ids_bad_crc_and_garbage_are_dropped_and_counted(tmp_path: Path,
                                                                         signed: bool) -> None:
    """pymavlink hands over a packet of an id outside the dialect without checking its
    CRC, and even with signing on (MAVLink_unknown): recv returned it and nothing counted
    garbage or CRC errors."""
    t = DaemonTarget(tmp_path, "px4", signed=signed, use_socket=True)
    try:
        ap = fc.Packer(1, 1, t.key)
        good = ap.pack(M.MAVLink_attitude_message(5000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        broken = bytearray(ap.pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
        broken[12] ^= 0x10
        unknown = bytes([0xFD, 2, 0, 0, 9, 1, 1, 0x39, 0x30, 0, 7, 7, 0xAB, 0xCD])
        for g in (b"\x00\x01\x02", bytes(broken), unknown, good):
            t.tx.sendto(g, ("127.0.0.1", t.port))
        time.sleep(0.05)
        got = []
        while (m := t.link.recv(timeout_s=0.2)) is not None:
            got.append(m.get_type())
        assert got == ["ATTITUDE"]
        assert (t.link.bad_packets, t.link.unknown_messages) == (2, 1)
    finally:
        t.close()


def test_emulator_counts_unknown_message_ids_not_as_packets_in() -> None:
    p = Px4Personality()
    unknown = _rx.parse_buffer(bytes([0xFD, 2, 0, 0, 9, 1, 1, 0x39, 0x30, 0, 7, 7, 0, 0]))
    assert unknown and unknown[0].get_type().startswith("UNKNOWN_")
    assert p.handle(unknown[0], fc.view_at(1.0)) == []
    assert (p.counters.unknown_messages, p.counters.packets_in) == (1, 0)


# --- MAVLink: numbers --------------------------------------------------------------------

@pytest.mark.parametrize("fields", [dict(rate=-3163.5), dict(roll=1e30), dict(roll=4.0)])
def test_implausible_attitude_values_are_dropped_and_counted(dt: Any, fields: dict) -> None:
    """The fuzz's first finding: a valid ATTITUDE with rollspeed -3163 rad/s (finite)
    reached the attitude history and the law's gyro input."""
    d = dt.d
    d._handle(attitude(10.0), 1000.0)
    d._handle(attitude(10.01, **fields), 1000.01)
    assert d.bad_values == 1 and len(d.hist) == 1 and d.hist.newest_t_s == 10.0
    assert d.att_rpy[0] == 0.0 and np.all(d.omega == 0.0)


@pytest.mark.parametrize("value", [0.95, 1e30, 0.0, -0.4])
def test_hover_throttle_parameter_outside_the_usable_range_is_not_adopted(dt: Any,
                                                                          value: float) -> None:
    """MPC_THR_HOVER = 0.95 was taken as the hover throttle; at engage ThrustMap raised
    ValueError out of the tick: the daemon died with a traceback."""
    with pytest.raises(ValueError):
        ThrustMap(value, 49.0)
    d = dt.d
    d._handle(wire(M.MAVLink_param_value_message(b"MPC_THR_HOVER", value, 9, 10, 2)), 1.0)
    assert d.hover_throttle is None and d.bad_values == 1
    d._handle(wire(M.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.39, 9, 10, 2)), 1.1)
    assert d.hover_throttle == pytest.approx(0.39)


def _hover_ready(tmp_path: Path) -> Any:
    t = DaemonTarget(tmp_path, "px4", hover="measure")
    d = t.d
    d.mode, d.armed = ModeKind.SAFE, True
    d._handle(attitude(10.0), 1000.0)  # the clock
    return t


def _thrust(t_s: float, thr: float) -> Any:
    return wire(M.MAVLink_attitude_target_message(int(t_s * 1000), 0, [1, 0, 0, 0], 0, 0, 0,
                                                  thr))


def test_measured_hover_throttle_outside_the_usable_range_is_not_adopted(tmp_path: Path
                                                                          ) -> None:
    t = _hover_ready(tmp_path)
    try:
        d = t.d
        for k in range(60):
            d._handle(_thrust(10.0 + 0.05 * k, 0.93), 1000.0 + 0.05 * k)
        assert d.hover_throttle is None and d.bad_values >= 1
    finally:
        t.close()


def test_a_bogus_attitude_target_time_does_not_stall_the_hover_measurement(tmp_path: Path
                                                                            ) -> None:
    """A first sample stamped 10^6 s ahead became the estimate's start: later samples were
    'before' it, so the 2 s never elapsed and the hover throttle was never measured."""
    t = _hover_ready(tmp_path)
    try:
        d = t.d
        d._handle(_thrust(1e6, 0.37), 1000.0)
        for k in range(60):
            d._handle(_thrust(10.0 + 0.05 * k, 0.37), 1000.0 + 0.05 * k)
        assert d.hover_throttle == pytest.approx(0.37)
    finally:
        t.close()


def test_an_engage_command_for_another_system_does_not_engage(tmp_path: Path) -> None:
    """The target system was not checked: an engage addressed to vehicle 5's companion
    (relayed by a component of ours) engaged this one."""
    t = DaemonTarget(tmp_path, "px4", engage="command")
    try:
        d = t.d
        cmd = M.MAVLink_command_long_message(5, 191, fc.ENGAGE_COMMAND, 0, *[0.0] * 7)
        d._handle(wire(cmd, compid=190), 1.0)
        assert not d.engage_event and "COMMAND_ACK" not in t.sent
        cmd = M.MAVLink_command_long_message(1, 191, fc.ENGAGE_COMMAND, 0, *[0.0] * 7)
        d._handle(wire(cmd, compid=190), 1.1)
        assert d.engage_event and t.sent.count("COMMAND_ACK") == 1
    finally:
        t.close()


@pytest.mark.parametrize("param1", [math.nan, math.inf, -math.inf, 3.4e38])
def test_an_engage_command_with_a_non_finite_takeover_flag_is_no_takeover(
        tmp_path: Path, param1: float) -> None:
    """Found by the campaign (case 4176 of seed 1): an engage COMMAND_LONG with param1
    NaN raised ValueError out of ``_handle`` (``round(nan)``), so one packet ended the
    receive path. A non-finite param1 is an engage without takeover."""
    t = DaemonTarget(tmp_path, "px4", engage="command")
    try:
        d = t.d
        cmd = M.MAVLink_command_long_message(1, 191, fc.ENGAGE_COMMAND, 0, param1,
                                             *[0.0] * 6)
        d._handle(wire(cmd, compid=190), 1.0)
        assert d.engage_event and t.sent.count("COMMAND_ACK") == 1
        assert d.engage_takeover is False  # only param1 = 1 takes over
    finally:
        t.close()


@pytest.mark.parametrize(("value", "chancount"), [(0xFFFF, 8), (4000, 8), (1900, 4)])
def test_an_unused_or_invalid_rc_channel_is_no_engage_edge(tmp_path: Path, value: int,
                                                           chancount: int) -> None:
    """RC_CHANNELS marks an unused channel UINT16_MAX: after a low value it was taken as
    the switch going high, an engage."""
    t = DaemonTarget(tmp_path, "px4", engage="rc")
    try:
        d = t.d

        def rc(v: int, n: int = 8) -> Any:
            return wire(M.MAVLink_rc_channels_message(0, n, *([1500] * 7 + [v] + [0] * 10),
                                                      200))

        d._handle(rc(1000), 1.0)
        d._handle(rc(value, chancount), 1.1)
        assert not d.engage_event
        d._handle(rc(1900), 1.2)
        assert d.engage_event
    finally:
        t.close()


# --- MAVLink: time -----------------------------------------------------------------------

def test_attitude_time_jumping_hours_ahead_does_not_freeze_the_tick(dt: Any) -> None:
    """One valid ATTITUDE stamped an hour ahead set the tick grid an hour ahead: no tick
    (no setpoint, no failsafe check) for an hour, and the rate window was poisoned."""
    d = dt.d
    assert stream(d, 100.0, 101.0) >= 45
    d._handle(attitude(101.0 + 3600.0), 2001.0)
    assert d.bad_values == 1 and d.hist.newest_t_s < 102.0
    assert stream(d, 101.01, 102.0, local0=1001.01) >= 45
    assert d.att_times == sorted(d.att_times) and d._att_rate() == pytest.approx(100, rel=0.05)
    assert abs(d.clock.boot_at(1002.0) - 102.0) < 0.05


def test_a_single_attitude_stamped_hours_back_is_dropped(dt: Any) -> None:
    """It restarted the clock map and cleared the attitude history (frames in flight lost
    their attitude) as if the autopilot had rebooted."""
    d = dt.d
    stream(d, 5000.0, 5001.0)
    d._handle(attitude(5000.0 - 3600.0), 1001.0)
    assert d.bad_values == 1 and d.clock.resets == 0 and d.hist.newest_t_s > 5000.9
    assert stream(d, 5001.01, 5001.5, local0=1001.01) >= 20


def test_an_autopilot_reboot_is_followed_after_agreeing_samples(dt: Any) -> None:
    """A real jump (reboot: time restarts near 0) is taken after JUMP_CONFIRM agreeing
    samples, and the tick grid and the heartbeat age restart with it."""
    d = dt.d
    stream(d, 100.0, 101.0)
    d._handle(wire(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)), 1001.0)
    assert d.hb_t is not None and d.hb_t > 100.9
    n = stream(d, 2.0, 3.0, local0=1001.5)
    assert d.clock.resets == 1 and d.bad_values == JUMP_CONFIRM - 1
    assert n >= 40 and 2.9 < d.hist.newest_t_s < 3.0 and d.hb_t <= 3.0
    assert d.att_times == sorted(d.att_times)


def test_timesync_nonsense_is_dropped(dt: Any) -> None:
    """A TIMESYNC answer with tc1 31 years ahead moved the clock map there: heartbeat times
    were stamped in the future (a lost link could not be seen) and the loop's
    no-attitude tick ran 31 years ahead, which froze the tick grid."""
    d = dt.d
    now = time.monotonic()
    d._handle(attitude(50.0), now)
    ts1 = time.monotonic_ns() - 1000
    d._handle(wire(M.MAVLink_timesync_message(10**18, ts1)), time.monotonic())
    assert d.bad_values == 1 and abs(d.clock.boot_at(now) - 50.0) < 1.0


def test_clock_map_add_checked() -> None:
    c, ok = ClockMap().add_checked(0.0, 100.0)
    assert ok
    c, ok = c.add_checked(0.01, 100.0 + 3600.0)
    assert not ok and c.rejected == 1 and c.ref.boot_s == 100.0
    c, ok = c.add_checked(0.02, math.nan)
    assert not ok and c.rejected == 2
    for k in range(JUMP_CONFIRM - 1):  # agreeing jumped samples: taken at the 10th
        c, ok = c.add_checked(0.03 + 0.01 * k, 5.0 + 0.01 * k)
        assert not ok
    c, ok = c.add_checked(0.03 + 0.01 * (JUMP_CONFIRM - 1), 5.0 + 0.01 * (JUMP_CONFIRM - 1))
    assert ok and c.resets == 1 and abs(c.boot_at(0.2) - 5.17) < 1e-6
    for k in range(3 * JUMP_CONFIRM):  # random lies never agree: never taken
        c, ok = c.add_checked(1.0 + 0.01 * k, float((k * 7919) % 100000))
        assert not ok or abs(c.boot_at(1.0 + 0.01 * k) - 6.0 - 0.01 * k) < 3.0


def test_statustext_cannot_forge_log_lines(dt: Any, capsys: pytest.CaptureFixture[str]) -> None:
    dt.d._handle(wire(M.MAVLink_statustext_message(
        6, b"ok\ncompanion: t=1.00 SERVO -> DONE\x1b[2J")), 1.0)
    out = capsys.readouterr().out
    assert "autopilot says: ok?companion: t=1.00 SERVO -> DONE?[2J" in out
    assert "\ncompanion: t=1.00" not in out


# --- frames ------------------------------------------------------------------------------

def test_bad_mjpeg_parts_are_named_misses_and_the_reader_goes_on() -> None:
    """An empty part raised cv2.error from imdecode; an undecodable part, a non-JPEG
    Content-Type, a non-integer X-Timestamp-Us or a malformed header line raised
    MjpegProtocolError: each one ended the camera reader for good."""
    proc = ff.processor()
    seen: list[str] = []

    def process(f: CameraFrame) -> Any:
        m = proc(f)
        seen.append("seen" if m.bearings_B is not None else m.reason)
        return m

    good = ff.part(ff.GOOD_JPEG, {"X-Frame-Seq": "1", "X-Timestamp-Us": "5"})
    bad = [ff.part(b""), ff.part(b"\xff\xd8garbage"),
           ff.part(ff.GOOD_JPEG, {"Content-Type": "text/html"}),
           ff.part(ff.GOOD_JPEG, {"X-Timestamp-Us": "nan"}),
           b"--fz\r\nthis is not a header\r\n\r\n" + ff.GOOD_JPEG + b"\r\n"]
    with ff.ScriptServer([good, *bad, good], gap_s=0.08) as srv:
        cam = open_camera(srv.url, process, 2.0, 0.5)
        try:
            assert srv.sent.wait(3.0)
            time.sleep(0.2)
            assert cam.error is None
        finally:
            cam.close()
    assert seen[0] == "seen" and seen[-1] == "seen", seen
    reasons = " | ".join(seen[1:-1])
    for text in ("0 bytes is not a decodable JPEG", "not a decodable JPEG", "text/html",
                 "X-Timestamp-Us: 'nan'", "malformed header line"):
        assert text in reasons, seen


def test_a_part_without_headers_is_a_part() -> None:
    """'--b' CRLF CRLF <body>: the parser took the body up to the next blank line as
    headers and failed the whole stream ("malformed header line")."""
    p = MjpegPartParser("b")
    parts = p.feed(b"--b\r\n\r\n" + ff.GOOD_JPEG + b"\r\n--b\r\nContent-Length: 1\r\n\r\nx\r\n")
    assert len(parts) == 2 and parts[0].headers == {} and parts[0].body == ff.GOOD_JPEG


def test_a_flooding_camera_does_not_starve_the_reader() -> None:
    """A source faster than the reader: the drain loop never ended (one frame in 3 s) and
    queued every part (1 GB in 3 s)."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    stop = threading.Event()

    def flood() -> None:
        c, _ = srv.accept()
        c.recv(4096)
        c.sendall(ff.http_head())
        blob = ff.part(ff.GOOD_JPEG) * 100
        with c:
            while not stop.is_set():
                try:
                    c.sendall(blob)
                except OSError:
                    return

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    n = [0]

    def count(f: CameraFrame) -> CameraFrame:
        n[0] += 1
        return f

    cam = open_camera(f"http://127.0.0.1:{srv.getsockname()[1]}/s", count, 2.0, 2.0)
    try:
        # 20 frames delivered (the bug: one in 3 s, the drain loop never ending) and at
        # most one part left queued; no rate asked of the machine (a loaded one delivered
        # 18 in the first second): the 30 s only ends a broken reader's wait
        t_end = time.monotonic() + 30.0
        while n[0] < 20 and time.monotonic() < t_end:
            time.sleep(0.02)
        assert n[0] >= 20 and len(cam._src._c._pending) <= 1  # type: ignore[attr-defined]
    finally:
        stop.set()
        cam.close()
        srv.close()


@pytest.mark.parametrize("img", [None, np.uint8(3), np.zeros(640, np.uint8),
                                 np.zeros((0,), np.uint8), "frame"])
def test_frame_processor_names_what_is_not_an_image(img: Any) -> None:
    m = ff.processor()(CameraFrame(1, img, None, 0.0))
    assert m.bearings_B is None and m.reason


def test_an_exception_in_frame_processing_is_the_reader_error() -> None:
    """Anything but CameraError / cv2.error ended the reader thread silently: error stayed
    None, so the daemon never learnt that the camera had stopped."""

    class One(_Source):
        def read(self) -> CameraFrame:
            time.sleep(0.01)
            return CameraFrame(1, np.zeros((4, 4), np.uint8), None, 0.0)

        def close(self) -> None:
            pass

    def boom(_f: CameraFrame) -> None:
        raise IndexError("bad index")

    r: CameraReader[None] = CameraReader(One(), boom, 1.0)
    try:
        deadline = time.monotonic() + 2.0
        while r.error is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert r.error == "camera reader failed: IndexError: bad index"
    finally:
        r.close()
