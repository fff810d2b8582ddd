"""A scripted pymavlink client that drives simulated time of ``sim-bridge serve --lockstep``.

The protocol is :mod:`companion.link.lockstep`: after the telemetry of a step at ``T`` the
emulator sends the marker ``NAMED_VALUE_INT "lockstep"`` (``time_boot_ms = T``) and waits
for the answer with the same ``time_boot_ms``; what the client sends before answering is
handled at ``T``. :class:`Lockstep` keeps the newest marker unanswered, so a test script
sends its setpoints / commands "at" :attr:`Lockstep.t_s` and then :meth:`advance`\\ s
simulated time by exactly what it asks: the run is the same on an idle and a loaded
machine, and the test asserts in simulated time.

Wall time only bounds how long we wait for a dead emulator (``wall_timeout_s``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from companion.link import lockstep as proto


class Lockstep:
    """Wraps a connected pymavlink client (see ``tests.emulator_helpers.client``)."""

    def __init__(self, c: Any, wall_timeout_s: float = 30.0) -> None:
        self.c = c
        self.wall_timeout_s = wall_timeout_s
        self.t_s = 0.0  # simulated time of the newest marker (unanswered: time is held)
        self._pending: int | None = None
        self.last: dict[str, Any] = {}  # newest message of each type
        self.log: list[tuple[float, Any]] = []  # (sim time it was sent by, message), all
        self._started = False

    # --- time ---------------------------------------------------------------------
    def start(self) -> None:
        """The first answer (``time_boot_ms = 0``): simulated time starts; then hold at
        the first marker."""
        self.c.mav.send(proto.message(0, 0))
        self._started = True
        self.step()

    def step(self) -> list[Any]:
        """Answer the held marker, return everything up to the next one (which is held)."""
        assert self._started, "call start() first"
        if self._pending is not None:
            self.c.mav.send(proto.message(self._pending, 0))
            self._pending = None
        msgs: list[Any] = []
        t_end = time.monotonic() + self.wall_timeout_s
        while True:
            m = self.c.recv_match(blocking=True, timeout=0.5)
            if m is None:
                assert time.monotonic() < t_end, \
                    f"no lockstep marker within {self.wall_timeout_s} s (wall) after t={self.t_s}"
                continue
            if proto.is_lockstep(m):
                self._pending = int(m.time_boot_ms)
                self.t_s = m.time_boot_ms / 1000.0
                self.log += [(self.t_s, x) for x in msgs]
                return msgs
            self.last[m.get_type()] = m
            msgs.append(m)

    def advance(self, dt_s: float, on: Callable[[Any], None] | None = None) -> list[Any]:
        """Let ``dt_s`` simulated seconds pass (to the first marker at or after
        ``t_s + dt_s``); the messages seen on the way (also given to ``on``)."""
        target = self.t_s + dt_s - 1e-6
        out: list[Any] = []
        while self.t_s < target:
            got = self.step()
            if on is not None:
                for m in got:
                    on(m)
            out += got
        return out

    def wait(self, mtype: str | list[str], within_s: float = 1.0,
             cond: Callable[[Any], bool] | None = None) -> Any:
        """The first message of ``mtype`` (with ``cond``) within ``within_s`` simulated
        seconds, else None; time is held at the marker that followed it."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        t_end = self.t_s + within_s
        while self.t_s < t_end:
            for m in self.step():
                if m.get_type() in types and (cond is None or cond(m)):
                    return m
        return None

    def command(self, cmd: int, *params: float, within_s: float = 1.0,
                target_system: int = 1) -> Any:
        """COMMAND_LONG sent at :attr:`t_s`; its COMMAND_ACK (within ``within_s`` sim s)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.c.mav.command_long_send(target_system, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", within_s, lambda m: m.command == cmd)

    def leave(self) -> None:
        """Tell the emulator we stop (it runs free from here)."""
        self.c.mav.send(proto.message(self._pending or 0, proto.LEAVING))
        self._pending = None
