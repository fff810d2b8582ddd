"""Hand-over flights: another controller holds the vehicle until the daemon engages.

:class:`Router` joins the emulator's UDP link and the daemon's (as mavlink-router joins
an autopilot, a companion and a second onboard controller) and flies that other
controller on it: level-attitude + throttle setpoints (SET_ATTITUDE_TARGET type_mask 7,
GUID_OPTIONS bit 3 on ArduPilot) from a PD loop on LOCAL_POSITION_NED, in GUIDED_NOGPS
(ArduPilot) or OFFBOARD (PX4). It lets go as soon as the daemon sends its first setpoint,
or when the autopilot leaves its mode. Real sockets; it runs in the test's process.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_bridge.serve_process import free_port

G = 9.80665
MODE = {"ardupilot": ("GUIDED_NOGPS", 20, 20.0, 0.0), "px4": ("OFFBOARD", 6 << 16, 6.0, 0.0)}


def _quat(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), \
        math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


@dataclass
class Router:
    flavour: str
    hover_guess: float = 0.37
    emu_port: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))
    daemon_port: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))
    active: bool = True  # the other controller flies
    held_since: float | None = None  # monotonic time its mode was first shown
    let_go: str = ""  # why it stopped
    mode: int | None = None
    log: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", self.emu_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.emu_addr: Any = None
        self.rx = mav.MAVLink(None)
        self.rx.robust_parsing = True
        self.spy = mav.MAVLink(None)  # the daemon's traffic
        self.spy.robust_parsing = True
        self.tx = mav.MAVLink(None, srcSystem=1, srcComponent=196)
        self.pos: tuple[float, ...] | None = None
        self.yaw0: float | None = None
        self.p_ref: tuple[float, float, float] | None = None
        self.att_asked = False
        self.stop_ev = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    @property
    def emulator_url(self) -> str:
        return f"udpout:127.0.0.1:{self.emu_port}"

    @property
    def daemon_url(self) -> str:
        return f"udpin:127.0.0.1:{self.daemon_port}"

    def close(self) -> None:
        self.stop_ev.set()
        self.th.join(5.0)
        self.a.close()
        self.b.close()

    def wait_held(self, hold_s: float, timeout_s: float) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.held_since is not None and time.monotonic() - self.held_since >= hold_s:
                return
            time.sleep(0.1)
        raise AssertionError(f"the other controller never held {self.flavour}: {self.log}")

    def take(self) -> None:
        """Fly again (after a hand-over took the vehicle from it)."""
        self.active, self.held_since, self.let_go, self.p_ref = True, None, "", None

    # ------------------------------------------------------------------ loop
    def _send(self, msg: Any) -> None:
        if self.emu_addr is not None:
            self.a.sendto(msg.pack(self.tx), self.emu_addr)

    def _run(self) -> None:
        t_sp = t_mode = t_req = 0.0
        t_stream0: float | None = None
        while not self.stop_ev.is_set():
            ready = select.select([self.a, self.b], [], [], 0.005)[0]
            if self.a in ready:
                data, self.emu_addr = self.a.recvfrom(65536)
                self.b.sendto(data, ("127.0.0.1", self.daemon_port))
                for m in self.rx.parse_buffer(data) or []:
                    self._on_autopilot(m)
            if self.b in ready:
                data, _ = self.b.recvfrom(65536)
                if self.emu_addr is not None:
                    self.a.sendto(data, self.emu_addr)
                for m in self.spy.parse_buffer(data) or []:
                    if m.get_type() == "SET_ATTITUDE_TARGET" and self.active:
                        self.active, self.let_go = False, "the daemon commands"
                        self.log.append(f"{time.monotonic():.2f} let go: {self.let_go}")
            now = time.monotonic()
            if self.emu_addr is None or not self.active:
                t_stream0 = None
                continue
            if now - t_req > 2.0:
                t_req = now
                self._send(mav.MAVLink_command_long_message(
                    1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50000, 0, 0, 0, 0, 0))
                if not self.att_asked:  # once: the daemon raises it to 100 Hz
                    self.att_asked = True
                    self._send(mav.MAVLink_command_long_message(
                        1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 20000, 0, 0, 0, 0, 0))
                if self.flavour == "ardupilot":
                    self._send(mav.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 8.0, 6))
            if now - t_sp >= 0.02 and self.pos is not None:
                t_sp = now
                t_stream0 = t_stream0 or now
                self._setpoint()
            _, custom, p2, p3 = MODE[self.flavour]
            streamed = t_stream0 is not None and now - t_stream0 > 1.2
            if self.mode != custom and streamed and now - t_mode > 1.0:
                t_mode = now
                self._send(mav.MAVLink_command_long_message(
                    1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1.0, p2, p3, 0, 0, 0, 0))

    def _on_autopilot(self, m: Any) -> None:
        typ = m.get_type()
        if typ == "HEARTBEAT" and m.get_srcComponent() == 1:
            custom = MODE[self.flavour][1]
            if m.custom_mode == custom and self.mode != custom and self.active:
                self.held_since = time.monotonic()
                self.log.append(f"{self.held_since:.2f} holding in {MODE[self.flavour][0]}")
            elif self.mode == custom and m.custom_mode != custom and self.active:
                self.active, self.let_go = False, f"mode changed to {m.custom_mode}"
                self.log.append(f"{time.monotonic():.2f} let go: {self.let_go}")
            self.mode = m.custom_mode
        elif typ == "LOCAL_POSITION_NED":
            self.pos = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
            if self.p_ref is None:
                self.p_ref = (m.x, m.y, m.z)
        elif typ == "ATTITUDE" and self.yaw0 is None:
            self.yaw0 = m.yaw

    def _setpoint(self) -> None:
        """Hold p_ref: PD on position to a tilt and a throttle, level at the start yaw."""
        assert self.pos is not None
        x, y, z, vx, vy, vz = self.pos
        if self.p_ref is None:
            self.p_ref = (x, y, z)
        ax = -0.6 * (x - self.p_ref[0]) - 1.2 * vx
        ay = -0.6 * (y - self.p_ref[1]) - 1.2 * vy
        yaw = self.yaw0 or 0.0
        bx = math.cos(yaw) * ax + math.sin(yaw) * ay
        by = -math.sin(yaw) * ax + math.cos(yaw) * ay
        pitch = max(-0.2, min(0.2, -bx / G))
        roll = max(-0.2, min(0.2, by / G))
        # NED: z down; below the reference (z larger) or sinking (vz > 0): more throttle
        thr = self.hover_guess * (1.0 + 0.4 * (z - self.p_ref[2]) + 0.6 * vz)
        thr = max(0.1, min(0.8, thr / (math.cos(roll) * math.cos(pitch))))
        self._send(mav.MAVLink_set_attitude_target_message(
            int(time.monotonic() * 1000) & 0xFFFFFFFF, 1, 1, 7, _quat(roll, pitch, yaw),
            0.0, 0.0, 0.0, thr))
