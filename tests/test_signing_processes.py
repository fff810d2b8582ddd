"""MAVLink 2 signing across processes: `sim-bridge serve` signing everything and rejecting
(and counting) unsigned, wrong-key and replayed input from a plain pymavlink client
signing with pymavlink's own ``setup_signing``; `companion run` against it with the same
key (engages, servoes) and with another key (never hears a valid heartbeat: exit 3
within the connect timeout); bad key files refused by both command lines."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from companion.link.signing import write_key
from companion.logs.reader import read_tlog
from sim_bridge.serve_process import child_env, link_urls, start_serve
from tests.daemon_harness import BIN, ROOT, STALE_SET, serve_config
from tests.emulator_helpers import command, served
from tests.load_probe import Timed, run_timed

M = mavutil.mavlink
DCFG = str(ROOT / "configs" / "daemon" / "emulator_px4.yaml")


def _key(tmp: Path, name: str) -> tuple[Path, bytes]:
    p = tmp / name
    return p, write_key(str(p))


def _quiet_for(c: Any, types: list[str], wall_s: float) -> list[Any]:
    out = []
    t_end = time.monotonic() + wall_s
    while time.monotonic() < t_end:
        m = c.recv_match(type=types, blocking=True, timeout=0.05)
        if m is not None:
            out.append(m)
    return out


def test_emulator_signs_everything_and_rejects_bad_input(tmp_path: Path) -> None:
    kp, key = _key(tmp_path, "k.key")
    cfg = serve_config(tmp_path, "px4", extra={"link": {"signing_link_id": 3}})
    with served(tmp_path, "--signing-key", str(kp), config=str(cfg)) as s:
        c = mavutil.mavlink_connection(s.client_url, source_system=255, source_component=190,
                                       dialect="ardupilotmega")
        c.setup_signing(key, sign_outgoing=True, link_id=9)  # pymavlink's own; no unsigned
        sent: list[bytes] = []
        c.mav.set_send_callback(lambda m, *_: sent.append(bytes(m.get_msgbuf())))
        hb = c.wait_heartbeat(timeout=20)
        assert hb is not None and hb.get_signed() and hb.get_link_id() == 3
        ack = command(c, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and ack.get_signed()
        signed_cmd = sent[-1]

        def bad_burst() -> None:
            for _ in range(3):
                c.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.4)
            for _ in range(2):
                c.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.7, M.MAV_PARAM_TYPE_REAL32)

        c.mav.signing.sign_outgoing = False
        bad_burst()  # 6 unsigned
        c.mav.signing.sign_outgoing = True
        c.mav.signing.secret_key = os.urandom(32)
        bad_burst()  # 6 with a wrong key
        c.mav.signing.secret_key = key
        c.write(signed_cmd)  # 2 replays of the accepted command
        c.write(signed_cmd)
        assert _quiet_for(c, ["COMMAND_ACK", "PARAM_VALUE"], 1.5) == []
        assert c.mav.signing.badsig_count == 0
        assert c.mav.signing.goodsig_count > 50  # all telemetry signed, verified by pymavlink
        st = s.stop()
    sig, cnt = st["signing"], st["counters"]
    assert sig["link_id"] == 3 and sig["accepted_signed"] == 1
    assert (sig["rejected_unsigned"], sig["rejected_bad_signature"],
            sig["rejected_replay"]) == (6, 6, 2)
    assert cnt["packets_in"] == 1 and cnt["commands"] == 1
    assert cnt["setpoints_accepted"] == cnt["rejected_setpoints"] == 0
    assert cnt["bad_packets"] == cnt["bad_params"] == 0


def _fly(tmp: Path, serve_key: Path, daemon_key: Path, servo_s: float,
         connect_timeout_s: float = 10.0, camera: bool = True, tlog: str = ""
         ) -> tuple[int, str, dict, Timed]:
    s_url, d_url = link_urls("px4")
    args = ["--autopilot", "px4", "--url", s_url, "--signing-key", str(serve_key)]
    args += ["--mjpeg-port", "0"] if camera else ["--no-camera"]
    serve = start_serve(args, cwd=tmp, ready_timeout_s=30.0)
    try:
        cmd = [str(BIN / "companion"), "run", DCFG, "--mavlink", d_url, "--engage", "--tlog",
               tlog, "--out", str(tmp), "--duration", str(servo_s), "--set", STALE_SET,
               "--set", f"link.signing_key_file={daemon_key}", "--set",
               "link.signing_link_id=4", "--set", f"link.connect_timeout_s={connect_timeout_s}"]
        if camera:
            cmd += ["--camera", serve.camera_url]
        d = run_timed(cmd, timeout_s=90.0, env=child_env(), cwd=tmp)
    finally:
        st = serve.stop()
    assert st is not None, serve.output()
    return d.rc, d.stdout, st, d


def test_daemon_and_emulator_with_the_same_key_fly(tmp_path: Path) -> None:
    kp, _ = _key(tmp_path, "k.key")
    tlog = tmp_path / "companion.tlog"
    rc, out, st, _ = _fly(tmp_path, kp, kp, servo_s=2.0, tlog=str(tlog))
    assert rc == 0, out
    assert "mavlink signing on: link id 4" in out and "ENGAGING -> SERVO" in out, out
    assert "rejected 0 unsigned, 0 bad signature, 0 replayed/stale" in out, out
    sig, cnt = st["signing"], st["counters"]
    assert sig["rejected_unsigned"] == sig["rejected_bad_signature"] == 0
    assert sig["rejected_replay"] == 0
    assert cnt["setpoints_accepted"] > 50 and sig["accepted_signed"] > cnt["setpoints_accepted"]
    assert "OFFBOARD" in [m for _, m in st["mode_log"]]
    log = read_tlog(tlog, ["SET_ATTITUDE_TARGET"])  # the signed traffic reads back
    assert log.stats.n_crc_errors == 0 and log.stats.n_signed > 1000
    assert log.stats.counts_by_type["SET_ATTITUDE_TARGET"] >= cnt["setpoints_accepted"]


def test_daemon_with_another_key_never_hears_the_autopilot(tmp_path: Path) -> None:
    ka, _ = _key(tmp_path, "a.key")
    kb, _ = _key(tmp_path, "b.key")
    rc, out, st, dt = _fly(tmp_path, ka, kb, servo_s=2.0, connect_timeout_s=3.0,
                           camera=False)
    assert rc == 3 and "no autopilot heartbeat" in out and "3.0 s" in out, out
    assert "packets with a bad signature - a different key?" in out, out
    # requirement: the time-out plus interpreter start-up; on a loaded machine plus the
    # time the daemon waited for a CPU (its run-queue time, from the kernel): the load's
    print(f"exit after {dt.wall_s:.2f} s, {dt.runq_s:.2f} s of it waiting for a CPU")
    assert dt.wall_s < 3.0 + 5.0 + dt.runq_s
    sig, cnt = st["signing"], st["counters"]
    assert sig["rejected_bad_signature"] >= 2 and sig["accepted_signed"] == 0
    assert cnt["packets_in"] == cnt["commands"] == cnt["setpoints_accepted"] == 0
    assert [m for _, m in st["mode_log"]] == [st["mode_log"][0][1]]  # never left its mode


def test_bad_key_files_are_refused_by_both_command_lines(tmp_path: Path) -> None:
    kp, _ = _key(tmp_path, "k.key")
    kp.chmod(0o644)
    env = child_env()
    d = subprocess.run([str(BIN / "companion"), "run", DCFG, "--set",
                        f"link.signing_key_file={kp}"], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, env=env, timeout=30)
    assert d.returncode == 2 and f"{kp}: link.signing_key_file:" in d.stdout
    assert "mode 0644" in d.stdout
    e = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "serve", "--no-camera",
                        "--signing-key", str(kp)], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, env=env, timeout=30, cwd=ROOT)
    assert e.returncode == 2 and f"{kp}: --signing-key:" in e.stdout and "0644" in e.stdout
    short = tmp_path / "short.key"
    short.write_text("ab" * 16 + "\n")
    short.chmod(0o600)
    e = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "serve", "--no-camera",
                        "--signing-key", str(short)], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, env=env, timeout=30, cwd=ROOT)
    assert e.returncode == 2 and "expected 64 hex digits" in e.stdout
