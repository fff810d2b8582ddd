"""systemd's notification protocol (``sd_notify(3)``) for the daemon's service unit
(``configs/systemd/ibvs-companion.service``: ``Type=notify``, ``WatchdogSec=``). Edge code:
a unix datagram socket and the wall clock's seconds passed in by the caller.

Under systemd, ``NOTIFY_SOCKET`` names the socket (a path, or ``@name`` in the abstract
namespace) and ``WATCHDOG_USEC`` the watchdog period; ``WATCHDOG_PID``, when set, names
the process the watchdog is for. Outside systemd none is set and every call does nothing.

The daemon says ``READY=1`` once its link and camera are up and its loop starts,
``WATCHDOG=1`` from that loop at half the period (a loop that hangs stops feeding it, and
systemd restarts the service: ``Restart=on-failure``), ``STATUS=`` with its phase, and
``STOPPING=1`` when it ends. A socket that fails is a warning once, never an error of the
control loop.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Mapping
from dataclasses import dataclass


@dataclass
class Notifier:
    address: str | bytes | None  # the socket (bytes: abstract namespace), None: off
    watchdog_interval_s: float | None  # how often to ping (half of WATCHDOG_USEC)
    warn: Callable[[str], None]
    _sock: socket.socket | None = None
    _last_ping_s: float | None = None
    _failed: bool = False
    sent: int = 0  # datagrams sent (for the exit line)

    @classmethod
    def from_env(cls, env: Mapping[str, str], warn: Callable[[str], None],
                 pid: int | None = None) -> Notifier:
        """The notifier systemd's environment asks for; bad values are warnings."""
        raw = env.get("NOTIFY_SOCKET", "")
        address: str | bytes | None = None
        if raw.startswith("@"):
            address = b"\0" + raw[1:].encode()
        elif raw.startswith("/"):
            address = raw
        elif raw:
            warn(f"NOTIFY_SOCKET={raw!r} is neither a path nor @abstract: not notifying")
        interval = None
        usec = env.get("WATCHDOG_USEC", "")
        wpid = env.get("WATCHDOG_PID", "")
        mine = not wpid or (wpid.isdigit() and int(wpid) == (pid or os.getpid()))
        if usec and mine and address is not None:
            if usec.isdigit() and int(usec) > 0:
                interval = int(usec) * 1e-6 / 2.0
            else:
                warn(f"WATCHDOG_USEC={usec!r} is not a positive integer: no watchdog pings")
        return cls(address, interval, warn)

    @property
    def enabled(self) -> bool:
        return self.address is not None and not self._failed

    def send(self, text: str) -> None:
        if not self.enabled:
            return
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)
            self._sock.sendto(text.encode(), self.address)  # type: ignore[arg-type]
            self.sent += 1
        except OSError as exc:
            self._failed = True
            self.warn(f"systemd notify socket {self.address!r}: {exc.strerror or exc}; "
                      "no more notifications (the watchdog will restart the service)")

    def ready(self, status: str) -> None:
        self.send(f"READY=1\nSTATUS={status}")

    def ping(self, now_s: float, status: str) -> None:
        """``WATCHDOG=1`` (with the status) when half the watchdog period has passed."""
        if self.watchdog_interval_s is None:
            return
        if self._last_ping_s is None or now_s - self._last_ping_s >= self.watchdog_interval_s:
            self._last_ping_s = now_s
            self.send(f"WATCHDOG=1\nSTATUS={status}")

    def stopping(self, status: str) -> None:
        self.send(f"STOPPING=1\nSTATUS={status}")
        if self._sock is not None:
            self._sock.close()
            self._sock = None
