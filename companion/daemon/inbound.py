"""The daemon's inbound MAVLink: each message from the autopilot updates the daemon's
state (attitude history, clock map, mode, hover throttle, parameters, engage events).

A mixin of :class:`companion.daemon.runner.Daemon` (edge code: it reads the daemon's
clock for TIMESYNC). Every valid packet with unusable content (non-finite or absurd
values, a time jump, a hover throttle outside the usable range) is dropped and counted in
``bad_values``, with a warning at the 1st, 10th, 100th, 1000th and every 10000th.
"""

from __future__ import annotations

import contextlib
import math
import struct
from typing import Any

import numpy as np

from companion.daemon import lawrun, logmsgs, sink
from companion.daemon.attitude import attitude_problem
from companion.daemon.hover import HoverEstimate
from companion.frames import euler_to_R_WB
from companion.link.autopilot import HOVER_THROTTLE_MAX, HOVER_THROTTLE_MIN, Flavour, ModeKind
from companion.link.modeack import MAV_CMD_DO_SET_MODE

#: ATTITUDE_TARGET is measured only while nobody of ours commands (another controller may)
_COMMANDING = ("PRESTREAM", "ENGAGING", "SERVO")
_HOVERING = (ModeKind.SAFE, ModeKind.HOLD, ModeKind.CONTROL)
FROZEN_S = 1.0  # ATTITUDE_TARGET's time_boot_ms unchanged this long (local s): frozen

MAV_RESULT_ACCEPTED = 0


def say(msg: str) -> None:
    """One line of the daemon's stdout (a stdout on a full or failing disk is not a reason
    to stop flying: the line is lost)."""
    with contextlib.suppress(OSError, ValueError):
        print(f"companion: {msg}", flush=True)


class InboundMixin:
    """Message handling of the daemon (see the module docstring)."""

    bad_values: int

    def _status(self, text: str, severity: int = 6) -> None:  # pragma: no cover - Daemon's
        raise NotImplementedError

    def _drop(self, what: str) -> None:
        """A valid packet with unusable content: counted, warned about now and then."""
        self.bad_values += 1
        if self.bad_values in (1, 10, 100, 1000) or self.bad_values % 10000 == 0:
            self._status(f"warning: {what}: dropped ({self.bad_values} so far)", 4)

    def _clock_sample(self: Any, local_s: float, boot_s: float, what: str) -> bool:
        """The clock map takes the sample unless it is a time jump (dropped); a jump it
        confirms (autopilot reboot) restarts the tick grid on the new timeline."""
        old = self.clock
        self.clock, ok = old.add_checked(local_s, boot_s)
        if not ok:
            jump = boot_s - old.boot_at(local_s) if old.synced else 0.0
            self._drop(f"{what} time {boot_s:.3f} s (a {jump:+.3f} s jump)")
        elif self.clock.resets != old.resets:
            self.next_tick = self.last_tick = None
            if self.hb_t is not None and self.hb_t > boot_s:
                self.hb_t = boot_s
        return bool(ok)

    def _sink_sample(self: Any, t_s: float, sink_m_s: float) -> None:
        """One vertical speed (down positive) for the sink monitor, while the law flies:
        the thrust model's acceleration at the throttle last sent and the newest attitude."""
        if self.ms.phase.name != "SERVO" or self.throttle_sent is None or \
                self.hadapt is None:
            return
        roll, pitch, _ = self.att_rpy
        self.sink, self.hadapt = sink.sample(
            self.sink, self.rc.daemon.sink, self.hadapt, self.rc.daemon.hover_adapt, t_s,
            sink_m_s, self.throttle_sent, roll, pitch, self.c.gravity_m_s2)
        self.link.log_only(logmsgs.nvf(t_s, "sink_m_s", sink_m_s))
        self.link.log_only(logmsgs.nvf(t_s, "sink_def", self.sink.deficit_m_s2))
        self.link.log_only(logmsgs.nvf(t_s, "hover_est", self.hadapt.h))

    def _handle(self: Any, msg: Any, now: float) -> None:
        typ = msg.get_type()
        peer = self.link.peer
        src = msg.get_srcSystem()
        if peer is None or src != peer.system_id:
            return

        if typ == "ATTITUDE":
            t = msg.time_boot_ms * 1e-3
            vals = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            why = attitude_problem(*vals)
            if why == "non-finite":
                self._drop("ATTITUDE with a non-finite field")
                return
            if why:
                self._drop(f"ATTITUDE {why} (rpy {vals[0]:.3g} {vals[1]:.3g} {vals[2]:.3g} rad, "
                     f"rates {vals[3]:.3g} {vals[4]:.3g} {vals[5]:.3g} rad/s)")
                return
            if not self._clock_sample(now, t, "ATTITUDE"):
                return
            self.hist.add(t, euler_to_R_WB(msg.roll, msg.pitch, msg.yaw))
            if self.hist.newest_t_s != t:
                return  # out of order or duplicate
            self.att_rpy = (float(msg.roll), float(msg.pitch), float(msg.yaw))
            self.omega = np.array(vals[3:], dtype=float)
            while self.att_times and self.att_times[-1] >= t:  # the autopilot clock restarted
                self.att_times.pop()
            self.att_times.append(t)
            while self.att_times and self.att_times[0] < t - 1.0:
                self.att_times.pop(0)
            if self.next_tick is None:
                self.next_tick = t
            if t >= self.next_tick or (self.pull and self.next_tick - t <= 1.0 / self.c.rate_hz):
                self.tick_due = t
                self.pull = False
        elif typ == "HEARTBEAT" and msg.get_srcComponent() == peer.component_id:
            hv = self.prof.heartbeat(msg.base_mode, msg.custom_mode)
            self.hb_t = self.clock.boot_at(now) if self.clock.synced else None
            self.armed = hv.armed
            if not self._heartbeat_mode(hv.mode_name, self.hb_t or 0.0):
                return  # sent before the switch its COMMAND_ACK confirmed
            if hv.mode_name != self.mode_name:
                at = f", t={self.hb_t:.2f}" if self.hb_t is not None else ""
                say(f"autopilot mode {self.mode_name} -> {hv.mode_name} (heartbeat{at})")
            self.mode, self.mode_name = hv.kind, hv.mode_name
        elif typ == "COMMAND_ACK":
            ours = (msg.target_system in (0, self.link.conn.mav.srcSystem) and
                    msg.target_component in (0, self.rc.link.component_id))
            if msg.command == MAV_CMD_DO_SET_MODE and ours:  # not another controller's
                self._mode_ack(int(msg.result), self.clock.boot_at(now) if self.clock.synced
                               else 0.0)
        elif typ == "LOCAL_POSITION_NED":
            self.seen_t[typ] = self.clock.boot_at(now) if self.clock.synced else 0.0
            if self.clock.synced and all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
                self.pos_t = self.clock.boot_at(now)
        elif typ == "VFR_HUD":
            if not self.clock.synced:
                return
            if not math.isfinite(msg.climb):
                self._drop("VFR_HUD with a non-finite climb rate")
                return
            self.climb_t = t = self.clock.boot_at(now)  # VFR_HUD has no time field
            self._sink_sample(t, -float(msg.climb))
        elif typ == "EKF_STATUS_REPORT":
            self.seen_t[typ] = self.clock.boot_at(now) if self.clock.synced else 0.0
            self.ekf_pos = bool(int(msg.flags) & 24)  # EKF_POS_HORIZ_REL | _ABS
        elif typ == "ATTITUDE_TARGET":
            last, self.att_tgt_last = self.att_tgt_last, (msg.time_boot_ms, now)
            if last is not None and last[0] == msg.time_boot_ms:
                self.att_tgt_last = last  # keep when its time stopped
                self.att_tgt_frozen = now - last[1] >= FROZEN_S
                return
            self.att_tgt_frozen = False
            if self.rc.link.hover_throttle == "measure" and self.hover_throttle is None:
                hp = self.rc.daemon.hover
                if not (self.armed and self.mode in _HOVERING
                        and self.ms.phase.name not in _COMMANDING):
                    self.hover = HoverEstimate()
                    return
                t = msg.time_boot_ms * 1e-3
                if not math.isfinite(msg.thrust):
                    self._drop("ATTITUDE_TARGET with a non-finite thrust")
                    return
                if not self.clock.plausible(now, t):
                    self._drop(f"ATTITUDE_TARGET time {t:.3f} s off the autopilot clock")
                    return
                self.hover = self.hover.add(t, msg.thrust, float(np.linalg.norm(self.omega)),
                                            hp)
                if self.hover.done(t, hp):
                    h = float(lawrun.f32(self.hover.throttle))
                    if not HOVER_THROTTLE_MIN <= h <= HOVER_THROTTLE_MAX:
                        self._drop(f"hover throttle measured {h:.4f}, outside the usable "
                             f"[{HOVER_THROTTLE_MIN}, {HOVER_THROTTLE_MAX}]")
                        self.hover = HoverEstimate()
                        return
                    self.hover_throttle = h
                    self._status(f"hover throttle measured {self.hover_throttle:.4f} "
                                 f"(median of {self.hover.n} samples in {self.mode_name})")
                    self.link.log_only(logmsgs.nvf(t, "hover_thr", self.hover_throttle))
        elif typ == "TIMESYNC" and msg.tc1 != 0:
            t_back = self._now_ns()
            mid = 0.5 * (msg.ts1 + t_back) * 1e-9
            if 0 < t_back - msg.ts1 < 200_000_000:
                self._clock_sample(mid, msg.tc1 * 1e-9, "TIMESYNC")
        elif typ == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            if not math.isfinite(msg.param_value):
                self._drop(f"PARAM_VALUE {name} not finite")
                return
            self.params[name] = param_value(msg, self.prof.flavour)
            if name == self.prof.hover_param and self.rc.link.hover_throttle == "param" \
                    and self.hover_throttle is None:
                h = float(lawrun.f32(msg.param_value))
                if not HOVER_THROTTLE_MIN <= h <= HOVER_THROTTLE_MAX:
                    self._drop(f"{name} {h:.4g} as the hover throttle, outside the usable "
                         f"[{HOVER_THROTTLE_MIN}, {HOVER_THROTTLE_MAX}]")
                    return
                self.hover_throttle = h
                self._status(f"hover throttle from {name}: {self.hover_throttle:.4f}")
        elif typ == "COMMAND_LONG":
            if msg.target_component == self.rc.link.component_id and \
                    msg.target_system in (0, self.link.conn.mav.srcSystem) and \
                    msg.command == self.rc.daemon.engage_command:
                self.link.command_ack(msg.command, MAV_RESULT_ACCEPTED, src,
                                      msg.get_srcComponent())
                if self.rc.daemon.engage == "command":
                    self.engage_event = True
                    # param1 = 1: this engage may take over the control mode (a non-finite
                    # param1 is no takeover: round() of it would raise)
                    p1 = float(msg.param1)
                    self.engage_takeover = self.engage_takeover or (
                        math.isfinite(p1) and round(p1) == 1)
        elif typ == "RC_CHANNELS":
            self.seen_t[typ] = self.clock.boot_at(now) if self.clock.synced else 0.0
            thr_ch = int(self.params.get("RC_MAP_THROTTLE" if self.prof.flavour is
                                         Flavour.PX4 else "RCMAP_THROTTLE", 3) or 3)
            v = rc_value(msg, thr_ch)
            if v:
                self.rc_throttle_us = v
                self.rc_t = self.clock.boot_at(now) if self.clock.synced else None
            if self.rc.daemon.engage == "rc":
                self.rc_switch, edge = self.rc_switch.update(
                    rc_value(msg, self.rc.daemon.engage_rc_channel))
                self.engage_event = self.engage_event or edge
        elif typ == "STATUSTEXT":  # printable only: no forged log lines, no escape codes
            text = "".join(c if c.isprintable() else "?" for c in str(msg.text))
            say(f"autopilot says: {text}")


def rc_value(msg: Any, ch: int) -> int:
    """An RC_CHANNELS channel in us; 0 = no signal (unused, invalid, beyond chancount)."""
    if not 1 <= ch <= 18:
        return 0
    v = int(getattr(msg, f"chan{ch}_raw", 0))
    if v == 0xFFFF or v > 3000 or ch > msg.chancount:
        return 0
    return v


_INT_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}  # MAV_PARAM_TYPE_*


def param_value(msg: Any, flavour: Flavour) -> float:
    """PARAM_VALUE's value: PX4 sends integers bytewise in the float's bytes
    (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), ArduPilot as a C cast."""
    fmt = _INT_TYPES.get(int(msg.param_type))
    if flavour is Flavour.PX4 and fmt is not None:
        raw = struct.pack("<f", msg.param_value)
        return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])
    return float(msg.param_value)
