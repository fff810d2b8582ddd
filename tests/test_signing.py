"""MAVLink 2 signing (companion.link.signing, the daemon's MavlinkLink): key files, keygen,
and real UDP between our link and plain pymavlink connections signing with pymavlink's
own ``setup_signing`` (interoperation), with unsigned, wrong-key, replayed and forged
packets counted exactly."""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from companion.cli import main as companion_main
from companion.configtools import ConfigError
from companion.daemon.config import load_run_config
from companion.link.mavlink_io import LinkError, MavlinkLink
from companion.link.signing import (
    NEW_STREAM_MAX_AGE_TICKS,
    SIGNING_EPOCH_UNIX_S,
    load_key,
    signing_timestamp_now,
    write_key,
)
from sim_bridge.serve_process import free_port
from tests.daemon_harness import ROOT

M = mavutil.mavlink
DAEMON_CFG = ROOT / "configs" / "daemon" / "emulator_px4.yaml"


def key_file(tmp: Path, name: str = "k.key") -> tuple[Path, bytes]:
    p = tmp / name
    return p, write_key(str(p))


# --- key files --------------------------------------------------------------------------

def test_keygen_writes_a_0600_32_byte_key_and_refuses_to_overwrite(tmp_path: Path,
                                                                   capsys: Any) -> None:
    p = tmp_path / "signing.key"
    assert companion_main(["keygen", str(p)]) == 0
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    text = p.read_text()
    assert len(text) == 65 and text.endswith("\n") and len(bytes.fromhex(text[:64])) == 32
    assert load_key(str(p)) == bytes.fromhex(text[:64])
    assert "wrote a 32-byte MAVLink signing key" in capsys.readouterr().out
    assert companion_main(["keygen", str(p)]) == 2  # refuses
    assert "exists; refusing to overwrite" in capsys.readouterr().err
    assert p.read_text() == text
    p.chmod(0o644)
    assert companion_main(["keygen", str(p), "--force"]) == 0
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and p.read_text() != text
    assert len(load_key(str(p))) == 32


def test_key_file_permissions_length_and_content_are_checked(tmp_path: Path) -> None:
    p, key = key_file(tmp_path)
    assert load_key(str(p)) == key
    for mode in (0o644, 0o640, 0o604, 0o620):
        p.chmod(mode)
        with pytest.raises(ConfigError) as ei:
            load_key(str(p), "link.signing_key_file")
        msg = str(ei.value)
        assert str(p) in msg and f"mode {mode:04o}" in msg and "link.signing_key_file" in msg
    p.chmod(0o400)
    assert load_key(str(p)) == key
    bad = {"short": key.hex()[:62] + "\n", "raw": key, "nothex": "z" * 64 + "\n",
           "zero": "00" * 32 + "\n", "long": key.hex() + "00\n"}
    for name, body in bad.items():
        q = tmp_path / name
        q.write_bytes(body if isinstance(body, bytes) else body.encode())
        q.chmod(0o600)
        with pytest.raises(ConfigError) as ei:
            load_key(str(q))
        assert str(q) in str(ei.value)
    with pytest.raises(ConfigError, match="not found"):
        load_key(str(tmp_path / "missing.key"))
    (tmp_path / "sym.key").symlink_to(p)
    with pytest.raises(ConfigError, match="symbolic link"):
        load_key(str(tmp_path / "sym.key"))
    q = tmp_path / "crlf"
    q.write_bytes(key.hex().encode() + b"\r\n")
    q.chmod(0o600)
    assert load_key(str(q)) == key


def test_daemon_config_resolves_and_validates_the_key_file(tmp_path: Path) -> None:
    p, _ = key_file(tmp_path)
    cfg = tmp_path / "d.yaml"
    cfg.write_text(DAEMON_CFG.read_text().replace(
        "calibration: ../cameras/sim_640x480.yaml",
        f"calibration: {ROOT / 'configs' / 'cameras' / 'sim_640x480.yaml'}"))
    rc = load_run_config(cfg, overrides={"link.signing_key_file": "k.key",
                                         "link.signing_link_id": 7})
    assert rc.link.signing_key_file == str(p) and rc.link.signing_link_id == 7
    assert load_run_config(cfg).link.signing_key_file == ""
    p.chmod(0o644)
    with pytest.raises(ConfigError, match="mode 0644"):
        load_run_config(cfg, overrides={"link.signing_key_file": "k.key"})
    with pytest.raises(ConfigError, match=r"signing_link_id must be 0\.\.255"):
        load_run_config(cfg, overrides={"link.signing_link_id": 256})


def test_timestamp_is_10_us_ticks_since_2015() -> None:
    assert signing_timestamp_now(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000
    assert NEW_STREAM_MAX_AGE_TICKS == 6_000_000
    assert abs(signing_timestamp_now() - (time.time() - SIGNING_EPOCH_UNIX_S) * 1e5) < 1e5


# --- our link against pymavlink's own signing over UDP ----------------------------------

def _autopilot(port: int, key: bytes, sysid: int = 1, compid: int = 1,
               link_id: int = 2) -> Any:
    """A plain pymavlink connection signing with pymavlink's setup_signing (no unsigned
    accepted), standing in for a PX4 / ArduPilot with a key."""
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                    source_component=compid, dialect="ardupilotmega")
    ap.setup_signing(key, sign_outgoing=True, link_id=link_id)
    return ap


def _hb(ap: Any) -> None:
    ap.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3)


def _att(ap: Any, t_ms: int) -> None:
    ap.mav.attitude_send(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _drain(link: MavlinkLink, wait_s: float = 0.3) -> list[Any]:
    out = []
    while (m := link.recv(timeout_s=wait_s)) is not None:
        out.append(m)
    return out


@pytest.fixture()
def pair(tmp_path: Path) -> Any:
    p, key = key_file(tmp_path)
    port = free_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", signing_key_file=str(p), signing_link_id=5)
    ap = _autopilot(port, key)
    sent: list[bytes] = []
    ap.mav.set_send_callback(lambda m, *_: sent.append(bytes(m.get_msgbuf())))
    _hb(ap)
    peer = link.wait_autopilot(3.0)
    assert (peer.system_id, peer.component_id) == (1, 1)
    yield link, ap, key, port, sent
    link.close()
    ap.close()


def test_signed_traffic_both_ways_interoperates_with_pymavlink(pair: Any) -> None:
    link, ap, _key, _port, _sent = pair
    for i in range(10):
        _att(ap, 100 + i)
    got = [m for m in _drain(link) if m.get_type() == "ATTITUDE"]
    assert [m.time_boot_ms for m in got] == list(range(100, 110))
    assert all(m.get_signed() and m.get_link_id() == 2 for m in got)
    for _ in range(3):
        link.heartbeat()
    link.timesync(123)
    seen = []
    t_end = time.monotonic() + 2.0
    while len(seen) < 4 and time.monotonic() < t_end:
        m = ap.recv_match(type=["HEARTBEAT", "TIMESYNC"], blocking=True, timeout=0.2)
        if m is not None:
            seen.append(m)
    assert len(seen) == 4 and all(m.get_signed() and m.get_link_id() == 5 for m in seen)
    assert ap.mav.signing.badsig_count == 0 and ap.mav.signing.goodsig_count >= 4
    c = link.signing_counts()
    assert c.accepted_signed == 11 and c.rejected == 0  # 1 heartbeat + 10 ATTITUDE


def test_unsigned_wrong_key_and_replayed_packets_are_rejected_and_counted(pair: Any) -> None:
    link, ap, key, _port, sent = pair
    _att(ap, 1)
    assert [m.time_boot_ms for m in _drain(link)] == [1]
    captured = sent[-1]
    ap.mav.signing.sign_outgoing = False
    for i in range(4):
        _att(ap, 10 + i)
    ap.mav.command_long_send(255, 191, M.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
    ap.mav.signing.sign_outgoing = True
    assert _drain(link) == [] and link.rejected_unsigned == 5
    ap.mav.signing.secret_key = bytes(31) + b"\x01"  # a different key, same everything else
    for i in range(3):
        _att(ap, 20 + i)
    ap.mav.signing.secret_key = key
    assert _drain(link) == [] and link.rejected_bad_signature == 3
    for _ in range(2):
        ap.write(captured)  # the same signed bytes again
    assert _drain(link) == [] and link.rejected_replay == 2
    _att(ap, 2)  # the genuine stream goes on
    assert [m.time_boot_ms for m in _drain(link)] == [2]
    c = link.signing_counts()
    assert (c.accepted_signed, c.rejected_unsigned, c.rejected_bad_signature,
            c.rejected_replay) == (3, 5, 3, 2)
    t0 = signing_timestamp_now()
    link.heartbeat()  # keeps our timestamp at the wall clock's (pymavlink: +1 per packet)
    assert link.signing_counts().timestamp >= t0 > c.timestamp


def test_forged_future_timestamp_does_not_lock_out_the_real_stream(pair: Any) -> None:
    """pymavlink's own check stores a stream's timestamp before checking the signature;
    ours (as the C library) only after it."""
    link, ap, _key, port, _sent = pair
    forger = _autopilot(port, os.urandom(32), link_id=2)
    forger.mav.signing.timestamp = signing_timestamp_now() + 10**12
    _att(forger, 99)
    forger.close()
    assert _drain(link) == [] and link.rejected_bad_signature == 1
    _att(ap, 3)
    assert [m.time_boot_ms for m in _drain(link)] == [3]


def test_only_the_locked_autopilot_is_heard_and_radio_status_may_be_unsigned(pair: Any
                                                                              ) -> None:
    link, _ap, key, port, _sent = pair
    other = _autopilot(port, key, sysid=2, link_id=3)  # right key, another system
    for i in range(3):
        _att(other, 50 + i)
    gimbal = _autopilot(port, key, sysid=1, compid=154, link_id=4)
    _att(gimbal, 60)
    gimbal.mav.command_long_send(255, 191, M.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
    gimbal.mav.signing.sign_outgoing = False
    gimbal.mav.radio_status_send(200, 190, 100, 90, 80, 0, 0)
    got = _drain(link)
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]  # addressed to us, same system
    # 3 from system 2, the gimbal's ATTITUDE and its RADIO_STATUS: the signing lets the
    # unsigned RADIO_STATUS through, the source filter then drops it (not the autopilot)
    assert link.rejected_source == 5
    c = link.signing_counts()
    assert c.accepted_unsigned_allowed == 1 and c.rejected_unsigned == 0
    other.close()
    gimbal.close()


def test_configured_autopilot_ids_and_the_mismatch_error(tmp_path: Path) -> None:
    p, key = key_file(tmp_path)
    port = free_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", signing_key_file=str(p),
                       autopilot_system_id=7)
    wrong = _autopilot(port, os.urandom(32), sysid=7)
    right_key_other_sys = _autopilot(port, key, sysid=1, link_id=9)
    for _ in range(3):
        _hb(wrong)
        _hb(right_key_other_sys)
    with pytest.raises(LinkError) as ei:
        link.wait_autopilot(1.0)
    msg = str(ei.value)
    assert "no autopilot heartbeat" in msg and "rejected 3 packets with a bad signature" in msg
    assert "3 heartbeats from other systems/components" in msg
    link.close()
    wrong.close()
    right_key_other_sys.close()
