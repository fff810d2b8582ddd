"""The lockstep protocol between a simulator and the daemon (pure: messages only).

``sim-bridge serve --lockstep`` and ``companion run --lockstep`` share simulated time the
way PX4's SITL lockstep shares it with its simulator: the simulator advances time only
after the daemon has answered the current *sync point*.

- At each sync point ``T`` (a fixed grid, and every step that published a camera frame)
  the simulator sends, after all the telemetry up to ``T``, a marker
  ``NAMED_VALUE_INT`` named ``lockstep`` with ``time_boot_ms = T`` and ``value`` = the
  number of camera frames it has published so far.
- The daemon handles the messages up to the marker with its clock at ``T``, waits until
  its camera reader has delivered that many frames, runs its loop once (frames, tick,
  timers, setpoints) and answers with ``NAMED_VALUE_INT`` ``lockstep``,
  ``time_boot_ms = T`` (``value`` = the frames it has seen). Its first answer
  (``time_boot_ms = 0``) says it is set up; the simulator's time starts with it. An
  answer with ``value = -1`` (:data:`LEAVING`) says the daemon stops: the simulator goes
  on without waiting.

A flight is then the same on an idle and on a loaded machine, as fast as the CPU allows.
Real autopilots never send the marker: ``companion run --lockstep`` refuses to fly
without one (see :mod:`companion.daemon.lockstep`).
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

NAME = "lockstep"
LEAVING = -1  # an answer's value when the daemon leaves lockstep (it exits)


def message(time_boot_ms: int, value: int) -> Any:
    """A marker (simulator) or an answer (daemon)."""
    return mav.MAVLink_named_value_int_message(int(time_boot_ms) & 0xFFFFFFFF, NAME.encode(),
                                               int(value))


def is_lockstep(msg: Any) -> bool:
    """A marker / answer of this protocol."""
    if msg.get_type() != "NAMED_VALUE_INT":
        return False
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return str(name).rstrip("\x00") == NAME
