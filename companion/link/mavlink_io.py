"""The pymavlink edge: one MAVLink 2 connection to the autopilot (any pymavlink URL:
``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, serial device + baud).

- Waits for the first autopilot heartbeat within ``connect_timeout_s`` (wall clock),
  else :class:`LinkError`; the system id defaults to the autopilot's, component 191.
- The flavour comes from the heartbeat (``autopilot`` 12 = PX4, 3 = ArduPilot) unless
  configured.
- Every packet in and out is written to the tlog (if any) with its raw bytes.
- Packs internal-state messages for the tlog only (:meth:`MavlinkLink.log_only`).
- MAVLink 2 signing with a key file (:mod:`companion.link.signing`): everything sent is
  signed; unsigned, badly signed and replayed packets are rejected and counted
  (``rejected_unsigned``, ``rejected_bad_signature``, ``rejected_replay``).
- :meth:`MavlinkLink.recv` returns only the autopilot's messages: from the configured
  system / component, else the first autopilot heartbeat's (locked in
  :meth:`~MavlinkLink.wait_autopilot`); a COMMAND_LONG addressed to our component may come
  from any component of that system. Everything else is dropped and counted
  (``rejected_source``).
- Garbage, CRC errors and truncated packets (pymavlink's BAD_DATA) are counted in
  ``bad_packets``; packets of message ids outside the dialect (whose CRC cannot be
  checked: pymavlink passes them unverified, even with signing on) in
  ``unknown_messages``; neither reaches the tlog or the loop.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
import contextlib

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.autopilot import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    TYPE_MASK_RATES_THRUST,
    AutopilotProfile,
    Flavour,
    ModeRequest,
    StreamRequest,
    interval_us,
)
from companion.link.signing import LinkSigning, SigningCounts, is_signature_rejection, load_key
from companion.logs.tlog_queue import AsyncTlog


class LinkError(RuntimeError):
    """The autopilot link cannot be opened or never answered."""


@dataclass(frozen=True)
class Peer:
    system_id: int
    component_id: int
    flavour: Flavour


def _wall_us() -> int:
    return int(time.time() * 1e6)


def _say(text: str) -> None:
    print(f"companion: {text}", flush=True)


MAX_SKIPPED_PER_RECV = 1000  # rejected packets skipped in one recv() before it yields


class MavlinkLink:
    def __init__(self, url: str, *, baud: int = 921600, system_id: int = 0,
                 component_id: int = 191, tlog: AsyncTlog | None = None,
                 signing_key_file: str = "", signing_link_id: int = 0,
                 autopilot_system_id: int = 0, autopilot_component_id: int = 0) -> None:
        self.url = url
        self.tlog = tlog
        self._component_id = component_id
        self._want_sysid = autopilot_system_id
        self._want_compid = autopilot_component_id
        key = None
        if signing_key_file:  # validated at config load; a file changed since is a link error
            try:
                key = load_key(signing_key_file, "link.signing_key_file")
            except ValueError as exc:
                raise LinkError(str(exc)) from None
        try:
            self.conn: Any = mavutil.mavlink_connection(
                url, baud=baud, source_system=system_id or 255,
                source_component=component_id, dialect="ardupilotmega", autoreconnect=True)
        except Exception as exc:  # pymavlink raises bare Exceptions / OSErrors
            raise LinkError(f"cannot open MAVLink URL {url!r}: {exc}") from None
        self._fixed_sysid = system_id
        self.conn.mav.set_send_callback(self._on_send)
        self._logger = mav.MAVLink(None, srcSystem=system_id or 255, srcComponent=component_id)
        self._logger.robust_parsing = True
        self.signing: LinkSigning | None = None
        if key is not None:
            self.signing = LinkSigning(self.conn, key, signing_link_id)
        _say(f"mavlink {self.signing.describe()}" if self.signing is not None else
             "mavlink signing off (no link.signing_key_file)")
        self.peer: Peer | None = None
        self.n_in = 0
        self.n_out = 0
        self.rejected_source = 0
        self.bad_packets = 0  # garbage, CRC errors, truncated (signature rejections: signing)
        self.unknown_messages = 0  # ids outside the dialect: no CRC check possible

    # --- signing counters --------------------------------------------------------
    def signing_counts(self) -> SigningCounts:
        return self.signing.counts() if self.signing is not None else SigningCounts()

    @property
    def rejected_unsigned(self) -> int:
        return self.signing_counts().rejected_unsigned

    @property
    def rejected_bad_signature(self) -> int:
        return self.signing_counts().rejected_bad_signature

    @property
    def rejected_replay(self) -> int:
        return self.signing_counts().rejected_replay

    # --- tlog ------------------------------------------------------------------
    def _on_send(self, msg: Any, *_: Any) -> None:
        self.n_out += 1
        if self.tlog is not None:
            self.tlog.write(bytes(msg.get_msgbuf()), _wall_us())

    def log_only(self, msg: Any, header: bool = False) -> None:
        """Pack ``msg`` with our ids and write it to the tlog only (not on the link);
        ``header``: also first in every later part of a size-capped tlog
        (``AsyncTlog.write_header``: the session's config record)."""
        if self.tlog is None:
            return
        buf = msg.pack(self._logger)
        (self.tlog.write_header if header else self.tlog.write)(bytes(buf), _wall_us())

    # --- connect -----------------------------------------------------------------
    def wait_autopilot(self, timeout_s: float, flavour: str = "auto") -> Peer:
        """Block (wall clock) until an autopilot heartbeat arrives (from the configured
        autopilot system / component, if any)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.heartbeat()
            msg = self.recv(timeout_s=min(0.5, max(0.01, deadline - time.monotonic())))
            if msg is None or msg.get_type() != "HEARTBEAT":
                continue
            if msg.autopilot == mav.MAV_AUTOPILOT_INVALID or msg.type in (
                    mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
                continue
            if (self._want_sysid and msg.get_srcSystem() != self._want_sysid) or (
                    self._want_compid and msg.get_srcComponent() != self._want_compid):
                self.rejected_source += 1
                continue
            if flavour == "auto":
                if msg.autopilot == MAV_AUTOPILOT_PX4:
                    fl = Flavour.PX4
                elif msg.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
                    fl = Flavour.ARDUPILOT
                else:
                    raise LinkError(f"autopilot type {msg.autopilot} is neither PX4 (12) nor "
                                    "ArduPilot (3); set link.autopilot")
            else:
                fl = Flavour(flavour)
            sysid = msg.get_srcSystem()
            self.peer = Peer(sysid, msg.get_srcComponent(), fl)
            if not self._fixed_sysid:
                self.conn.mav.srcSystem = sysid
                self._logger.srcSystem = sysid
            return self.peer
        why = ""
        if self.signing is not None:
            c = self.signing.counts()
            why = (f" (signing on: rejected {c.rejected_bad_signature} packets with a bad "
                   f"signature - a different key? - {c.rejected_unsigned} unsigned, "
                   f"{c.rejected_replay} replayed/stale)")
        if self.rejected_source:
            why += f" ({self.rejected_source} heartbeats from other systems/components)"
        raise LinkError(f"no autopilot heartbeat on {self.url} within {timeout_s:.1f} s{why}")

    # --- receive -------------------------------------------------------------------
    def _from_autopilot(self, msg: Any) -> bool:
        p = self.peer
        if p is None:
            return True
        if msg.get_srcSystem() != p.system_id:
            return False
        if msg.get_srcComponent() == p.component_id:
            return True
        return msg.get_type() == "COMMAND_LONG" and \
            msg.target_component == self._component_id

    def _poll(self) -> Any | None:
        """The next packet already received (None: none), without waiting: the
        connection's own non-blocking read and pymavlink's parser, as mavutil's
        ``recv_msg`` does, without its per-message bookkeeping (``post_message``: the
        per-system message tables and loss counts, which nothing here reads); a third of
        the receive path's time at the daemon's ~400 packets/s (bench_daemon)."""
        c = self.conn
        mv = c.mav
        while True:
            s = c.recv(mv.bytes_needed())
            msg = mv.parse_char(s)
            if msg is not None or not s:
                return msg

    def recv(self, timeout_s: float = 0.0) -> Any | None:
        """The next message from the autopilot (or None after ``timeout_s``); every
        decoded packet is logged to the tlog, packets that fail the signature check or
        come from elsewhere are skipped (and counted)."""
        deadline = time.monotonic() + timeout_s if timeout_s > 0.0 else 0.0
        for _ in range(MAX_SKIPPED_PER_RECV):
            left = deadline - time.monotonic() if deadline else 0.0
            msg = self.conn.recv_match(blocking=True, timeout=left) if left > 0.0 else \
                self._poll()
            if msg is None:
                return None
            if msg.get_type() == "BAD_DATA":  # garbage, or a signature rejection (counted)
                if not is_signature_rejection(msg):
                    self.bad_packets += 1
                continue
            if isinstance(msg, mav.MAVLink_unknown):  # unverified bytes, not a message
                self.unknown_messages += 1
                continue
            self.n_in += 1
            if self.tlog is not None:
                self.tlog.write(bytes(msg.get_msgbuf()), _wall_us())
            if not self._from_autopilot(msg):
                self.rejected_source += 1
                continue
            return msg
        return None

    # --- send ------------------------------------------------------------------------
    @property
    def _tgt(self) -> tuple[int, int]:
        if self.peer is None:
            raise LinkError("no autopilot yet")
        return self.peer.system_id, self.peer.component_id

    def heartbeat(self) -> None:
        if self.signing is not None:
            self.signing.refresh_timestamp()
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                     mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def set_attitude_target(self, time_boot_ms: int, omega_B_rad_s: Any,
                            throttle: float) -> None:
        s, c = self._tgt
        self.conn.mav.set_attitude_target_send(
            int(time_boot_ms) & 0xFFFFFFFF, s, c, TYPE_MASK_RATES_THRUST, [1.0, 0.0, 0.0, 0.0],
            float(omega_B_rad_s[0]), float(omega_B_rad_s[1]), float(omega_B_rad_s[2]),
            float(throttle))

    def set_mode(self, req: ModeRequest) -> None:
        s, c = self._tgt
        self.conn.mav.command_long_send(s, c, mav.MAV_CMD_DO_SET_MODE, 0, req.param1,
                                        req.param2, req.param3, 0, 0, 0, 0)

    def request_streams(self, profile: AutopilotProfile, streams: tuple[StreamRequest, ...]
                        ) -> None:
        s, c = self._tgt
        for st in streams:
            self.conn.mav.command_long_send(s, c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            st.message_id, interval_us(st.rate_hz), 0, 0, 0,
                                            0, 0)
        if profile.needs_data_stream_request:
            att = max((x.rate_hz for x in streams if x.message == "ATTITUDE"), default=100.0)
            self.conn.mav.request_data_stream_send(s, c, mav.MAV_DATA_STREAM_EXTRA1,
                                                   round(att), 1)

    def request_interval(self, st: StreamRequest) -> None:
        """One SET_MESSAGE_INTERVAL."""
        s, c = self._tgt
        self.conn.mav.command_long_send(s, c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        st.message_id, interval_us(st.rate_hz), 0, 0, 0, 0, 0)

    def param_set(self, name: str, value: float, param_type: int) -> None:
        s, c = self._tgt
        self.conn.mav.param_set_send(s, c, name.encode(), float(value), param_type)

    def param_request(self, name: str) -> None:
        s, c = self._tgt
        self.conn.mav.param_request_read_send(s, c, name.encode(), -1)

    def request_message(self, message_id: int) -> None:
        """One MAV_CMD_REQUEST_MESSAGE (e.g. AUTOPILOT_VERSION, 148)."""
        s, c = self._tgt
        self.conn.mav.command_long_send(s, c, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                        float(message_id), 0, 0, 0, 0, 0, 0)

    def timesync(self, local_ns: int) -> None:
        self.conn.mav.timesync_send(0, int(local_ns))

    def command_ack(self, command: int, result: int, target_system: int,
                    target_component: int) -> None:
        self.conn.mav.command_ack_send(command, result, 0, 0, target_system, target_component)

    def close(self) -> None:
        if self.bad_packets or self.unknown_messages:
            _say(f"mavlink: dropped {self.bad_packets} bad packets (garbage, CRC errors, "
                 f"truncated) and {self.unknown_messages} of unknown message ids")
        if self.signing is not None:
            _say(f"mavlink {self.signing.summary()}; {self.rejected_source} packets from "
                 "other systems/components dropped")
        with contextlib.suppress(OSError):
            self.conn.close()
